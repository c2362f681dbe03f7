"""dancer's realtime side: features, onnxruntime step, sampler, audio in, OSC, clock, CLI.

Never imports torch: a live daemon needs only onnxruntime, numpy, numba, python-osc,
sounddevice and soundfile.
"""
