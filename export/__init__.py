"""dancer's offline side, by idea (imports run one way: corpus -> data -> onnx -> train -> evaluate):

- `export.corpus`: beat-annotated songs rendered from MIDI (the beat tracker's test music, synth v2's music);
- `export.data`: motion readers and layouts, the dataset folder, the synthetic sets, augmentation, `dancer dataset`;
- `export.model`: the PyTorch LSTM-MDN and its loss; `export.measures`: the movement measures of the couplings;
- `export.onnx`: the single-step ONNX export, reading it back, the model card, the body refit;
- `export.train`: `dancer train`: the loop, checkpoints, closed-loop parts, the free-run loss and stages;
- `export.evaluate`: `dancer evaluate`: conditions, rollouts, scores, tempo following, the report and pictures.

May import `engine` (one feature implementation, one skeleton definition), never the reverse.
"""
