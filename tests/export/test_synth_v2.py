"""export.data.synth_v2: dancers on the music's clock, songs at held-out tempos, and a checkpoint that
learns to hear more features (export.train.checkpoint.widen_inputs)."""

import json

import numpy as np
import pytest
import soundfile as sf

from engine.contract import FPS
from export.data import synth_v2
from export.evaluate.tempo_following import follows, tempo_measures
from peers import need_program


def test_no_training_song_is_near_a_held_out_tempo():
    """Every training song's tempo, before and after its change, is outside the held-out bands, and
    its ramps do not pass through one; the test songs are at the held-out tempos; every third changes."""
    specs = synth_v2.song_plan(120, seed=5, seconds=30)
    train = [s for s in specs if s.split == "train"]
    assert len(train) == 120
    for s in train:
        ends = (s.bpm, s.bpm * s.change_ratio)
        assert not any(abs(b / h - 1) < synth_v2.HELD_OUT_BAND for b in ends for h in synth_v2.HELD_OUT_TEMPOS_BPM)
        if s.tempo_kind in ("ritardando", "accelerando"):
            assert not any(min(ends) < h < max(ends) for h in synth_v2.HELD_OUT_TEMPOS_BPM)
        assert synth_v2.TEMPO_RANGE_BPM[0] <= min(ends) and max(ends) <= synth_v2.TEMPO_RANGE_BPM[1]
    assert sorted(s.bpm for s in specs if s.split == "test") == sorted(synth_v2.HELD_OUT_TEMPOS_BPM)
    assert sum(s.tempo_kind != "constant" for s in train) == 40
    tempos = np.array([s.bpm for s in train])  # the whole range, not a few tempos
    assert tempos.min() < 70 and tempos.max() > 160 and len(np.unique(np.round(tempos))) > 40


def test_the_dancer_locks_to_the_beat_and_follows_a_tempo_jump():
    """The step phase settles on ratio x the beat phase and, after a jump from 100 to 125 BPM,
    is back within 0.3 rad of it in under 3 s (a dancer hears the new tempo)."""
    before = 0.5 + 0.6 * np.arange(33)  # 100 BPM
    jump_s = before[-1] + 0.6  # the first beat at 125 BPM's spacing starts here
    beats = np.concatenate([before, np.arange(jump_s, 40.0, 0.48)])
    n = int(40 * FPS)
    rates = {"preferred_rate_hz": 1.7, "phase_offset": 0.0}
    for ratio in (1.0, 0.5):
        phi, k = synth_v2.locked_phase(beats, ratio, np.full(n, 0.6), rates, np.random.default_rng(0))
        err = np.angle(np.exp(1j * (phi - 2 * np.pi * ratio * k)))
        t = np.arange(n) / FPS
        assert np.abs(err[(t > 5) & (t < jump_s)]).max() < 0.1
        assert np.abs(err[(t > jump_s) & (t < jump_s + 2.0)]).max() > 0.1  # the jump is felt
        assert np.abs(err[t > jump_s + 3.0]).max() < 0.3


def test_without_a_beat_the_dancer_keeps_its_own_rate():
    n = int(30 * FPS)
    phi, _ = synth_v2.locked_phase(None, 1.0, np.full(n, 0.5), {"preferred_rate_hz": 1.5, "phase_offset": 0.0},
                                   np.random.default_rng(1))
    rate_hz = (phi[-1] - phi[0]) / (2 * np.pi) / (n / FPS)
    assert 1.3 < rate_hz < 1.7


def test_a_dancer_picks_the_simple_ratio_nearest_its_rate():
    assert synth_v2.step_ratio(180, 1.5) == 0.5 and synth_v2.step_ratio(60, 1.5) == 1.0
    assert synth_v2.step_ratio(120, 2.0) == 1.0


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    need_program("fluidsynth", "fluidsynth")
    out = tmp_path_factory.mktemp("synth2") / "ds"
    synth_v2.write_dataset(out, seed=1, seconds=16.0, dancers=2, songs=2, progress=False)
    return out, json.loads((out / "manifest.json").read_text())


