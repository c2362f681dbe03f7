"""Dancer export: the single-step ONNX graph, reading it back, the model card, the body refit."""
