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
import subprocess
import time

import numpy as np
import pytest
import soundfile as sf

from engine import features
from cli_helpers import stop_process  # noqa: E402
from peers import need_program  # noqa: E402

JACK_RATE = 48_000
PLAY_S = 3.0

pytestmark = [pytest.mark.peers, pytest.mark.slow]  # one JACK server start each: 5-6 s
MIN_INTACT_S = 1.0  # with input lost, the stretch before the first loss still compares: at least 1 s of it


def intact_stretches(got: np.ndarray, want: np.ndarray, probe: int = 64) -> list[tuple[int, int, int]]:
    """The capture as the file with samples lost: -> [(capture start, file start, length)], in order,
    covering all of `got`; an AssertionError if some captured samples are not the file's (corrupted,
    repeated or out of order) rather than missing."""
    stretches, i, j = [], 0, 0
    while i < len(got) and j < len(want):
        n = min(len(got) - i, len(want) - j)
        diff = np.flatnonzero(got[i:i + n] != want[j:j + n])
        length = int(diff[0]) if len(diff) else n
        stretches.append((i, j, length))
        i, j = i + length, j + length
        if i >= len(got) or j >= len(want):
            break
        key = got[i:i + probe]  # samples were lost here: where in the rest of the file does it go on?
        hits = [k for k in np.flatnonzero(want[j + 1:] == key[0]) + j + 1 if np.array_equal(want[k:k + len(key)], key)]
        assert hits, f"captured samples from {i} on are not in the file after its sample {j}: not a loss"
        j = int(hits[0])
    return stretches


@pytest.fixture()
def jack(tmp_path):
    need_program("jackd", "jackd2")
    need_program("aplay", "alsa-utils")
    need_program("jack_lsp", "jackd2")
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
    want = pcm.astype(np.float64) / 32768.0
    got = captured[start:start + len(pcm)].astype(np.float64)
    stretches = intact_stretches(got, want)
    if len(stretches) == 1:  # nothing lost: the whole file, bit-exact
        assert stretches[0] == (0, 0, len(pcm)), f"capture ended before the file: {stretches}"
        length = len(pcm)
    else:
        # PortAudio lost input (a starved non-realtime server on a shared CPU drops blocks): each
        # loss must have been reported, what did arrive is the file's samples in order, bit-exact,
        # and the stretch before the first loss is compared below
        reported = mic.stats["overflows"] + mic.stats.get("lost", 0) + mic.stats.get("ring_overflows", 0)
        assert reported >= 1, f"samples lost without a reported overflow: {stretches[:4]} {mic.stats}"
        assert len(stretches) - 1 <= reported + 1, (stretches[:8], mic.stats)
        length = stretches[0][2]
        assert length >= MIN_INTACT_S * JACK_RATE, f"input lost {length / JACK_RATE:.2f} s into the file: {stretches[:8]}"
    np.testing.assert_array_equal(got[:length], want[:length])  # bit-exact capture

    # the mic's blocks, as the engine pushes them, from the file's first sample on
    stream = features.FeatureStream(mic.sample_rate)
    rows = []
    offsets = np.cumsum([0] + [len(b) for b in blocks])
    for b, o in zip(blocks, offsets[:-1]):
        lo, hi = max(o, start), min(o + len(b), start + length)
        if hi > lo:
            rows.append(stream.push(b[lo - o:hi - o]))
    live = np.concatenate(rows)
    ref = features.extract(sf.read(wav)[0][:length], JACK_RATE)
    assert live.shape == ref.shape and len(ref) >= int(MIN_INTACT_S * 30)
    if length == len(pcm):
        assert len(ref) == int(PLAY_S * 30)
    np.testing.assert_allclose(live, ref, rtol=0, atol=1e-9)
    assert ref[:, 0].max() > 0.1  # the 2 Hz beat made pulse clarity: a comparison of real features
