"""The dataset: readers of motion formats, layouts, the dataset folder, the synthetic sets, augmentation, the dataset command."""
