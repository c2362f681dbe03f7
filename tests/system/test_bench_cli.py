"""`dancer bench`: the real loop at 30 Hz measured, one JSON object as the last line."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest

from engine.cli import main
from engine.loop import PARTS

SECONDS = 2.0
# a child-process prelude that makes `import torch` fail as if torch were not installed
NO_TORCH = ("import sys\nclass _NoTorch:\n    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] == 'torch':\n            raise ImportError('no torch here')\n"
            "sys.meta_path.insert(0, _NoTorch())\n")


@pytest.fixture(scope="module")
def bench_json(random_model_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=os.environ.get("NUMBA_CACHE_DIR", ".numba_cache"))
    out = subprocess.run([sys.executable, "-m", "engine.cli", "bench", "--model", str(random_model_path),
                          "--seconds", str(SECONDS), "--dancers", "2", "--prewarm-ms", "3", "--json"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_bench_json_has_finite_ms_figures_for_every_pass(bench_json):
    fig = bench_json
    ms = {k: v for k, v in fig.items() if k.endswith("_ms") and k != "prewarm_ms"}
    assert all(isinstance(v, float) and math.isfinite(v) and v >= 0 for v in ms.values()), ms
    for tag in ("", "b2b_", "noprewarm_", "torch_"):  # torch is installed here: the baseline ran
        for part in ("frame",) + PARTS:
            for stat in ("p50", "p99", "max", "mean"):
                assert f"{tag}{part}_{stat}_ms" in fig
    for key in ("emit_dev_p99_ms", "wake_dev_p99_ms", "torch_emit_dev_p99_ms"):
        assert key in fig
    assert fig["frames"] == round(SECONDS * 30) and fig["dancers"] == 2
    assert math.isfinite(fig["torch_over_onnx_frame_p99"]) and fig["torch_over_onnx_frame_p99"] > 0
    assert fig["load_avg_1m_before"] >= 0 and isinstance(fig["overruns"], int)


@pytest.mark.parametrize("tag", ["", "b2b_", "noprewarm_", "torch_"])
def test_bench_parts_add_up_to_no_more_than_the_frame(bench_json, tag):
    fig = bench_json
    # each part is timed inside its frame, so per frame the parts sum to at most the frame time:
    # the means obey it exactly, and no part's worst frame exceeds the worst frame
    parts_mean = sum(fig[f"{tag}{p}_mean_ms"] for p in PARTS)
    assert parts_mean <= fig[f"{tag}frame_mean_ms"] + 1e-9
    assert all(fig[f"{tag}{p}_max_ms"] <= fig[f"{tag}frame_max_ms"] + 1e-9 for p in PARTS)
    # and they are most of it: what is left is the recorder/listeners (none here) and timer calls
    assert parts_mean >= 0.8 * fig[f"{tag}frame_mean_ms"]


@pytest.mark.parametrize("argv", [
    ["bench", "--seconds", "0"],
    ["bench", "--dancers", "0"],
    ["bench", "--prewarm-ms", "40"],
    ["bench", "--model", "/nonexistent.onnx"],
    ["bench", "--model", "x.onnx", "--int8"],
])
def test_bench_bad_arguments_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "dancer bench: error:" in capsys.readouterr().err


def test_bench_without_torch_runs_with_no_baseline(random_model_path):
    # torch made unimportable in the child: the bench must still measure the engine, just no baseline
    code = (NO_TORCH + "from engine.cli import main; "
            f"sys.exit(main(['bench', '--model', {str(random_model_path)!r}, '--seconds', '1', '--json']))")
    env = dict(os.environ, NUMBA_CACHE_DIR=os.environ.get("NUMBA_CACHE_DIR", ".numba_cache"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    fig = json.loads(out.stdout.strip().splitlines()[-1])
    assert fig["torch_baseline"] is False and not any(k.startswith("torch_") for k in fig if k != "torch_baseline")
    assert math.isfinite(fig["frame_p99_ms"]) and fig["frames"] == 30


def test_bench_preset_without_torch_is_a_usage_error():
    code = (NO_TORCH + "from engine.cli import main; "
            "sys.exit(main(['bench', '--preset', 'small', '--seconds', '1']))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "needs torch" in out.stderr
