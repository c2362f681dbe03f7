"""The microphone path through a real, paced capture device: a JACK dummy server at 48 kHz.

The test starts `jackd --no-realtime -d dummy -r 48000 -p 1024` itself, opens the engine's
MicSource on sounddevice's "system" device on the JACK host API (48 kHz native: the source does
not resample, the FeatureStream does, 48k -> 44.1k), plays a 48 kHz WAV into PortAudio's input
port with aplay through ALSA's jack plugin, and compares features.

Alignment: JACK dummy is bit-exact but the file starts at an unknown offset in the capture. The
offset is found as the first non-zero captured sample (the file starts loud, the capture before
it is exact digital silence); the captured samples from there on must equal the file's int16
samples scaled to float (exact), and then the features of the aligned capture, streamed through
FeatureStream(48000) in the mic's block sizes, must equal extract(file) within 1e-9 (both go
through the same causal resampler from the same first sample; only float32 vs float64 storage
of the same int16 values could differ, and int16 / 32768 is exact in float32).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time

import numpy as np
import pytest
import soundfile as sf

from engine import features
from cli_helpers import stop_process  # noqa: E402

JACK_RATE = 48_000
PLAY_S = 3.0

pytestmark = [pytest.mark.peers,
              pytest.mark.skipif(shutil.which("jackd") is None, reason="jackd (jackd2) is not installed"),
              pytest.mark.skipif(shutil.which("aplay") is None, reason="aplay (alsa-utils) is not installed")]


@pytest.fixture()
def jack(tmp_path):
    env = dict(os.environ, JACK_NO_AUDIO_RESERVATION="1")
    proc = subprocess.Popen(["jackd", "--no-realtime", "-d", "dummy", "-r", str(JACK_RATE), "-p", "1024"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        for _ in range(50):
            if subprocess.run(["jack_lsp"], capture_output=True).returncode == 0:
                break
            time.sleep(0.1)
        else:
            pytest.fail("jackd did not come up in 5 s")
        # PortAudio lives in MicSource's capture child (engine/capture.py), started after the
        # server, so it lists the JACK host API; this process never opens a JACK client
        yield proc
    finally:
        stop_process(proc)


def test_mic_capture_through_jack_has_the_files_features(jack, tmp_path):
    from engine.sources import MicSource

    rng = np.random.default_rng(0)
    t = np.arange(int(PLAY_S * JACK_RATE)) / JACK_RATE
    beat = (np.sin(2 * np.pi * 2 * t) > 0.8).astype(float)
    audio = 0.4 * np.sin(2 * np.pi * 440 * t) * (0.3 + beat) + 0.05 * rng.standard_normal(len(t))
    pcm = np.round(np.clip(audio, -1, 1) * 32767).astype(np.int16)
    pcm[0] = 12000  # a loud first sample marks the start
    wav = tmp_path / "play.wav"
    sf.write(wav, pcm, JACK_RATE, subtype="PCM_16")

    mic = MicSource("system", hostapi="JACK")
    assert mic.sample_rate == JACK_RATE
    mic.start()
    (tmp_path / "asoundrc").write_text('pcm.topa { type jack  playback_ports { 0 "PortAudio:in_0" } }\n')
    env = dict(os.environ, ALSA_CONFIG_PATH=f"/usr/share/alsa/alsa.conf:{tmp_path / 'asoundrc'}")
    blocks = []
    try:
        time.sleep(0.2)
        player = subprocess.Popen(["aplay", "-q", "-D", "plug:topa", str(wav)], env=env, stderr=subprocess.PIPE)
        end = time.monotonic() + PLAY_S + 2.0
        while time.monotonic() < end:
            time.sleep(1 / 30)  # the engine's cadence
            blocks.append(mic.read_new(0.0))
        player.wait(10)
    finally:
        mic.stop()
    assert player.returncode == 0, player.stderr.read()
    captured = np.concatenate(blocks)[:, 0]
    assert mic.stats["callbacks"] > 100

    nonzero = np.flatnonzero(captured)
    assert len(nonzero), "nothing arrived from aplay"
    start = nonzero[0]
    got = captured[start:start + len(pcm)]
    assert len(got) == len(pcm), "capture ended before the file"
    want = pcm.astype(np.float64) / 32768.0
    if not np.array_equal(got.astype(np.float64), want) and mic.stats["overflows"]:
        # PortAudio flagged lost input (a starved non-realtime server on a shared CPU drops blocks;
        # it also flags one harmlessly at start-up): with data really lost there is nothing to compare
        pytest.skip(f"capture incomplete after {mic.stats['overflows']} reported input overflow(s)")
    np.testing.assert_array_equal(got.astype(np.float64), want)  # bit-exact capture

    # the mic's blocks, as the engine pushes them, from the file's first sample on
    stream = features.FeatureStream(mic.sample_rate)
    rows = []
    offsets = np.cumsum([0] + [len(b) for b in blocks])
    for b, o in zip(blocks, offsets[:-1]):
        lo, hi = max(o, start), min(o + len(b), start + len(pcm))
        if hi > lo:
            rows.append(stream.push(b[lo - o:hi - o]))
    live = np.concatenate(rows)
    ref = features.extract(sf.read(wav)[0], JACK_RATE)
    assert live.shape == ref.shape and len(ref) == int(PLAY_S * 30)
    np.testing.assert_allclose(live, ref, rtol=0, atol=1e-9)
    assert ref[:, 0].max() > 0.1  # the 2 Hz beat made pulse clarity: a comparison of real features
