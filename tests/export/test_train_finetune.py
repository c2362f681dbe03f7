"""`dancer train --init`: fine-tuning keeps the checkpoint's weights, config and normalisation;
--weight-decay is AdamW; every validation recording is scored, however short."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tiny_dataset import train_run, write_tiny_dataset


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    root = tmp_path_factory.mktemp("ft")
    data = write_tiny_dataset(root / "synth", frames=120, seed=0)
    assert train_run(data, root / "base", "--epochs", "1") == 0
    return root, torch.load(root / "base/best.pt", weights_only=True)


def test_init_keeps_weights_config_and_normalisation(base, capsys):
    root, ckpt = base
    mine = write_tiny_dataset(root / "mine", splits=("train",) * 3 + ("val",) * 2 + ("test",), frames=120, seed=7)
    capsys.readouterr()
    # a learning rate too small to move a weight: the run is the checkpoint, re-scored on new data
    assert train_run(mine, root / "ft", "--epochs", "1", "--init", str(root / "base/best.pt"), "--lr", "1e-12") == 0
    out = capsys.readouterr().out
    assert "fine-tuning" in out and "outside" in out
    tuned = torch.load(root / "ft/best.pt", weights_only=True)
    assert tuned["config"] == ckpt["config"]
    np.testing.assert_array_equal(tuned["pose_min"], ckpt["pose_min"])  # not refitted on `mine`
    assert tuned["feature_norm"] == ckpt["feature_norm"]
    for k, v in ckpt["model"].items():
        torch.testing.assert_close(tuned["model"][k], v, atol=1e-6, rtol=0)
    assert tuned["epoch"] == 1  # a new run: its own epoch count
    # --init-norms data refits the pose range on the new training split
    assert train_run(mine, root / "ft2", "--epochs", "1", "--init", str(root / "base/best.pt"), "--init-norms", "data") == 0
    refit = torch.load(root / "ft2/best.pt", weights_only=True)
    assert not np.allclose(refit["pose_min"], ckpt["pose_min"])


def test_weight_decay_is_adamw_and_bad_init_is_a_usage_error(base, tmp_path, capsys):
    root, _ = base
    data = root / "synth"
    assert train_run(data, tmp_path / "wd", "--epochs", "1", "--weight-decay", "0.01") == 0
    groups = torch.load(tmp_path / "wd/last.pt", weights_only=True)["optimizer"]["param_groups"]
    assert groups[0]["weight_decay"] == 0.01
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    capsys.readouterr()
    assert train_run(data, tmp_path / "x", "--init", str(tmp_path / "junk.pt")) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err
    assert train_run(data, tmp_path / "x", "--init", str(tmp_path / "missing.pt")) == 2
    assert train_run(data, tmp_path / "x", "--weight-decay", "-1") == 2


def test_every_validation_recording_is_scored_even_a_short_one(tmp_path, capsys):
    data = write_tiny_dataset(tmp_path / "d", frames=120)
    short = data / "motion" / "r05.npy"  # the second validation recording
    np.save(short, np.load(short)[:15])  # shorter than --seq-len 20
    assert train_run(data, tmp_path / "run", "--epochs", "1") == 0
    assert "validation: 2 recording(s), windows of 14 frames" in capsys.readouterr().out


def test_init_from_an_exported_model_rebuilds_its_weights(tmp_path, random_model_path, random_checkpoint_dict, capsys):
    """The shipped model is an .onnx: --init rebuilds the network from it (checked step by step)."""
    from export.onnx.load import checkpoint_from_onnx

    rebuilt = checkpoint_from_onnx(random_model_path)
    for k, v in random_checkpoint_dict["model"].items():
        torch.testing.assert_close(rebuilt["model"][k].float(), v.float(), atol=1e-6, rtol=0)
    np.testing.assert_allclose(rebuilt["pose_min"], random_checkpoint_dict["pose_min"], atol=1e-7)
    data = write_tiny_dataset(tmp_path / "d", frames=120)
    assert train_run(data, tmp_path / "run", "--epochs", "1", "--init", str(random_model_path)) == 0
    assert "fine-tuning" in capsys.readouterr().out
    (tmp_path / "bad.onnx").write_bytes(b"\x00garbage")
    assert train_run(data, tmp_path / "run2", "--init", str(tmp_path / "bad.onnx")) == 2


def test_dropout_acts_in_training_only_and_exports_like_any_checkpoint(base, tmp_path):
    root, ckpt = base
    from export.model import MDRNN, MDRNNConfig
    cfg = MDRNNConfig(**{**ckpt["config"], "dropout": 0.3})
    model = MDRNN(cfg)
    model.load_state_dict(ckpt["model"])  # no parameters of its own: the same state dict loads
    plain = MDRNN(MDRNNConfig(**ckpt["config"]))
    plain.load_state_dict(ckpt["model"])
    x = torch.rand(2, 10, cfg.n_inputs)
    model.train()
    a, b = model(x)[1], model(x)[1]
    assert not torch.equal(a, b)  # outputs are dropped at random while training
    model.eval()
    torch.testing.assert_close(model(x)[1], plain.eval()(x)[1], rtol=0, atol=0)  # identity in eval
    # through the CLI: the run's checkpoint records it, and the exported graph runs without it
    data = root / "synth"
    assert train_run(data, tmp_path / "drop", "--epochs", "1", "--dropout", "0.2") == 0
    saved = torch.load(tmp_path / "drop/best.pt", weights_only=True)
    assert saved["config"]["dropout"] == 0.2
    from export.onnx.export import export_checkpoint
    from engine.model import DancerModel
    export_checkpoint(saved, tmp_path / "drop.onnx", parity_steps=30)  # parity against torch in eval mode
    assert DancerModel(tmp_path / "drop.onnx").n_features == 3
    assert train_run(data, tmp_path / "x", "--dropout", "1") == 2


def test_velocity_head_trains_exports_and_rebuilds_for_init(tmp_path, capsys):
    """`dancer train --head velocity` writes a velocity checkpoint; its exported model says so in its
    metadata, and --init rebuilds the same network from the .onnx (delay line and all)."""
    from export.onnx.export import export_checkpoint
    from export.onnx.load import checkpoint_from_onnx

    data = write_tiny_dataset(tmp_path / "d", frames=120)
    assert train_run(data, tmp_path / "run", "--epochs", "1", "--head", "velocity") == 0
    assert "pose noise 0 (this head's default)" in capsys.readouterr().out
    ckpt = torch.load(tmp_path / "run" / "best.pt", weights_only=True)
    assert ckpt["config"]["velocity"] is True and ckpt["config"]["residual"] is True
    assert ckpt["config"]["velocity_dropout"] == 0.5  # the head's default: it then free-runs blind
    export_checkpoint(ckpt, tmp_path / "vel.onnx", parity_steps=50)
    from engine.model import DancerModel
    assert DancerModel(tmp_path / "vel.onnx").generate_blind
    rebuilt = checkpoint_from_onnx(tmp_path / "vel.onnx")
    assert rebuilt["config"]["velocity"] is True
    for k, v in ckpt["model"].items():
        torch.testing.assert_close(rebuilt["model"][k].float(), v.float(), atol=1e-6, rtol=0)
    assert train_run(data, tmp_path / "run2", "--epochs", "1", "--init", str(tmp_path / "vel.onnx")) == 0
    assert torch.load(tmp_path / "run2" / "best.pt", weights_only=True)["config"]["velocity"] is True


def test_velocity_dropout_zero_and_bad_values(tmp_path, capsys):
    data = write_tiny_dataset(tmp_path / "d", frames=120)
    assert train_run(data, tmp_path / "run", "--epochs", "1", "--head", "velocity", "--velocity-dropout", "0") == 0
    assert torch.load(tmp_path / "run" / "best.pt", weights_only=True)["config"]["velocity_dropout"] == 0.0
    assert train_run(data, tmp_path / "run1", "--epochs", "1", "--init", str(tmp_path / "run" / "best.pt")) == 0
    assert torch.load(tmp_path / "run1" / "best.pt", weights_only=True)["config"]["velocity_dropout"] == 0.0  # kept
    assert train_run(data, tmp_path / "run2", "--head", "velocity", "--velocity-dropout", "1") == 2
    assert "--velocity-dropout must be in [0, 1)" in capsys.readouterr().err
