"""engine.model.DancerModel: a real onnxruntime session on an exported random model."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from engine.model import DancerModel, ModelError



@pytest.fixture()
def onnx():
    """The onnx package, to write malformed model files (the training extra); the tests that need
    it skip without it, the others run on onnxruntime alone."""
    return pytest.importorskip("onnx")


def torch_steps(checkpoint, frames, state=None):
    """frames (T, B, 69) through the PyTorch model -> list of (pi, mu, sigma) numpy, final flat state."""
    import torch

    from export.onnx.export import build_model

    model = build_model(checkpoint)
    if state is None:
        state = model.zero_state(frames.shape[1])
    else:
        state = [(torch.from_numpy(state[2 * i]), torch.from_numpy(state[2 * i + 1])) for i in range(len(state) // 2)]
    outs = []
    with torch.no_grad():
        for frame in frames:
            pi, mu, sigma, state = model.step(torch.from_numpy(frame), state)
            outs.append((pi.numpy(), mu.numpy(), sigma.numpy()))
    return outs, [t.numpy() for pair in state for t in pair]


def test_attributes_come_from_the_metadata(random_model_path, random_checkpoint_dict):
    model = DancerModel(random_model_path)
    assert model.hidden == [256, 128, 64] and model.mixtures == 3 and model.n_features == 3 and model.batch == 1
    assert model.pose_min.dtype == np.float64 and model.pose_min.shape == (66,)
    assert np.array_equal(model.pose_max, np.asarray(random_checkpoint_dict["pose_max"]))
    assert model.prime_poses.shape == (300, 66) and model.prime_features.shape == (300, 3)
    assert model.feature_norm == random_checkpoint_dict["feature_norm"]
    assert model.meta["format_version"] == 1 and model.meta["fps"] == 30


def test_encode_decode_round_trip_and_feature_norm(random_model_path):
    from engine.normalise import apply_feature_norm

    model = DancerModel(random_model_path)
    poses = model.prime_poses[:4]
    frame = model.encode(poses, model.prime_features[:4])
    assert frame.shape == (4, 69) and frame.dtype == np.float32
    assert np.allclose(model.decode(frame[:, :66]), poses, atol=1e-6)  # float32 of metres, ~1e-7 m
    assert np.array_equal(frame[:, 66:], apply_feature_norm(model.prime_features[:4], model.feature_norm))


def test_two_steps_with_state_feedback_equal_torch(random_model_path, random_checkpoint_dict):
    rng = np.random.default_rng(0)
    frames = rng.uniform(0, 1, (2, 3, 69)).astype(np.float32)
    model = DancerModel(random_model_path, batch=3)
    got = [tuple(a.copy() for a in model.step(f)) for f in frames]
    want, want_state = torch_steps(random_checkpoint_dict, frames)
    for g, w in zip(got, want):
        for a, b in zip(g, w):
            assert a.shape == b.shape and np.max(np.abs(a - b)) < 1e-5
    assert all(np.max(np.abs(a - b)) < 1e-5 for a, b in zip(model.state, want_state))
    assert not np.allclose(got[0][1], got[1][1])  # the second step really saw a different state


def test_state_get_is_a_copy_and_set_resumes_from_it(random_model_path, random_checkpoint_dict):
    rng = np.random.default_rng(1)
    model = DancerModel(random_model_path)
    start = [rng.normal(0, 0.3, (1, h)).astype(np.float32) for h in (256, 256, 128, 128, 64, 64)]
    expected = [s.copy() for s in start]
    model.state = start
    start[0][:] = 99.0  # the model copied the state in ...
    model.state[1][:] = 99.0  # ... and hands out copies
    assert all(np.array_equal(a, b) for a, b in zip(model.state, expected))
    frame = rng.uniform(0, 1, (1, 1, 69)).astype(np.float32)
    _, mu, _ = model.step(frame[0])
    (want,), _ = torch_steps(random_checkpoint_dict, frame, state=expected)
    assert np.max(np.abs(mu - want[1])) < 1e-5
    with pytest.raises(ValueError, match="state h1 must be"):
        model.state = [s[:, :10] if i == 2 else s for i, s in enumerate(expected)]


def test_reset_zeroes_the_state_and_can_change_batch(random_model_path):
    model = DancerModel(random_model_path)
    frame = np.full((1, 69), 0.5, np.float32)
    first = model.step(frame)[1].copy()
    model.step(frame)
    model.reset()
    assert all(not s.any() for s in model.state)
    assert np.array_equal(model.step(frame)[1], first)
    model.reset(batch=4)
    assert model.batch == 4 and model.state[0].shape == (4, 256)
    pi, mu, sigma = model.step(np.repeat(frame, 4, axis=0))
    assert pi.shape == (4, 3) and mu.shape == (4, 3, 66) and sigma.shape == (4, 3, 66)
    assert np.max(np.abs(mu - first)) < 1e-6  # every dancer equals the single-dancer run
    with pytest.raises(ValueError, match="frame must be"):
        model.step(frame)


def test_step_reuses_its_output_buffers(random_model_path):
    model = DancerModel(random_model_path)
    frame = np.full((1, 69), 0.5, np.float32)
    a = model.step(frame)
    b = model.step(frame)
    assert all(x is y for x, y in zip(a, b))  # allocation-free: the same pre-allocated arrays
    assert np.all(b[2] > 0)


def test_options_threads_and_spinning_are_accepted(random_model_path):
    """threads, spin and optimise reach onnxruntime's session, and the model steps the same numbers."""
    import onnxruntime as ort
    model = DancerModel(random_model_path, threads=2, spin=True, optimise=False)
    opts = model.session.get_session_options()
    assert opts.intra_op_num_threads == 2 and model.threads == 2
    assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "1"
    assert opts.graph_optimization_level == ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    plain = DancerModel(random_model_path)
    opts = plain.session.get_session_options()
    assert opts.intra_op_num_threads == 1 and opts.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert opts.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    frame = np.full((1, 69), 0.5, np.float32)
    for _ in range(3):  # the state carries on alike
        got, want = model.step(frame), plain.step(frame)
        for g, w in zip(got, want):
            np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-5)


