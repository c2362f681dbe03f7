"""dancer's offline side: data, PyTorch LSTM-MDN, training, ONNX export, evaluation.

May import `engine` (one feature implementation, one skeleton definition), never the reverse.
"""
