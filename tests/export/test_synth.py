"""export.data.synth: the dataset folder of the contract, its invariants, and couplings visible in the data."""

import json
import os
import subprocess

import numpy as np
import pytest

from engine import features
from engine.audio_io import load_audio
from engine.skeleton import FOOT_JOINTS, INDEX, JOINTS, bone_lengths
from export import measures
from export.data import synth
from project_files import ROOT

DANCER = ROOT / ".venv" / "bin" / "dancer"
STIMULI = ["funk_100", "drone_ambient"]  # a clear beat and none


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "ds"
    synth.write_dataset(out, seed=3, seconds=20.0, dancers=2, takes=1, stimuli=STIMULI, progress=False)
    return out, json.loads((out / "manifest.json").read_text())


def _features(out, rec):
    audio, sr = load_audio(out / rec["audio"])
    return features.align_to_frames(features.extract(audio, sr), rec["frames"])


def test_manifest_follows_the_contract(dataset):
    out, m = dataset
    assert m["fps"] == 30 and m["joints"] == list(JOINTS) and m["seed"] == 3 and "seed3" in m["id"]
    assert len(m["recordings"]) == 4
    for r in m["recordings"]:
        assert {"id", "motion", "audio", "dancer", "stimulus", "split"} <= set(r)
        assert (out / r["motion"]).is_file() and (out / r["audio"]).is_file()
    assert sorted(r["split"] for r in m["recordings"]) == ["test", "test", "train", "val"]
    tests = {r["stimulus"] for r in m["recordings"] if r["split"] == "test"}
    assert tests == set(STIMULI)  # the test set covers a beat and a beatless stimulus
    for name in ("unseen", "noise", *STIMULI):
        assert (out / m["stimuli"][name]["audio"]).is_file()
    assert m["stimuli"]["unseen"]["in_training"] is False and m["stimuli"]["funk_100"]["tempo_bpm"] == 100.0
    assert {c["measure"] for c in m["couplings"]} >= {"hand_speed", "body_speed", "root_bounce"}
    for c in m["couplings"]:
        assert {"feature", "measure", "joints", "strength", "lag_s", "measured_r_mean"} <= set(c)


def test_motion_invariants(dataset):
    out, m = dataset
    for r in m["recordings"]:
        mo = np.load(out / r["motion"])
        assert mo.dtype == np.float32 and mo.shape == (600, 22, 3) and np.isfinite(mo).all()
        assert np.abs(mo[:, INDEX["root"]]).max() == 0.0  # root-centred
        lengths = bone_lengths(mo)
        assert np.ptp(lengths, axis=0).max() < 1e-3  # bones constant within 1 mm
        assert (mo[:, INDEX["head"], 2] > mo[:, [INDEX["l_toe"], INDEX["r_toe"]], 2].max(axis=1) + 1.2).all()
        # smooth: no joint moves more than 0.15 m between frames (4.5 m/s)
        assert np.linalg.norm(np.diff(mo, axis=0), axis=-1).max() < 0.15


def test_feet_never_go_below_the_floor_in_world_space():
    rng = np.random.default_rng(0)
    t = np.arange(900) / 30
    feats = np.stack([0.5 + 0.4 * np.sin(t / 3), 10 ** (1 + np.sin(t / 2)), 10 ** np.cos(t / 5)], axis=1)
    ranges = {"pulse_clarity": synth.PC_RANGE, "flux_low": (-0.5, 2.0), "flux_high": (-1.0, 1.5)}
    world, local = synth.dance(feats, 120.0, synth.dancer_style(1, 0), ranges, rng)
    feet_z = world[:, list(FOOT_JOINTS), 2]
    assert feet_z.min() >= 0.0 and feet_z.min(axis=1).max() < 0.01  # standing on z = 0, not floating
    assert np.allclose(world - world[:, INDEX["root"]][:, None], local)


def test_couplings_are_measurable_in_the_written_data(dataset):
    out, m = dataset
    # 20 s excerpts leave 15 s of valid features: each recording clearly positive, the mean >= 0.5
    # (the full 60 s dataset gives r >= 0.5 per recording; see the manifest).
    hands, bounces = [], []
    for r in m["recordings"]:
        f = _features(out, r)
        mo = np.load(out / r["motion"])
        r_hand = measures.coupling_r(mo, f, "hand_speed", "flux_high", lag_s=synth.COUPLING_LAG_S)
        assert abs(r_hand - r["coupling_r"]["hand_speed~flux_high"]) < 0.02  # the manifest's figure
        hands.append(r_hand)
        bounces.append(measures.coupling_r(mo, f, "root_bounce", "flux_low", lag_s=synth.COUPLING_LAG_S))
    assert min(hands) > 0.25 and np.mean(hands) >= 0.5, hands
    assert min(bounces) > 0.2 and np.mean(bounces) >= 0.5, bounces
    hand = next(c for c in m["couplings"] if c["measure"] == "hand_speed")
    assert abs(hand["measured_r_mean"] - np.mean(hands)) < 0.02


def test_body_moves_more_under_a_clear_pulse(dataset):
    out, m = dataset
    speed = {}
    for r in m["recordings"]:
        speed[(r["dancer"], r["stimulus"])] = measures.body_speed(np.load(out / r["motion"]))[152:].mean()
    for d in ("d1", "d2"):
        assert speed[(d, "funk_100")] > 1.3 * speed[(d, "drone_ambient")]


def test_steps_lock_to_the_beat_only_with_a_clear_pulse():
    rng = np.random.default_rng(1)
    n = 1800
    beat_w = 2 * np.pi * 2.0  # 120 BPM
    t = np.arange(n) / 30
    locked = synth.step_phase(np.ones(n), 120.0, synth.dancer_style(2, 0), rng)
    free = synth.step_phase(np.zeros(n), 120.0, synth.dancer_style(2, 0), rng)
    err = lambda phi: np.abs(np.angle(np.exp(1j * (phi - beat_w * t))))[300:]
    assert err(locked).max() < 0.5  # within ~1/12 beat once locked
    assert np.mean(err(free)) > 1.0  # wanders


def test_takes_and_dancers_differ_and_seed_is_deterministic(dataset, tmp_path):
    out, m = dataset
    a = np.load(out / "motion" / "d1_funk_100_t1.npy")
    b = np.load(out / "motion" / "d2_funk_100_t1.npy")
    assert np.abs(a - b).mean() > 0.01
    out2 = synth.write_dataset(tmp_path / "again", seed=3, seconds=20.0, dancers=2, takes=1, stimuli=STIMULI[:1],
                               progress=False)
    assert np.array_equal(np.load(out2 / "motion" / "d1_funk_100_t1.npy"), a)


def test_cli_refuses_an_unwritable_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(ROOT / ".numba_cache")}
    res = subprocess.run([str(DANCER), "synth-data", "--out", str(blocker / "ds")], capture_output=True, text=True,
                         env=env, timeout=120)
    assert res.returncode == 2 and "cannot write" in res.stderr and len(res.stderr.strip().splitlines()) == 1
