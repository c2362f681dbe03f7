"""`dancer export`: the contract's graph, its metadata, and parity with PyTorch."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
import onnxruntime as ort  # noqa: E402

from engine.errors import UsageError  # noqa: E402
from export.onnx import export as export_onnx  # noqa: E402
from export.onnx.export import ExportCheckError, build_model, export_checkpoint, parity_inputs, random_checkpoint  # noqa: E402

HIDDEN = (256, 128, 64)
STATE_NAMES = ["h0", "c0", "h1", "c1", "h2", "c2"]
DANCER = shutil.which("dancer") or str(Path(sys.executable).parent / "dancer")


def metadata(path):
    props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    return json.loads(props["dancer"])


def test_graph_has_the_contract_names_shapes_and_a_dynamic_batch(random_model_path):
    graph = onnx.load(str(random_model_path)).graph

    def dims(value):
        return [d.dim_param or d.dim_value for d in value.type.tensor_type.shape.dim]

    inputs = {v.name: dims(v) for v in graph.input}
    outputs = {v.name: dims(v) for v in graph.output}
    sizes = [h for h in HIDDEN for _ in "hc"]
    assert inputs == {"frame": ["batch", 69], **{n: ["batch", s] for n, s in zip(STATE_NAMES, sizes)}}
    assert outputs == {"pi_logits": ["batch", 3], "mu": ["batch", 3, 66], "sigma": ["batch", 3, 66],
                       **{f"{n}_out": ["batch", s] for n, s in zip(STATE_NAMES, sizes)}}
    assert [v.name for v in graph.input] == ["frame", *STATE_NAMES]
    assert max(op.version for op in onnx.load(str(random_model_path)).opset_import if op.domain in ("", "ai.onnx")) >= 17


def test_checker_accepts_the_exported_file(random_model_path):
    onnx.checker.check_model(str(random_model_path), full_check=True)


@pytest.mark.parametrize("batch", [1, 4])
def test_runs_at_batch_1_and_4_with_rows_independent(random_model_path, batch):
    sess = ort.InferenceSession(str(random_model_path), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(batch)
    feeds = {"frame": rng.uniform(0, 1, (batch, 69)).astype(np.float32)}
    feeds.update({n: rng.normal(0, 0.2, (batch, s)).astype(np.float32)
                  for n, s in zip(STATE_NAMES, [h for h in HIDDEN for _ in "hc"])})
    out = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, feeds)))
    assert out["pi_logits"].shape == (batch, 3) and out["mu"].shape == (batch, 3, 66)
    assert out["h2_out"].shape == (batch, 64) and np.all(out["sigma"] > 0)
    last = {k: v[-1:] for k, v in feeds.items()}
    alone = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, last)))
    assert np.max(np.abs(alone["mu"][0] - out["mu"][-1])) < 1e-5  # no mixing across the batch axis


def test_metadata_holds_the_contract_fields_prime_training_and_parity(random_model_path, random_checkpoint_dict):
    from engine.skeleton import JOINTS

    meta = metadata(random_model_path)
    assert meta["format_version"] == 1 and meta["fps"] == 30 and meta["sample_rate"] == 44100
    assert meta["joints"] == list(JOINTS) and len(meta["joints"]) == 22
    assert meta["features"] == ["pulse_clarity", "flux_low", "flux_high"]
    assert meta["hidden"] == list(HIDDEN) and meta["mixtures"] == 3
    assert meta["pose_min"] == random_checkpoint_dict["pose_min"] and len(meta["pose_max"]) == 66
    assert meta["feature_norm"] == random_checkpoint_dict["feature_norm"]
    assert meta["dataset"]["id"] == "random-small-0"
    assert np.asarray(meta["prime"]["poses"]).shape == (300, 66)
    assert np.asarray(meta["prime"]["features"]).shape == (300, 3)
    assert meta["training"]["preset"] == "small" and meta["quantization"] == "none"
    assert meta["parity"]["steps"] == 300 and meta["parity"]["fp32_max"] <= 1e-4


def test_parity_with_torch_over_300_steps_through_plain_onnxruntime(random_model_path, random_checkpoint_dict):
    """Independent of the exporter's own check: plain session.run, state fed back by hand."""
    model = build_model(random_checkpoint_dict)
    frames = parity_inputs(random_checkpoint_dict, 300)[:, 0]
    sess = ort.InferenceSession(str(random_model_path), providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    ort_state = [np.zeros((1, h), np.float32) for h in HIDDEN for _ in "hc"]
    t_state = model.zero_state(1)
    worst = 0.0
    with torch.no_grad():
        for frame in frames:
            out = dict(zip(names, sess.run(None, {"frame": frame[None], **dict(zip(STATE_NAMES, ort_state))})))
            ort_state = [out[f"{n}_out"] for n in STATE_NAMES]
            pi, mu, sigma, t_state = model.step(torch.from_numpy(frame[None]), t_state)
            flat = [t.numpy() for pair in t_state for t in pair]
            worst = max(worst, np.abs(out["mu"] - mu.numpy()).max(), np.abs(out["sigma"] - sigma.numpy()).max(),
                        np.abs(out["pi_logits"] - pi.numpy()).max(),
                        max(np.abs(a - b).max() for a, b in zip(ort_state, flat)))
    assert worst < 1e-4
    assert np.abs(flat[1]).max() > 0.05  # the state really moved: parity is not of zeros


def test_int8_export_is_smaller_and_within_its_parity_and_motion_bounds(random_int8_model_path, random_model_path):
    meta = metadata(random_int8_model_path)
    parity = meta["parity"]
    assert meta["quantization"] == "int8"
    assert parity["int8"]["mu"] <= export_onnx.INT8_MU_MAX
    assert parity["speed_rel_diff"] <= export_onnx.INT8_SPEED_REL_MAX and parity["speed_int8_m_s"] > 0
    assert parity["int8"]["mu"] > parity["fp32"]["mu"]  # it really is a different (quantised) graph
    assert random_int8_model_path.stat().st_size < 0.5 * random_model_path.stat().st_size
    ops = {n.op_type for n in onnx.load(str(random_int8_model_path)).graph.node}
    assert "DynamicQuantizeLSTM" in ops
    from engine.model import DancerModel

    assert DancerModel(random_int8_model_path).step(np.zeros((1, 69), np.float32))[1].shape == (1, 3, 66)


def test_failed_parity_is_an_error_and_writes_no_file(tmp_path, random_checkpoint_dict, monkeypatch):
    monkeypatch.setattr(export_onnx, "FP32_PARITY_MAX", 0.0)
    out = tmp_path / "m.onnx"
    with pytest.raises(ExportCheckError, match="fp32 parity failed"):
        export_checkpoint(random_checkpoint_dict, out, parity_steps=5)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_unusable_checkpoints_and_arguments_are_usage_errors(tmp_path, random_checkpoint_dict):
    with pytest.raises(UsageError, match="no such checkpoint"):
        export_checkpoint(tmp_path / "missing.pt", tmp_path / "x.onnx")
    with pytest.raises(UsageError, match="lacks pose_min"):
        export_checkpoint({k: v for k, v in random_checkpoint_dict.items() if k != "pose_min"}, tmp_path / "x.onnx")
    with pytest.raises(UsageError, match="opset must be >= 17"):
        export_checkpoint(random_checkpoint_dict, tmp_path / "x.onnx", opset=13)
    (tmp_path / "junk.pt").write_text("junk")
    with pytest.raises(UsageError, match="not a readable PyTorch checkpoint"):
        export_checkpoint(tmp_path / "junk.pt", tmp_path / "x.onnx")


def test_cli_missing_checkpoint_exits_2(tmp_path):
    res = subprocess.run([DANCER, "export", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "x.onnx")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines()[-1].startswith("dancer export: error:") and "missing.pt" in res.stderr


@pytest.mark.slow
def test_cli_exports_a_saved_checkpoint(tmp_path, random_checkpoint_dict):
    ckpt = tmp_path / "best.pt"
    torch.save(random_checkpoint_dict, ckpt)
    out = tmp_path / "models" / "m.onnx"
    res = subprocess.run([DANCER, "export", str(ckpt), "--out", str(out), "--parity-steps", "30"],
                         capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr
    assert "parity fp32 over 30 steps" in res.stderr and out.is_file()
    assert metadata(out)["parity"]["steps"] == 30
    # the model card beside it: the figures of this export, and a reproduce line
    card = (tmp_path / "models" / "m.md").read_text()
    parity = metadata(out)["parity"]["fp32"]
    assert f"| fp32 | {parity['pi_logits']:.2e} | {parity['mu']:.2e}" in card
    assert "608,079 parameters" in card and "dancer export" in card and f"{out.stat().st_size / 1e6:.2f} MB" in card


def test_residual_head_exports_with_parity_and_mu_follows_the_input_pose(tmp_path):
    """The small preset's head predicts mu relative to the input pose; the graph must carry that."""
    ckpt = random_checkpoint(preset="small", seed=3, residual=True)
    # the standardising buffers (export/model.py set_scales) must become constants of the graph
    gen = torch.Generator().manual_seed(3)
    ckpt["model"]["in_mean"] = torch.rand(69, generator=gen)
    ckpt["model"]["in_std"] = 0.5 + torch.rand(69, generator=gen)
    ckpt["model"]["out_scale"] = 0.01 + 0.1 * torch.rand(66, generator=gen)
    report = export_checkpoint(ckpt, tmp_path / "res.onnx", parity_steps=100)
    assert report["parity"]["fp32_max"] <= 1e-4
    sess = ort.InferenceSession(str(tmp_path / "res.onnx"), providers=["CPUExecutionProvider"])
    zeros = {name: np.zeros((1, h), np.float32) for name, h in zip(STATE_NAMES, [h for h in HIDDEN for _ in "hc"])}
    frame = np.zeros((1, 69), np.float32)
    mu0 = sess.run(["mu"], {"frame": frame, **zeros})[0]
    frame[0, :66] += 0.25
    mu1 = sess.run(["mu"], {"frame": frame, **zeros})[0]
    # shifting the input pose shifts every component's mean by about the same amount (plus the
    # network's own, much smaller, response to the input)
    shift = (mu1 - mu0).mean()
    assert 0.15 < shift < 0.35


def test_velocity_head_exports_with_parity_and_extrapolates_through_the_state(tmp_path):
    """--head velocity in the graph: the contract's inputs and outputs, h0_out's last 66 units the
    input pose, and mu following constant-velocity extrapolation from the fed-back state."""
    ckpt = random_checkpoint(preset="small", seed=4, velocity=True)
    report = export_checkpoint(ckpt, tmp_path / "vel.onnx", parity_steps=100)
    assert report["parity"]["fp32_max"] <= 1e-4
    meta = json.loads(onnx.load(str(tmp_path / "vel.onnx")).metadata_props[0].value)
    assert meta["training"]["head"] == "velocity" and meta["hidden"] == list(HIDDEN)
    sess = ort.InferenceSession(str(tmp_path / "vel.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["frame", *STATE_NAMES]
    zeros = {name: np.zeros((1, h), np.float32) for name, h in zip(STATE_NAMES, [h for h in HIDDEN for _ in "hc"])}
    frame = np.full((1, 69), 0.5, np.float32)
    out = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {"frame": frame, **zeros})))
    np.testing.assert_array_equal(out["h0_out"][0, -66:], frame[0, :66])
    state = {name: out[f"{name}_out"] for name in STATE_NAMES}
    still = sess.run(["mu"], {"frame": frame, **state})[0]
    moved = frame.copy()
    moved[0, :66] += 0.05  # 0.05 a frame since the previous one: the mean moves by about 0.1
    ahead = sess.run(["mu"], {"frame": moved, **state})[0]
    assert 0.08 < float((ahead - still).mean()) < 0.12


def test_the_cards_reproduce_line_writes_the_same_synthetic_dataset():
    """A card's `dancer synth-data` line spells out the options the dataset id records (a six-dancer
    set is not the default three), and the id synth-data writes parses back to them."""
    from export.onnx.card import _synth_command
    from export.data.synth import DATASET_VERSION
    assert _synth_command(f"{DATASET_VERSION}-seed0-3x6x3-60s") == "dancer synth-data --out data/synth --version 1"
    assert _synth_command(f"{DATASET_VERSION}-seed0-6x6x3-60s") == \
        "dancer synth-data --out data/synth --version 1 --dancers 6"
    assert _synth_command(f"{DATASET_VERSION}-seed2-3x6x1-20s") == \
        "dancer synth-data --out data/synth --version 1 --seed 2 --takes 1 --seconds 20"
    from export.data.synth_v2 import DATASET_VERSION as V2
    assert _synth_command(f"{V2}-seed0-6x24-60s") == "dancer synth-data --out data/synth2"
    assert _synth_command(f"{V2}-seed1-4x30-40s") == \
        "dancer synth-data --out data/synth2 --seed 1 --dancers 4 --songs 30 --seconds 40"


def test_a_resumed_runs_card_reproduces_both_invocations(tmp_path, random_checkpoint_dict):
    """A checkpoint written by `dancer train --resume` holds the last invocation's options; its card
    gives the first run and then the same with --resume, a fresh run's card one train line."""
    from export.onnx.card import model_card
    from export.onnx.export import export_checkpoint
    args = {"preset": "small", "max_minutes": 40.0, "resume": False, "seed": 0}
    fresh = dict(random_checkpoint_dict, args=args)
    report = export_checkpoint(fresh, tmp_path / "m.onnx", parity_steps=10)
    lines = [ln for ln in model_card(fresh, None, report, 1).splitlines() if ln.startswith("dancer train")]
    assert len(lines) == 1 and "--resume" not in lines[0] and "--max-minutes 40.0" in lines[0]
    resumed = dict(random_checkpoint_dict, args=dict(args, resume=True))
    lines = [ln for ln in model_card(resumed, None, report, 1).splitlines() if ln.startswith("dancer train")]
    assert len(lines) == 2 and lines[1] == lines[0] + " --resume" and "--resume" not in lines[0]


def test_a_fine_tuned_runs_card_says_where_it_started(tmp_path, random_checkpoint_dict):
    """A run started with --init names its starting checkpoint before its train line; a run from
    random weights says nothing of the kind."""
    from export.onnx.card import model_card
    from export.onnx.export import export_checkpoint
    tuned = dict(random_checkpoint_dict, args={"preset": "small", "init": "runs/a/best.pt", "free_run": 100.0})
    report = export_checkpoint(tuned, tmp_path / "m.onnx", parity_steps=10)
    lines = model_card(tuned, None, report, 1).splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("dancer train"))
    assert lines[i - 1].startswith("# fine-tuned from runs/a/best.pt") and "--init runs/a/best.pt" in lines[i]
    plain = dict(random_checkpoint_dict, args={"preset": "small"})
    assert "# fine-tuned from" not in model_card(plain, None, report, 1)