def test_engine_model_and_sampler_never_import_torch(random_model_path):
    code = ("import sys, numpy as np; from engine.model import DancerModel; from engine.sampler import MixtureSampler;"
            f"m = DancerModel({str(random_model_path)!r}); m.step(np.zeros((1, 69), np.float32));"
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


# ----- unusable files -------------------------------------------------------------------------


def _graph_model(inputs, outputs, meta):
    """A tiny valid ONNX graph: each output = Identity of the frame, with the given names/shapes."""
    from onnx import TensorProto, helper

    nodes = [helper.make_node("Identity", [inputs[0][0]], [name]) for name, _ in outputs]
    graph = helper.make_graph(nodes, "g",
                              [helper.make_tensor_value_info(n, TensorProto.FLOAT, s) for n, s in inputs],
                              [helper.make_tensor_value_info(n, TensorProto.FLOAT, s) for n, s in outputs])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    if meta is not None:
        helper.set_model_props(model, {"dancer": meta if isinstance(meta, str) else json.dumps(meta)})
    return model


def test_a_text_file_is_a_model_error(tmp_path):
    path = tmp_path / "notes.onnx"
    path.write_text("not a model\n")
    with pytest.raises(ModelError, match="not a readable ONNX model"):
        DancerModel(path)


def test_a_missing_file_is_a_model_error(tmp_path):
    with pytest.raises(ModelError, match="no such model file"):
        DancerModel(tmp_path / "absent.onnx")


def test_a_truncated_model_is_a_model_error(tmp_path, random_model_path):
    data = random_model_path.read_bytes()
    path = tmp_path / "cut.onnx"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError, match="not a readable ONNX model"):
        DancerModel(path)


def _meta(random_model_path):
    return DancerModel(random_model_path).meta


def test_a_model_without_metadata_is_a_model_error(tmp_path, onnx):
    path = tmp_path / "bare.onnx"
    onnx.save(_graph_model([("frame", ["batch", 69])], [("pi_logits", ["batch", 69])], None), path)
    with pytest.raises(ModelError, match="no 'dancer' metadata"):
        DancerModel(path)


def test_metadata_that_is_not_json_is_a_model_error(tmp_path, onnx):
    path = tmp_path / "badjson.onnx"
    onnx.save(_graph_model([("frame", ["batch", 69])], [("pi_logits", ["batch", 69])], "{oops"), path)
    with pytest.raises(ModelError, match="not valid JSON"):
        DancerModel(path)


def test_metadata_missing_keys_are_named(tmp_path, random_model_path, onnx):
    meta = _meta(random_model_path)
    del meta["pose_min"], meta["mixtures"]
    path = tmp_path / "nokeys.onnx"
    onnx.save(_graph_model([("frame", ["batch", 69])], [("pi_logits", ["batch", 69])], meta), path)
    with pytest.raises(ModelError, match="lacks pose_min, mixtures"):
        DancerModel(path)


def test_wrong_graph_names_are_a_model_error(tmp_path, random_model_path, onnx):
    meta = _meta(random_model_path)
    path = tmp_path / "names.onnx"
    onnx.save(_graph_model([("input", ["batch", 69])], [("output", ["batch", 69])], meta), path)
    with pytest.raises(ModelError, match=r"graph inputs are \['input'\]"):
        DancerModel(path)


def test_hidden_sizes_that_do_not_match_the_state_inputs_are_a_model_error(tmp_path, random_model_path, onnx):
    meta = _meta(random_model_path)
    meta["hidden"] = [256, 128, 32]
    proto = onnx.load(random_model_path)
    for prop in proto.metadata_props:
        if prop.key == "dancer":
            prop.value = json.dumps(meta)
    path = tmp_path / "hidden.onnx"
    onnx.save(proto, path)
    with pytest.raises(ModelError, match=r"'h2' has shape \['batch', 64\], want \[batch, 32\]"):
        DancerModel(path)


def test_bad_pose_range_is_a_model_error(tmp_path, random_model_path, onnx):
    meta = _meta(random_model_path)
    meta["pose_min"] = meta["pose_min"][:10]
    path = tmp_path / "pose.onnx"
    onnx.save(_graph_model([("frame", ["batch", 69])], [("pi_logits", ["batch", 69])], meta), path)
    with pytest.raises(ModelError, match="pose_min must be 66"):
        DancerModel(path)


def test_model_error_is_a_usage_error():
    from engine.errors import UsageError

    assert issubclass(ModelError, UsageError)
