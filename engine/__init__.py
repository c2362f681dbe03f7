"""dancer's realtime side: features, onnxruntime step, sampler, audio in, OSC, clock, CLI.

Never imports torch: a live daemon needs only onnxruntime, numpy, scipy, numba, sounddevice and
soundfile. It encodes and decodes OSC itself (osc_out, control); python-osc is a test tool only.
"""
