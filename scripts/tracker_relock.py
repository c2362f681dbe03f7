"""How soon after a tempo change does the beat tracker hear the new beat? The floor under any
model's follow time: a model hears the beat only through beat_sin / beat_cos, so its dance cannot
move to the new tempo before the tracker's phase does.

For each song of a synth-v2 dataset whose tempo changes (its manifest's tempo_segments), the
tracker runs on the song's audio as the engine runs it (engine.features.extract), and its phase
(atan2(beat_sin, beat_cos)) is compared with the true phase between the song's MIDI beats. The
re-lock time is the first instant after the change from which every LOCK_WINDOW_S window, up to
END_MARGIN_S before the song's end, has a mean phase error under LOCK_RAD.

    .venv/bin/python scripts/tracker_relock.py data/synth2

Prints one markdown table: a row per song with a tempo change; then a second, a row per song with
beats: where the tracker's phase sits on the song's beat after its first SETTLE_S seconds (the
circular mean of the phase error, in beats: 0 on the beat, ±0.5 on the off-beat) and the fraction
of frames within LOCK_RAD of the true phase. A lock on the wrong phase shows there, not as a
re-lock time (the reggae songs' organ and bass on the off-beats, `docs/corpus.md`'s one-drop).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.audio_io import load_audio  # noqa: E402
from engine.contract import FPS  # noqa: E402
from engine.features import extract  # noqa: E402
from export.data.synth_v2 import beat_index  # noqa: E402

LOCK_RAD = 0.5  # radians of mean phase error (a twelfth of a beat) that still count as locked
LOCK_WINDOW_S = 1.0  # seconds per window of the phase error's circular mean
END_MARGIN_S = 2.0  # seconds before the last segment's end that the lock must hold up to
SETTLE_S = 10.0  # seconds from the song's start left out of the phase table: the tracker's first lock


def phase_error(beat_sin: np.ndarray, beat_cos: np.ndarray, beats_s: np.ndarray) -> np.ndarray:
    """(J,) each, the tracker's outputs at t = (j + 1) / FPS, and the true beat times (n,) s ->
    (J,) radians in (-pi, pi]: the tracker's phase minus the true phase between beats."""
    true = 2 * np.pi * beat_index(beats_s, (np.arange(len(beat_sin)) + 1) / FPS)
    return np.angle(np.exp(1j * (np.arctan2(beat_sin, beat_cos) - true)))


def relock_s(error: np.ndarray, change_s: float, end_s: float) -> float | None:
    """error (J,) radians at t = (j + 1) / FPS -> seconds from change_s until the lock holds to
    end_s - END_MARGIN_S (None if it never does)."""
    t = (np.arange(len(error)) + 1) / FPS
    width = int(round(LOCK_WINDOW_S * FPS))  # frames per window, fewer at the end
    sums = np.concatenate([[0], np.cumsum(np.exp(1j * error))])
    starts = np.arange(len(error))
    stops = np.minimum(starts + width, len(error))
    locked = np.abs(np.angle((sums[stops] - sums[starts]) / (stops - starts))) < LOCK_RAD
    last = int(np.searchsorted(t, end_s - END_MARGIN_S))
    for i in np.nonzero(t >= change_s)[0]:
        if i >= last:
            return None
        if locked[i:last].all():
            return float(t[i] - change_s)
    return None


def phase_bias(error: np.ndarray) -> tuple[float, float]:
    """error (J,) radians -> (the circular mean phase error in beats, in (-0.5, 0.5]; the fraction of
    frames within LOCK_RAD)."""
    mean = np.angle(np.exp(1j * error).mean()) / (2 * np.pi)
    return float(mean), float(np.mean(np.abs(error) < LOCK_RAD))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", type=Path, help="a synth-v2 dataset folder (dancer synth-data)")
    args = parser.parse_args(argv)
    manifest = json.loads((args.data / "manifest.json").read_text())
    print("| song | change | from -> to BPM | at (s) | tracker locked after (s) |")
    print("|---|---|---|---|---|")
    phases = []
    for name, info in manifest["stimuli"].items():
        if not info.get("beats"):
            continue
        audio, rate = load_audio(args.data / info["audio"])
        x = extract(audio, rate, beat=True)
        error = phase_error(x[:, 3], x[:, 4], np.asarray(info["beats"], float))
        phases.append((name, info.get("tempo_bpm"), *phase_bias(error[int(SETTLE_S * FPS):])))
        segments = info.get("tempo_segments") or []
        for k in range(1, len(segments)):
            before, seg = segments[k - 1], segments[k]
            end = segments[k + 1]["start_s"] if k + 1 < len(segments) else seg["end_s"]
            lag = relock_s(error, seg["start_s"], end)
            print(f"| {name} | {seg['kind']} | {before['bpm_end']:.0f} -> {seg['bpm_end']:.0f} | {seg['start_s']:.1f} | "
                  + ("never" if lag is None else f"{lag:.1f}") + " |")
    print(f"\n| song | BPM | tracker phase on the beat after {SETTLE_S:g} s (beats) | frames within {LOCK_RAD} rad |")
    print("|---|---|---|---|")
    for name, bpm, bias, within in phases:
        print(f"| {name} | {bpm:.0f} | {bias:+.2f} | {within:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
