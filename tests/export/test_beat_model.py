"""A model trained on the beat features: `dancer train --features ...` -> export -> the engine computes
exactly the model's feature list (docs/features.md, "Beat"). Small and fast: tiny dataset, 1 epoch."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cli_helpers import DANCER, ENV, free_port  # noqa: E402
from engine import features as F  # noqa: E402
from tiny_dataset import train_run, write_tiny_dataset  # noqa: E402

FIVE_NAMES = F.FEATURE_NAMES + F.BEAT_FEATURE_NAMES  # the beat model's five features
FIVE = ",".join(FIVE_NAMES)


@pytest.fixture(scope="module")
def beat_run(tmp_path_factory):
    """(dataset folder, run folder, exported ONNX path) of a 1-epoch 5-feature model."""
    from export.onnx.export import export_checkpoint

    root = write_tiny_dataset(tmp_path_factory.mktemp("tiny_beat"), frames=150)
    out = tmp_path_factory.mktemp("run_beat")
    assert train_run(root, out, "--epochs", "1", "--features", FIVE) == 0
    onnx_path = out / "beat.onnx"
    export_checkpoint(str(out / "best.pt"), onnx_path, parity_steps=5)
    return root, out, onnx_path


def test_five_feature_model_trains_and_exports_its_feature_list(beat_run):
    from engine.model import DancerModel

    root, out, onnx_path = beat_run
    ckpt = torch.load(out / "best.pt", map_location="cpu", weights_only=True)
    assert ckpt["features"] == list(FIVE_NAMES)
    assert ckpt["config"]["n_inputs"] == 66 + 5
    norm = {n["name"]: n for n in ckpt["feature_norm"]}
    assert [n["name"] for n in ckpt["feature_norm"]] == list(FIVE_NAMES)
    assert norm["beat_sin"] == {"name": "beat_sin", "kind": "clip", "lo": -1.0, "hi": 1.0}
    assert norm["beat_cos"]["kind"] == "clip" and norm["flux_low"]["kind"] == "log10_zscore"
    assert np.asarray(ckpt["prime"]["features"]).shape[1] == 5
    model = DancerModel(onnx_path)
    assert model.features == list(FIVE_NAMES) and model.n_features == 5


def test_feature_caches_of_3_and_5_features_do_not_collide(beat_run):
    from engine.audio_io import load_audio
    from export.data.dataset import load_dataset

    root, _, _ = beat_run
    five = load_dataset(root, features=FIVE_NAMES)
    three = load_dataset(root)
    rec5, rec3 = five.recordings[0], three.recordings[0]
    assert rec5.features.shape == (150, 5) and rec3.features.shape == (150, 3)
    cached = sorted(p.name for p in (root / "features").glob(f"{rec3.id}*.npy"))
    assert cached == [f"{rec3.id}.npy", f"{rec3.id}.{'+'.join(FIVE_NAMES)}.npy"]
    key = json.loads((root / "features" / f"{rec3.id}.{'+'.join(FIVE_NAMES)}.json").read_text())
    assert key["features"] == list(FIVE_NAMES)
    audio, sr = load_audio(rec3.audio_path)  # computed by the engine's own code, both sets
    assert np.array_equal(rec5.features, F.align_to_frames(F.extract(audio, sr, beat=True), 150))
    assert np.array_equal(rec3.features, rec5.features[:, :3])
    assert np.array_equal(load_dataset(root, features=FIVE_NAMES).recordings[0].features, rec5.features)


@pytest.mark.slow
def test_engine_runs_the_five_feature_model_on_audio(beat_run, tmp_path):
    """`dancer run` on a WAV: the stream computes the model's 5 features, the recording holds them."""
    root, _, onnx_path = beat_run
    wav = root / "audio" / "r00.wav"
    record = tmp_path / "rec.npy"
    r = subprocess.run(DANCER + ["run", "--model", str(onnx_path), "--audio", str(wav), "--seconds", "2",
                                 "--osc-out", f"127.0.0.1:{free_port()}", "--osc-in", f"127.0.0.1:{free_port()}",
                                 "--record", str(record)], env=ENV, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    feats = np.load(tmp_path / "rec.features.npy")
    assert feats.ndim == 2 and feats.shape[1] == 5 and len(feats) >= 30
    assert np.all(np.isfinite(feats)) and np.abs(feats[:, 3:]).max() <= 1.0


def test_generate_uses_the_models_features(beat_run):
    from engine.audio_io import load_audio
    from engine.generate import generate
    from engine.model import DancerModel

    root, _, onnx_path = beat_run
    audio, sr = load_audio(root / "audio" / "r01.wav")
    motion, feats = generate(DancerModel(onnx_path), audio, sr)
    assert feats.shape == (len(motion), 5) and np.isfinite(motion).all()
    want = F.align_to_frames(F.extract(audio, sr, beat=True), len(motion)).astype(np.float32)
    assert np.array_equal(feats, want)


def test_unknown_features_are_a_usage_error_at_train_and_at_start_up(beat_run, tmp_path, capsys):
    import onnx

    from engine.errors import UsageError
    from engine.model import DancerModel

    root, _, onnx_path = beat_run
    assert train_run(root, tmp_path / "bad", "--epochs", "1", "--features", "pulse_clarity,tempo_magic") == 2
    assert "unknown feature(s) 'tempo_magic'" in capsys.readouterr().err
    proto = onnx.load(str(onnx_path))
    for prop in proto.metadata_props:
        if prop.key == "dancer":
            meta = json.loads(prop.value)
            meta["features"] = ["pulse_clarity", "flux_low", "flux_high", "beat_sin", "tempo_magic"]
            prop.value = json.dumps(meta)
    bad = tmp_path / "bad.onnx"
    onnx.save(proto, str(bad))
    with pytest.raises(UsageError, match="tempo_magic"):
        DancerModel(bad)
    r = subprocess.run(DANCER + ["run", "--model", str(bad), "--audio", "noise", "--seconds", "1",
                                 "--osc-out", f"127.0.0.1:{free_port()}", "--osc-in", f"127.0.0.1:{free_port()}"],
                       env=ENV, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown feature(s) 'tempo_magic'" in lines[0], r.stderr


def test_fine_tuning_starts_from_an_exported_five_feature_model(beat_run, tmp_path, capsys):
    """`--init beat.onnx` rebuilds a 71-input network (not the preset's 69) and hears the model's
    features without being told; asking for other features than the model's is a usage error."""
    from export.onnx.load import checkpoint_from_onnx

    root, out, onnx_path = beat_run
    rebuilt = checkpoint_from_onnx(onnx_path)
    assert rebuilt["config"]["n_inputs"] == 66 + 5 and rebuilt["features"] == list(FIVE_NAMES)
    trained = torch.load(out / "best.pt", map_location="cpu", weights_only=True)["model"]
    for k, v in trained.items():
        torch.testing.assert_close(rebuilt["model"][k].float(), v.float(), atol=1e-6, rtol=0)
    capsys.readouterr()
    assert train_run(root, tmp_path / "ft", "--epochs", "1", "--init", str(onnx_path)) == 0
    assert "fine-tuning" in capsys.readouterr().out
    assert torch.load(tmp_path / "ft/best.pt", weights_only=True)["features"] == list(FIVE_NAMES)
    assert train_run(root, tmp_path / "ft2", "--epochs", "1", "--init", str(onnx_path), "--features", FIVE) == 0
    three = ",".join(F.FEATURE_NAMES)
    assert train_run(root, tmp_path / "ft3", "--epochs", "1", "--init", str(onnx_path), "--features", three) == 2
    assert f"trained on {FIVE}" in capsys.readouterr().err


def test_refit_body_range_writes_the_training_mean_shape_and_keeps_the_weights(beat_run, tmp_path):
    """export.onnx.refit: the model's body_range (with mean_shape, where the body keeper pulls) is
    refitted on a dataset's training split; the graph's weights are untouched."""
    import shutil

    import onnx

    from engine.model import DancerModel
    from engine.plausibility import fit_body_range
    from engine.steer import model_steer
    from export.data.dataset import load_dataset
    from export.onnx.refit import main as refit_main

    root, _, onnx_path = beat_run
    model_path = tmp_path / "m.onnx"
    shutil.copy(onnx_path, model_path)
    before = onnx.load(str(model_path)).graph.initializer
    assert refit_main([str(model_path), str(root)]) == 0
    model = DancerModel(model_path)
    train = load_dataset(root, features=FIVE_NAMES).split("train")
    want = fit_body_range(np.concatenate([r.motion.reshape(-1, 66) for r in train]))
    np.testing.assert_allclose(model.body_range["mean_shape"], want["mean_shape"])
    np.testing.assert_allclose(model_steer(model).mean_shape.ravel(), want["mean_shape"])
    after = onnx.load(str(model_path)).graph.initializer
    assert [a.raw_data for a in after] == [b.raw_data for b in before]
    (tmp_path / "junk.onnx").write_bytes(b"\x00junk")
    assert refit_main([str(tmp_path / "junk.onnx"), str(root)]) == 2