def test_the_dataset_documents_its_beats_tempos_and_ratios(dataset):
    out, m = dataset
    assert m["version"] == 2 and m["id"] == "synth-v2-seed1-2x2-16s"
    assert m["splits"] == {"train": 5, "val": 1, "test": 8}
    for name, st in m["stimuli"].items():
        assert (out / st["audio"]).is_file(), name
        if st["beat"]:
            beats = np.asarray(st["beats"])
            info = sf.info(str(out / st["audio"]))
            assert np.all(np.diff(beats) > 0) and 0 < beats[0] and beats[-1] < info.frames / info.samplerate
            assert st["tempo_bpm"] == st["tempo_segments"][0]["bpm_start"]
    assert m["stimuli"]["unseen"]["split"] == "unseen" and not m["stimuli"]["noise"]["in_training"]
    for r in m["recordings"]:
        assert r["tempo_ratios"]["steps_per_beat"] in synth_v2.STEP_RATIOS
        motion = np.load(out / r["motion"])
        assert motion.shape == (r["frames"], 22, 3) and np.isfinite(motion).all()


def test_the_dancers_move_at_a_simple_ratio_of_each_songs_tempo(dataset):
    """The dominant rhythm of every constant-tempo recording (export/evaluate/tempo_following.py, the measure
    evaluate applies to a model) is a simple ratio of its song's tempo, nearly always: a waltz's arms
    and sway can put the peak of a short recording at 3/2 of the beat (the 60 s set: 90 of 100)."""
    out, m = dataset
    verdicts = []
    for r in m["recordings"]:
        st = m["stimuli"][r["stimulus"]]
        if not st["beat"] or len(st["tempo_segments"]) > 1:
            continue
        rhythm = tempo_measures(np.load(out / r["motion"]), st["tempo_bpm"])["rhythm_hz"]
        verdicts.append(follows(rhythm, st["tempo_bpm"]))
    assert len(verdicts) >= 4 and np.mean(verdicts) >= 0.75, verdicts


def test_a_widened_checkpoint_starts_as_the_pretrained_function(random_checkpoint_dict):
    """--init with --features that add beat_sin, beat_cos: two more inputs with zero weights, so any
    value of them leaves the mixture as the checkpoint's."""
    torch = pytest.importorskip("torch")
    from export.train.checkpoint import widen_inputs
    from export.model import MDRNN, MDRNNConfig

    names = list(random_checkpoint_dict.get("features") or ["pulse_clarity", "flux_low", "flux_high"])
    wide = widen_inputs(random_checkpoint_dict, names + ["beat_sin", "beat_cos"])
    assert wide["config"]["n_inputs"] == random_checkpoint_dict["config"]["n_inputs"] + 2
    assert wide["features"][-2:] == ["beat_sin", "beat_cos"] and wide["widened_from"] == names
    assert widen_inputs(random_checkpoint_dict, names) is random_checkpoint_dict
    narrow, widened = MDRNN(MDRNNConfig(**random_checkpoint_dict["config"])), MDRNN(MDRNNConfig(**wide["config"]))
    narrow.load_state_dict(random_checkpoint_dict["model"])
    widened.load_state_dict(wide["model"])
    x = torch.randn(2, 30, narrow.cfg.n_inputs)
    extra = torch.randn(2, 30, 2) * 3
    a = narrow(x)
    b = widened(torch.cat([x, extra], dim=-1))
    for u, v in zip(a[:3], b[:3]):
        assert torch.allclose(u, v, atol=1e-6)


def test_evaluate_scores_beat_alignment_against_the_songs_own_beats(dataset):
    """A song with a lead-in and a tempo jump: evaluate's music beats are its MIDI beats, every one
    inside the recording (not a constant grid from t = 0, nor only those where the pulse clarity
    feature is high), and its half beats lie midway between neighbours on both sides of the jump."""
    from export.data.dataset import load_dataset
    from export.evaluate.conditions import music_beats

    out, m = dataset
    ds = load_dataset(out, progress=False)
    name = next(n for n, st in m["stimuli"].items() if st["beat"] and len(st["tempo_segments"]) > 1)
    rec = next(r for r in ds.recordings if r.stimulus == name)
    beats, half = music_beats(ds, name, rec.features)
    song = np.asarray(m["stimuli"][name]["beats"])
    assert np.array_equal(beats, song[song < len(rec.features) / FPS]) and beats[0] > 0.0
    assert len(half) == len(beats) - 1 and np.all((half > beats[:-1]) & (half < beats[1:]))
    assert np.allclose(half - beats[:-1], beats[1:] - half)
    noise = music_beats(ds, "noise", rec.features)
    assert noise[0].size == 0 and noise[1].size == 0