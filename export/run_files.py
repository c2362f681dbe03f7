"""The names of a training run folder's files that other parts name too (the model card's
reproduce lines, the free-run stages, `dancer train --help`): one place for each."""

FINAL_NAME = "final.pt"  # RUN/final.pt: the last free-run stage's best, the model to export
