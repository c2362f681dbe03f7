"""`dancer evaluate` end to end on a tiny synthetic dataset and a small random ONNX model.

A random model does not dance, so these tests check the experiment's bookkeeping against
independent computations (batched NLL = unbatched NLL, deterministic sampling agrees across seeds
and modes where it must) and the physics of the trivial predictors, not the model's quality.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from engine.cli import main as cli_main
from engine.contract import FPS
from export.evaluate import measures as em
from export.evaluate import cli as ev
from export.evaluate.conditions import condition_features
from export.evaluate.report import true_r
from export.evaluate.rollout import rollout_conditions

pytestmark = pytest.mark.slow  # every test here, or the fixture they share, takes 5 s or more on 2 cores

SECONDS = 8.0  # > PRIME_S + SCORE_FROM_S, and long enough for 2 s kinetic windows


@pytest.fixture(scope="module")
def tiny_synth(tmp_path_factory):
    """4 synthetic recordings of 8 s (2 test: a beat and a beatless stimulus) plus unseen/noise wavs."""
    from export.data.synth import write_dataset

    return write_dataset(tmp_path_factory.mktemp("synth"), seed=0, seconds=SECONDS, dancers=1, takes=2,
                         stimuli=["house_120", "drone_ambient"], progress=False)


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory, tiny_synth, random_model_path):
    out = tmp_path_factory.mktemp("report")
    metrics = out.parent / "metrics.csv"
    metrics.write_text("epoch,train_nll,val_nll,val_nll_shuffled_audio,seconds\n1,-50,-40,-39,10\n2,-60,-45,-44,10\n")
    code = cli_main(["evaluate", "--model", str(random_model_path), "--data", str(tiny_synth), "--out", str(out),
                     "--seconds", str(SECONDS), "--seeds", "2", "--stability-seconds", "20", "--metrics", str(metrics)])
    assert code == 0
    return out


def test_report_has_every_condition_mode_and_measure(report_dir):
    report = json.loads((report_dir / "report.json").read_text())
    assert set(report["conditions"]) == set(ev.CONDITIONS)
    for c in ev.CONDITIONS:
        assert set(report["conditions"][c]) == set(ev.MODES)
        follow = report["conditions"][c]["follow"]
        assert np.isfinite(follow["nll"]["mean"]) and follow["nll"]["n"] == 2  # two test recordings
        assert follow["nll_m"]["mean"] == pytest.approx(follow["nll"]["mean"] + report["settings"]["log_jacobian_m"])
        for mode in ev.MODES:
            entry = report["conditions"][c][mode]
            assert entry["jerk_mps3"]["n"] == 4  # 2 recordings x 2 seeds
            assert entry["fid_k"]["n"] == 2  # one FID_k per seed
            assert "r_hand_speed~flux_high" in entry and "r_body_speed~pulse_clarity" in entry
        if c != "own":
            assert follow["nll_gap_vs_own"]["recordings"]["n"] == 2
    # Silence has no feature variance: its correlations and beats are undefined, not zero.
    assert report["conditions"]["silence"]["generate"]["r_hand_speed~flux_high"]["mean"] is None
    assert report["conditions"]["noise"]["follow"]["beat_align"]["mean"] is None
    assert report["stability"]["seconds"] == 20 and set(report["stability"]["conditions"]) == set(ev.CONDITIONS)
    assert report["learning_curve"][1]["val_nll"] == -45
    assert report["findings"]


def test_report_md_shows_every_picture_it_names(report_dir):
    md = (report_dir / "report.md").read_text()
    report = json.loads((report_dir / "report.json").read_text())
    assert "learning_curves" in report["pictures"] and "measures" in report["pictures"]
    for name in report["pictures"].values():
        assert (report_dir / name).stat().st_size > 1000
        assert f"({name})" in md
    assert "constant velocity" in md and "hold" in md


def test_constant_velocity_beats_hold_on_smooth_dance(report_dir):
    # At 30 Hz smooth motion is nearly linear over 3 frames (docs/audio-matters.md: ~1/4 of the error).
    b = json.loads((report_dir / "report.json").read_text())["baselines"]
    assert b["constant_velocity"]["mean_joint_error_mm"]["mean"] < 0.6 * b["hold"]["mean_joint_error_mm"]["mean"]
    assert b["constant_velocity"]["nll"]["mean"] < b["hold"]["nll"]["mean"]


def test_batched_follow_nll_equals_one_recording_at_a_time(report_dir, tiny_synth, random_model_path):
    from engine.model import DancerModel
    from engine.normalise import pose_to_unit
    from export.data.dataset import load_dataset

    report = json.loads((report_dir / "report.json").read_text())
    data = load_dataset(tiny_synth)
    test = data.split("test")
    T = int(SECONDS * FPS)
    feats = condition_features(data, test, T)
    model = DancerModel(random_model_path, batch=1)
    start = int(ev.SCORE_FROM_S * FPS)
    for c in ("own", "noise"):
        per_rec = []
        for r, rec in enumerate(test):
            poses = rec.motion[:T].reshape(T, 66)
            model.reset(batch=1)
            pi, mu, sigma = model.step_frames(model.encode(poses, feats[c][r])[:, None])
            target = pose_to_unit(poses, model.pose_min, model.pose_max)
            nll = em.mixture_nll(pi[:-1, 0], mu[:-1, 0], sigma[:-1, 0], target[1:])  # step t predicts t + 1
            per_rec.append(nll[start - 1:].mean())
        assert report["conditions"][c]["follow"]["nll"]["mean"] == pytest.approx(np.mean(per_rec), rel=1e-4, abs=1e-3)


def test_deterministic_sampling_agrees_across_seeds_and_modes(random_model_path):
    """With argmax components and no spread, every seed draws the same pose, and a generate row equals
    its follow row up to the first fed-back frame (same inputs, same state during the prime)."""
    from engine.model import DancerModel

    model = DancerModel(random_model_path)
    rng = np.random.default_rng(0)
    T, P, S = 40, 10, 3
    poses = model.pose_min + rng.uniform(0.3, 0.7, (2, T, 66)) * (model.pose_max - model.pose_min)
    frames = model.encode(poses, rng.uniform(0.0, 0.02, (2, T, 3)))
    run = rollout_conditions(model, frames, np.repeat(frames[..., 66:], S, axis=0), np.repeat(frames[:, :P, :66], S, axis=0),
                     S, frames[..., :66], seed=5, temperature=1e-9, sigma_temperature=0.0, progress=False)
    follow = run["follow"].reshape(2, S, T, 66)
    gen = run["generate"].reshape(2, S, T, 66)
    assert np.array_equal(follow[:, 0], follow[:, 2]) and np.array_equal(gen[:, 0], gen[:, 1])
    assert not np.allclose(follow[0, 0, 1:], follow[1, 0, 1:])  # rows are not mixed up
    assert np.array_equal(gen[:, :, :P], np.repeat(frames[:, None, :P, :66], S, axis=1))
    np.testing.assert_allclose(gen[:, :, P], follow[:, :, P], atol=1e-6)
    assert np.isnan(run["nll"][:, 0]).all() and np.isfinite(run["nll"][:, 1:]).all()


def test_generate_rows_follow_the_engines_reset_rule(random_model_path):
    """guard=True: what a generate row emits equals `Engine.run_offline` for the same prime, state,
    sampler stream and features (resets and glides included) and never leaves the margin;
    guard=False (the stability run's bare model) does leave it."""
    from engine.loop import Engine
    from engine.model import DancerModel
    from engine.normalise import range_margin_m
    from engine.sampler import MixtureSampler

    model = DancerModel(random_model_path)
    T = 120
    prime = model.prime_poses[-1:] if model.prime_poses is not None else model.pose_min[None]
    feats = np.tile([0.3, 2.0, 1.0], (T, 1))
    gen_feats = model.encode(np.zeros((T, 66)), feats)[None, :, 66:]
    empty = np.zeros((0, T, 66 + 3), np.float32)
    unit_prime = model.encode(prime, feats[:1])[None, :, :66]
    guarded = rollout_conditions(model, empty, gen_feats, unit_prime, 1, None, 3, 1.0, 0.5, progress=False)
    bare = rollout_conditions(model, empty, gen_feats, unit_prime, 1, None, 3, 1.0, 0.5, progress=False, guard=False)
    # the same dancer in the engine: primed by the one pose (its draw is the rollout's frame 1),
    # then free running on the same features (frames 2..T-1)
    eng = Engine(model, MixtureSampler(seed=3), prime=(prime, feats[:1]), sigma_temperature=0.5)
    live = eng.run_offline(feats[1:T - 1])
    out = model.decode(guarded["generate"][0, 2:])
    assert guarded["resets"][0] == eng.stats["resets"] > 0
    np.testing.assert_allclose(out, live, atol=1e-4)
    margin = range_margin_m(model.pose_min, model.pose_max)
    assert (out >= model.pose_min - margin - 1e-5).all() and (out <= model.pose_max + margin + 1e-5).all()
    free = model.decode(bare["generate"][0, 1:])
    assert ((free < model.pose_min - margin) | (free > model.pose_max + margin)).any()


@pytest.mark.parametrize("extra, fragment", [
    (["--seeds", "0"], "--seeds"),
    (["--seconds", "1"], "--seconds"),
    (["--stability-seconds", "-1"], "--stability-seconds"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, tiny_synth, random_model_path, extra, fragment):
    code = cli_main(["evaluate", "--model", str(random_model_path), "--data", str(tiny_synth),
                     "--out", str(tmp_path / "r"), *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2 and fragment in err and len(err.splitlines()) == 1


def test_unusable_model_or_dataset_exits_2(tmp_path, capsys, tiny_synth, random_model_path):
    from tests.tiny_dataset import write_tiny_dataset

    bad = tmp_path / "m.onnx"
    bad.write_text("not onnx")
    assert cli_main(["evaluate", "--model", str(bad), "--data", str(tiny_synth), "--out", str(tmp_path / "r")]) == 2
    no_test = write_tiny_dataset(tmp_path / "d", splits=("train", "val"))
    assert cli_main(["evaluate", "--model", str(random_model_path), "--data", str(no_test),
                     "--out", str(tmp_path / "r")]) == 2
    assert "split 'test'" in capsys.readouterr().err


def test_headline_table_is_the_generate_rows_read_against_the_recordings(report_dir):
    """The headline's ratios are the generate-mode measures over the recordings' and the dataset's."""
    report = json.loads((report_dir / "report.json").read_text())
    head, ref = report["headline"], report["reference"]
    assert set(head) == set(ev.CONDITIONS)
    for c in ev.CONDITIONS:
        g = report["conditions"][c]["generate"]
        h = head[c]
        assert h["resets_per_min"] == pytest.approx(g["resets_per_min"]["mean"])
        assert 0.0 <= h["collapsed_fraction"] <= 1.0
        assert h["fid_k_ratio"] == pytest.approx(g["fid_k"]["mean"] / ref["fid_k"]["mean"])
        assert h["hand_speed_ratio"] == pytest.approx(g["speed_hands_mps"]["mean"] / ref["speed_hands_mps"]["mean"])
        assert h["body_speed_ratio"] == pytest.approx(g["speed_body_mps"]["mean"] / ref["speed_body_mps"]["mean"])
        runs = report["stability"]["conditions"][c]["runs"]
        assert h["stable_runs"] == f"{sum(r['stable'] for r in runs)}/{len(runs)}"
        assert h["first_bad_s"] == pytest.approx(float(np.median([r["first_bad_s"] for r in runs])))
        assert all(0.0 <= r["first_bad_s"] <= report["stability"]["seconds"] for r in runs)
        for cp in report["couplings"]:
            key = f"r_{cp['measure']}~{cp['feature']}"
            r_gen = g[key]["mean"]
            want = None if r_gen is None else r_gen / true_r(cp)
            assert h["coupling_ratio"][key] == (pytest.approx(want) if want is not None else None)
    assert head["silence"]["coupling_ratio"]["r_hand_speed~flux_high"] is None  # no feature variance
    md = (report_dir / "report.md").read_text()
    assert "## Headline" in md and md.index("## Headline") < md.index("## Likelihood")
    for c in ev.CONDITIONS:
        for run in report["stability"]["conditions"][c]["runs"]:
            assert 0.0 <= run["collapsed_fraction"] <= 1.0


def test_the_body_keeper_is_measured_and_can_be_left_out(tmp_path, tiny_synth, random_checkpoint_dict):
    """With a body range (fitted here on the random model's own prime, so its draws leave it often),
    evaluate runs the engine's body keeper and reports how often it acted, in the short rollouts and
    in the long run under the engine's rules; --no-steer measures the model under the reset rule alone."""
    from engine.plausibility import fit_body_range
    from export.onnx.export import export_checkpoint

    prime = np.asarray(random_checkpoint_dict["prime"]["poses"])
    model = tmp_path / "narrow.onnx"
    export_checkpoint(dict(random_checkpoint_dict, body_range=fit_body_range(prime)), model, parity_steps=5)
    reports = {}
    for name, extra in (("kept", []), ("alone", ["--no-steer"])):
        out = tmp_path / name
        assert cli_main(["evaluate", "--model", str(model), "--data", str(tiny_synth), "--out", str(out),
                         "--seconds", str(SECONDS), "--seeds", "1", "--stability-seconds", "20", *extra]) == 0
        reports[name] = json.loads((out / "report.json").read_text())
    kept, alone = reports["kept"], reports["alone"]
    assert kept["settings"]["steer"] is True and alone["settings"]["steer"] is False
    for c in ev.CONDITIONS:
        assert alone["headline"][c]["steered_fraction"] == 0.0
        assert "long_resets_per_min" in kept["headline"][c]
    assert max(kept["headline"][c]["steered_fraction"] for c in ev.CONDITIONS) > 0.0
    resets = {name: sum(r["headline"][c]["resets_per_min"] for c in ev.CONDITIONS) for name, r in reports.items()}
    assert resets["kept"] < resets["alone"]
    assert "body keeper" in (tmp_path / "kept" / "report.md").read_text()
