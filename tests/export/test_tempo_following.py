"""export/evaluate/tempo_following.py on constructed motion: the dominant rhythm of a swing at a known
frequency, the simple ratios of a tempo, and the follow time of a rhythm that switches."""

from __future__ import annotations

import numpy as np
import pytest

from engine.contract import FPS
from export.data.synth_v2 import beat_index
from export.evaluate import tempo_following as tf
from project_files import load_script

SWING_JOINTS = (3, 4, 5, 7, 8, 9, 13, 14, 18, 19)  # elbows, wrists, hands, knees, ankles
SWING_AMPLITUDE_M = 0.15
NOISE_M = 0.002


def swinging(rhythm_hz, seconds: float, seed: int = 0) -> np.ndarray:
    """(T, 22, 3) metres: limbs swinging back and forth at half of rhythm_hz (a swing is fastest twice
    per cycle, so its speed rhythm is rhythm_hz). rhythm_hz: a number or a (T,) array over time."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds * FPS))
    rate = np.broadcast_to(np.asarray(rhythm_hz, dtype=np.float64), (n,))
    phase = 2 * np.pi * np.cumsum(rate / 2) / FPS + rng.uniform(0, 2 * np.pi)  # the swing's phase, continuous
    motion = np.repeat(rng.uniform(-0.5, 0.5, (1, 22, 3)), n, axis=0)
    for j in SWING_JOINTS:
        motion[:, j, 0] += SWING_AMPLITUDE_M * np.sin(phase)
        motion[:, j, 2] += 0.5 * SWING_AMPLITUDE_M * np.sin(phase)
    return motion + NOISE_M * rng.standard_normal(motion.shape)


@pytest.mark.parametrize("rhythm_hz", [0.8, 1.37, 2.0, 3.1, 4.6])
def test_the_dominant_rhythm_of_a_known_swing_is_found_within_2_percent(rhythm_hz):
    for seconds in (60.0, tf.FOLLOW_WINDOW_S):  # a recording, and one sliding window
        found = tf.dominant_rhythm_hz(tf.speed_signal(swinging(rhythm_hz, seconds, seed=int(10 * rhythm_hz))))
        assert found == pytest.approx(rhythm_hz, rel=0.02), seconds


def test_a_motionless_or_too_short_motion_has_no_rhythm():
    still = np.zeros((600, 22, 3))
    assert tf.dominant_rhythm_hz(tf.speed_signal(still)) is None
    assert tf.dominant_rhythm_hz(tf.speed_signal(swinging(2.0, 1.0))) is None
    with pytest.raises(ValueError):
        tf.speed_signal(np.zeros((600, 66)))


@pytest.mark.parametrize("ratio", [0.5, 1.0, 2.0, 0.25])
def test_simple_ratios_of_the_tempo_are_recognised(ratio):
    tempo_bpm = 97.0
    rhythm_hz = ratio * tempo_bpm / 60 * 1.03  # 3 % off: inside the tolerance
    assert tf.nearest_ratio(rhythm_hz, tempo_bpm) == (ratio, pytest.approx(0.03))
    assert tf.follows(rhythm_hz, tempo_bpm)


@pytest.mark.parametrize("ratio", [1.3, 0.75, 1.5, 0.38])
def test_ratios_between_the_simple_ones_do_not_follow(ratio):
    tempo_bpm = 120.0
    rhythm_hz = ratio * tempo_bpm / 60
    _, distance = tf.nearest_ratio(rhythm_hz, tempo_bpm)
    assert distance > tf.FOLLOW_TOLERANCE and not tf.follows(rhythm_hz, tempo_bpm)
    assert not tf.follows(None, tempo_bpm)


def test_tempo_measures_of_a_dance_on_the_beat_and_off_it():
    on = tf.tempo_measures(swinging(2 * 110 / 60, 30.0), 110.0)  # twice the beat
    assert on["tempo_ratio"] == 2.0 and on["tempo_ratio_distance"] < 0.02 and on["tempo_follows"] == 1.0
    off = tf.tempo_measures(swinging(1.3 * 110 / 60, 30.0), 110.0)
    assert off["tempo_follows"] == 0.0 and off["tempo_ratio_distance"] > tf.FOLLOW_TOLERANCE
    none = tf.tempo_measures(swinging(2.0, 30.0), None)  # no tempo (noise, silence): only the rhythm
    assert none["rhythm_hz"] == pytest.approx(2.0, rel=0.02) and none["tempo_follows"] is None


# switches whose old tempo is no simple ratio of the new one (±10 %), dancing at once, or late
@pytest.mark.parametrize("old_bpm, new_bpm", [(120.0, 87.0), (87.0, 120.0), (60.0, 150.0), (140.0, 75.0)])
@pytest.mark.parametrize("lag_s", [0.0, 1.5, 3.0])
def test_the_follow_time_of_a_switch_is_within_half_a_second_of_the_truth(old_bpm, new_bpm, lag_s):
    change_s = 20.0
    t = np.arange(int(45 * FPS)) / FPS
    rhythm = np.where(t < change_s + lag_s, old_bpm / 60, new_bpm / 60)  # the dance switches lag_s late
    measured = tf.follow_time_s(swinging(rhythm, 45.0, seed=3), change_s, new_bpm)
    assert measured == pytest.approx(lag_s, abs=0.5)


def test_a_dance_that_never_takes_the_new_tempo_does_not_follow():
    motion = swinging(120 / 60, 45.0)
    assert tf.follow_time_s(motion, 20.0, 87.0) is None
    assert tf.follow_time_s(motion, 44.0, 87.0) is None  # no whole window after the change


def test_changes_come_from_the_tempo_map_and_are_measured_inside_the_motion():
    segments = [{"start_s": 0.0, "bpm_start": 120.0, "bpm_end": 120.0},
                {"start_s": 20.0, "bpm_start": 87.0, "bpm_end": 87.0},
                {"start_s": 40.0, "bpm_start": 88.0, "bpm_end": 88.0}]  # +1 %: no change
    changes = tf.tempo_changes(segments)
    assert changes == [(20.0, 87.0, None)]
    t = np.arange(int(45 * FPS)) / FPS
    motion = swinging(np.where(t < 21.0, 2.0, 87 / 60), 45.0, seed=4)
    got = tf.change_measures(motion, changes)
    assert got["tempo_changes"] == 1 and got["tempo_changes_followed"] == 1.0
    assert got["tempo_follow_time_s"] == pytest.approx(1.0, abs=0.5)
    later = tf.change_measures(motion[int(25 * FPS):], changes, start_s=25.0)  # the change is before this motion
    assert later["tempo_changes"] is None and later["tempo_follow_time_s"] is None


def test_the_tracker_relock_floor_reads_when_a_tracker_takes_up_the_new_beat():
    """scripts/tracker_relock.py: a tracker that keeps the old tempo for 2.5 s after a jump from 100 to
    130 BPM, then the new beat, re-locks 2.5 s after the change; one that never takes it up, never."""
    relock = load_script("tracker_relock")
    change_s, end_s, lag_s = 20.0, 40.0, 2.5
    beats = np.concatenate([np.arange(0.5, change_s, 0.6), change_s + np.arange(0, end_s - change_s + 1, 60 / 130)])
    t = (np.arange(int(end_s * FPS)) + 1) / FPS

    def tracker(until_s):  # the old 100 BPM phase up to until_s, the true phase after it
        phase = np.where(t < until_s, 2 * np.pi * (t - 0.5) / 0.6, 2 * np.pi * beat_index(beats, t))
        return np.sin(phase), np.cos(phase)

    error = relock.phase_error(*tracker(change_s + lag_s), beats)
    assert abs(relock.phase_error(*tracker(0.0), beats)).max() < 1e-9
    assert relock.relock_s(error, change_s, end_s) == pytest.approx(lag_s, abs=0.35)
    assert relock.relock_s(relock.phase_error(*tracker(end_s), beats), change_s, end_s) is None
    # a lock half a beat off (the off-beat) reads -0.5 / +0.5 beats and no frame within the bound
    phase = 2 * np.pi * beat_index(beats, t)
    bias, within = relock.phase_bias(relock.phase_error(np.sin(phase + np.pi), np.cos(phase + np.pi), beats))
    assert abs(bias) == pytest.approx(0.5, abs=1e-6) and within == 0.0
    assert relock.phase_bias(relock.phase_error(np.sin(phase + 0.3), np.cos(phase + 0.3), beats)) == \
        pytest.approx((0.3 / (2 * np.pi), 1.0))
