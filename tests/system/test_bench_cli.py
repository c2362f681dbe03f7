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

pytestmark = pytest.mark.slow  # every test here, or the fixture they share, takes 5 s or more on 2 cores

SECONDS = 2.0
# a child-process prelude that makes `import torch` fail as if torch were not installed
NO_TORCH = ("import sys\nclass _NoTorch:\n    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] == 'torch':\n            raise ImportError('no torch here')\n"
            "sys.meta_path.insert(0, _NoTorch())\n")


LOAD = {}  # this process's 1-minute load average just before and just after the bench ran
PERIOD_MS = 1000 / 30


@pytest.fixture(scope="module")
def bench_json(random_model_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=os.environ.get("NUMBA_CACHE_DIR", ".numba_cache"))
    LOAD["before"] = os.getloadavg()[0]
    out = subprocess.run([sys.executable, "-m", "engine.cli", "bench", "--model", str(random_model_path),
                          "--seconds", str(SECONDS), "--dancers", "2", "--prewarm-ms", "3", "--json"],
                         capture_output=True, text=True, env=env, timeout=120)
    LOAD["after"] = os.getloadavg()[0]
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_bench_json_has_finite_ms_figures_for_every_pass(bench_json):
    fig = bench_json
    ms = {k: v for k, v in fig.items() if k.endswith("_ms") and k != "prewarm_ms"}
    assert all(isinstance(v, float) and math.isfinite(v) for v in ms.values()), ms
    for tag in ("", "b2b_", "noprewarm_", "torch_"):  # torch is installed here: the baseline ran
        for part in ("frame",) + PARTS:
            p50, p99, top, mean = (fig[f"{tag}{part}_{stat}_ms"] for stat in ("p50", "p99", "max", "mean"))
            # measured times of real work: positive, ordered as percentiles are, the mean below the worst
            assert 0 < p50 <= p99 <= top and 0 < mean <= top, (tag, part, p50, p99, top, mean)
        if tag != "b2b_":  # the paced passes: lateness after the 30 Hz grid, within one period
            for dev in ("wake_dev", "emit_dev"):
                p50, p99, top = (fig[f"{tag}{dev}_{stat}_ms"] for stat in ("p50", "p99", "max"))
                assert 0 <= p50 <= p99 <= top < PERIOD_MS, (tag, dev, p50, p99, top)
            # a frame is sent after it starts: emission lateness is at least the wake lateness plus compute
            assert fig[f"{tag}emit_dev_p50_ms"] > fig[f"{tag}wake_dev_p50_ms"]
            assert isinstance(fig[f"{tag}overruns"], int) and 0 <= fig[f"{tag}overruns"] <= fig["frames"]
    assert fig["frames"] == round(SECONDS * 30) and fig["dancers"] == 2
    assert fig["torch_over_onnx_frame_p99"] == pytest.approx(fig["torch_frame_p99_ms"] / fig["frame_p99_ms"])
    # this machine's 1-minute load average, read by the child as it started and as it finished: the
    # kernel moves it by at most ~8 % of the run-queue length per 5 s tick, so it stays near ours
    for when in ("before", "after"):
        assert abs(fig[f"load_avg_1m_{when}"] - LOAD[when]) <= max(0.5, 0.3 * LOAD[when]), (when, fig, LOAD)


@pytest.mark.timing
def test_bench_paced_passes_keep_the_30hz_deadlines(bench_json):
    """Two small-model dancers need well under 1 ms of the 33 ms period: at most 1 frame in 10 overruns."""
    for tag in ("", "noprewarm_", "torch_"):
        assert bench_json[f"{tag}overruns"] <= bench_json["frames"] // 10, (tag, bench_json[f"{tag}overruns"])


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


@pytest.mark.parametrize("names", [
    ["pulse_clarity", "flux_low", "flux_high", "beat_sin", "beat_cos", "onset"],  # the shipped default's
    ["pulse_clarity", "flux_low", "flux_high", "beat_sin", "beat_cos", "onset", "loudness"],
    ["pulse_clarity", "flux_low", "flux_high", "loudness"]])
def test_the_torch_baseline_takes_the_models_feature_set(tmp_path, names):
    # dancer bench's PyTorch pass stands in for the model it measures: it must read that model's
    # frame (66 + F), whatever F (it once built a 3- or 5-feature net and failed on 72 inputs)
    import numpy as np

    from engine.model import DancerModel
    from export.bench_torch import torch_baseline
    from export.onnx.export import export_checkpoint, random_checkpoint

    path = tmp_path / "m.onnx"
    export_checkpoint(random_checkpoint("small", seed=1, features=names), str(path), parity_steps=5)
    model = DancerModel(str(path))
    assert list(model.features) == names
    base = torch_baseline(model, None, threads=1)
    frame = model.encode(model.prime_poses[:1], model.prime_features[:1])
    pi, mu, sigma = base.step(frame.astype(np.float32))
    assert frame.shape == (1, 66 + len(names))
    assert pi.shape == (1, model.mixtures) and mu.shape == sigma.shape == (1, model.mixtures, 66)
    assert np.isfinite(mu).all() and (sigma > 0).all()


def test_random_checkpoint_refuses_a_feature_it_cannot_imagine():
    from export.onnx.export import random_checkpoint

    with pytest.raises(ValueError, match="features must be"):
        random_checkpoint("small", features=["pulse_clarity", "flux_low", "flux_high", "tempo"])
    with pytest.raises(ValueError, match="features must be"):
        random_checkpoint("small", features=["flux_low", "pulse_clarity", "flux_high"])
