"""One ONNX step of the paper-size model (random weights, one thread, batch 1), back to back.

Ratios against baselines measured in the same run (docs/performance-notes.md for context):
- fp32 step vs a memory-bandwidth floor: the time numpy takes to read a buffer as large as the
  weights (the step is memory-bound: 17 MFLOP but 34 MB read); target <= 1.2x the floor;
- fp32 onnxruntime vs a PyTorch eager `nn.LSTM` step of the same model; target >= 3x faster;
- int8 (dynamic quantisation) vs fp32; target >= 2x faster.

Run: .venv/bin/python -m pytest bench/test_bench_step.py --benchmark-only -s
"""

from __future__ import annotations


import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from engine.model import DancerModel  # noqa: E402
from export.onnx.export import build_model, export_checkpoint, random_checkpoint  # noqa: E402
from timing import bench_median_s, median_s  # noqa: E402

ROUNDS = 300
TORCH_ROUNDS = 100
FLOOR_MAX_RATIO = 1.2
TORCH_MIN_SPEEDUP = 3.0
INT8_MIN_SPEEDUP = 2.0


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    """(checkpoint, fp32 path, int8 path) for the paper preset with random weights."""
    ckpt = random_checkpoint("paper", seed=0)
    out = tmp_path_factory.mktemp("bench_models")
    fp32, int8 = out / "paper.onnx", out / "paper_int8.onnx"
    export_checkpoint(ckpt, fp32, parity_steps=20)
    export_checkpoint(ckpt, int8, int8=True, parity_steps=20)
    return ckpt, fp32, int8


def weight_bytes(path):
    model = onnx.load(str(path))
    return sum(onnx.numpy_helper.to_array(t).nbytes for t in model.graph.initializer)


def stepper(path):
    model = DancerModel(path, threads=1)
    frame = np.full((1, 69), 0.5, np.float32)
    return lambda: model.step(frame)


def bench_median(benchmark, fn):
    return bench_median_s(benchmark, fn, ROUNDS, warmup=20)


def test_bench_fp32_step_vs_bandwidth_floor(benchmark, paper):
    _, fp32, _ = paper
    n_bytes = weight_bytes(fp32)
    buffer = np.ones(n_bytes // 4, np.float32)
    floor_s = median_s(buffer.sum, ROUNDS)  # one pass reading as many bytes as the weights
    step_s = bench_median(benchmark, stepper(fp32))
    ratio = step_s / floor_s
    benchmark.extra_info.update({"weight_mb": n_bytes / 1e6, "floor_ms": 1e3 * floor_s, "step_ms": 1e3 * step_s,
                                 "ratio_to_floor": ratio, "bandwidth_gb_s": n_bytes / floor_s / 1e9})
    print(f"\nfp32 step {1e3 * step_s:.3f} ms; floor {1e3 * floor_s:.3f} ms ({n_bytes / 1e6:.1f} MB at "
          f"{n_bytes / floor_s / 1e9:.1f} GB/s); ratio {ratio:.2f} (target <= {FLOOR_MAX_RATIO})")
    assert ratio <= FLOOR_MAX_RATIO


def test_bench_fp32_step_vs_torch_eager(benchmark, paper):
    ckpt, fp32, _ = paper
    torch.set_num_threads(1)
    model = build_model(ckpt)
    x = torch.full((1, 69), 0.5)
    state = model.zero_state(1)

    def torch_step():
        with torch.no_grad():
            return model.step(x, state)

    torch_s = median_s(torch_step, TORCH_ROUNDS)
    step_s = bench_median(benchmark, stepper(fp32))
    speedup = torch_s / step_s
    benchmark.extra_info.update({"torch_ms": 1e3 * torch_s, "onnx_ms": 1e3 * step_s, "speedup": speedup})
    print(f"\nfp32 onnxruntime {1e3 * step_s:.3f} ms vs torch eager nn.LSTM {1e3 * torch_s:.3f} ms: "
          f"{speedup:.1f}x (target >= {TORCH_MIN_SPEEDUP})")
    assert speedup >= TORCH_MIN_SPEEDUP


def test_bench_int8_step_vs_fp32(benchmark, paper):
    _, fp32, int8 = paper
    fp32_s = median_s(stepper(fp32), ROUNDS)
    int8_s = bench_median(benchmark, stepper(int8))
    speedup = fp32_s / int8_s
    benchmark.extra_info.update({"fp32_ms": 1e3 * fp32_s, "int8_ms": 1e3 * int8_s, "speedup": speedup})
    print(f"\nint8 step {1e3 * int8_s:.3f} ms vs fp32 {1e3 * fp32_s:.3f} ms: {speedup:.1f}x (target >= {INT8_MIN_SPEEDUP})")
    assert speedup >= INT8_MIN_SPEEDUP
