"""engine.music: the package's own stimuli, checked with the project's own features."""

import numpy as np
import pytest

from engine import features, music
from engine.errors import UsageError


def test_six_training_stimuli_plus_unseen_and_noise():
    assert len(music.TRAINING_STIMULI) == 6
    assert {"unseen", "noise"} <= set(music.STIMULI) and not music.STIMULI["unseen"]["in_training"]
    tempos = {s["tempo_bpm"] for n, s in music.STIMULI.items() if n in music.TRAINING_STIMULI}
    assert None in tempos and len(tempos - {None}) >= 3  # beatless ones and several tempos
    assert music.STIMULI["unseen"]["tempo_bpm"] not in tempos
    for spec in music.STIMULI.values():
        assert {"tempo_bpm", "key", "beat", "description"} <= set(spec)


@pytest.mark.parametrize("name", list(music.STIMULI))
def test_stimulus_is_deterministic_bounded_and_the_requested_length(name):
    a = music.make_stimulus(name, seconds=3.0, seed=1)
    assert a.shape == (3 * 44100,) and a.dtype == np.float64
    assert np.isfinite(a).all() and np.max(np.abs(a)) <= 0.9 and np.max(np.abs(a)) > 0.5
    assert np.array_equal(a, music.make_stimulus(name, seconds=3.0, seed=1))
    assert not np.array_equal(a, music.make_stimulus(name, seconds=3.0, seed=2))


def _sections(name, seconds=30.0):
    f = features.extract(music.make_stimulus(name, seconds, 0), 44100)
    return f


def test_music_changes_inside_a_recording_and_beat_presence_differs():
    """house_120 has beat and beatless sections; drone_ambient never has a clear pulse."""
    house = _sections("house_120", 40.0)
    drone = _sections("drone_ambient", 40.0)
    valid = slice(152, None)
    assert house[valid, 0].max() > 0.55 and house[valid, 0].min() < 0.35  # beat comes and goes
    assert drone[valid, 0].max() < 0.4  # no clear pulse anywhere
    for f in (house, drone):  # high-band activity varies by a factor > 10 inside one piece
        hi = f[valid, 2]
        assert hi.max() > 10 * hi.min()


def test_noise_is_white_and_beatless():
    a = music.make_stimulus("noise", 10.0, 0)
    spec = np.abs(np.fft.rfft(a)) ** 2
    bands = [spec[(np.fft.rfftfreq(len(a), 1 / 44100) > lo) & (np.fft.rfftfreq(len(a), 1 / 44100) < lo * 2)].mean()
             for lo in (200, 2000, 8000)]
    assert max(bands) / min(bands) < 1.2  # flat spectrum
    assert features.extract(a, 44100)[152:, 0].mean() < 0.3


def test_unknown_stimulus_is_a_usage_error():
    with pytest.raises(UsageError, match="unknown stimulus"):
        music.make_stimulus("polka", 1.0)
