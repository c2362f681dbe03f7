"""engine/wav_appender.py: a growing 16-bit WAV, valid (read by libsndfile) after every flush."""

from __future__ import annotations

import numpy as np
import soundfile

from engine.wav_appender import WavAppender


def test_the_wav_is_readable_at_every_flush_and_holds_the_samples_exactly(tmp_path):
    rng = np.random.default_rng(0)
    audio = (rng.integers(-32768, 32767, (3000, 2)) / 32768).astype(np.float32)  # exact in 16 bits
    path = tmp_path / "live.wav"
    wav = WavAppender(path, 48_000, 2)
    wav.append(audio[:1000])
    wav.flush()
    wav.append(audio[1000:2500])  # not flushed: a crash now loses these, not the file
    read, rate = soundfile.read(path, dtype="float32")
    assert rate == 48_000 and np.array_equal(read, audio[:1000])
    wav.append(audio[2500:])
    wav.close()
    assert np.array_equal(soundfile.read(path, dtype="float32")[0], audio)


def test_out_of_range_and_nan_samples_are_clipped_not_wrapped(tmp_path):
    path = tmp_path / "clip.wav"
    wav = WavAppender(path, 44_100, 1)
    wav.append(np.array([2.0, -2.0, np.nan, 0.5]))
    wav.append(np.zeros((4, 2)))  # the wrong channel count: not this source's audio, dropped
    wav.close()
    read = soundfile.read(path, dtype="int16")[0]
    assert read.tolist() == [32767, -32768, 0, 16384]
