"""engine.step_model.StepModel: the onnxruntime model and the PyTorch baseline are one interface,
and the engine steps either."""

import numpy as np
import pytest

from engine.model import DancerModel
from engine.step_model import StepModel


def test_the_onnx_model_has_every_member_of_the_step_interface(random_model_path):
    model = DancerModel(random_model_path)
    assert isinstance(model, StepModel)


def test_the_torch_baseline_has_every_member_and_steps_as_the_onnx_model(random_model_path):
    pytest.importorskip("torch")
    from export.bench_torch import TorchStep, torch_net

    model = DancerModel(random_model_path)
    baseline = TorchStep(model, torch_net(None, model))
    assert isinstance(baseline, StepModel)
    frame = model.encode(model.prime_poses[:1], model.prime_features[:1]) if model.prime_poses is not None \
        else np.zeros((1, 66 + model.n_features), np.float32)
    pi, mu, sigma = baseline.step(frame)
    assert pi.shape == (1, model.mixtures) and mu.shape == sigma.shape == (1, model.mixtures, 66)
    assert len(baseline.state) == 2 * len(model.hidden)


def test_a_class_without_a_member_is_not_a_step_model(random_model_path):
    class NoStep:
        def __init__(self, inner):
            for k, v in vars(inner).items():
                setattr(self, k, v)

    assert not isinstance(NoStep(DancerModel(random_model_path)), StepModel)
