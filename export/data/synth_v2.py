"""`dancer synth-data` version 2: dancers on the music's clock, to instrument recordings.

Version 1 (export/data/synth.py) has four tempos (75-140 BPM) of synthesised tones and a dancer whose
own oscillator is pulled to a constant tempo grid: a model can memorise four rhythms. Here:

- **Music**: songs rendered from MIDI with FluidSynth and the General MIDI soundfont (the corpus
  renderer, export/corpus/), 14 styles, tempos drawn log-uniform over 60-180 BPM, a third of the
  songs with a tempo change (ritardando, accelerando or a jump), 3/4 and 4/4, breaks with the
  drums out and drops; half of them heard as a microphone hears them (room, noise, limiter:
  export/corpus/degrade.py, back at 44.1 kHz). The beats come from the MIDI, exactly. Plus a
  sustained chord danced without a beat, and white noise (for evaluation, not danced).
- **Held-out tempos**: the test songs are at HELD_OUT_TEMPOS_BPM; no training or validation song
  has any tempo within HELD_OUT_BAND of them, so evaluate's tempo following is on tempos the
  model never saw.
- **Dancers**: each with its own movement rate (PREFERRED_RATE_HZ: where its bounce feels
  comfortable); on a song it dances at the simple ratio (a bounce on every beat or every other)
  that brings it closest to that rate, arms on the bounce or, fast, every other one (`arm_ratio`), and a sway over
  the bar (`bar_sway`). The step phase is a phase-locked loop on the song's beat phase: its
  frequency follows the beat's with time constant FOLLOW_TAU_S (a dancer hears a tempo change
  within a second or two), its phase pulled to the beat with strength BEAT_PULL_RAD_S x
  (PULL_FLOOR + body drive); without a beat it runs free at the dancer's own rate. The joint angles,
  the drives (pulse clarity -> body, flux_high -> hands and head, flux_low -> bounce) and the
  couplings are version 1's (export/data/synth.py `dance`, the same COUPLINGS and measured r).

The manifest documents each coupling as version 1 does, each recording's tempo ratios
("tempo_ratios"), each song's beats, tempo segments and meter (manifest "stimuli"), and declares an
`unseen` song (a held-out song at a held-out tempo, with a tempo jump) for evaluate.
"""

from __future__ import annotations

import json
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import soundfile as sf
from tqdm import tqdm

from engine.audio_io import write_wav
from engine.contract import AUDIO_DIR, FPS, JOINTS, MANIFEST_NAME, MOTION_DIR, SAMPLE_RATE, SPLITS
from engine.errors import UsageError
from export.corpus.build import SongSpec, render_song
from export.corpus.degrade import OUT_SAMPLE_RATE_HZ, resample
from export.corpus.nobeat import sustained_chord, white_noise
from export.corpus.render import check_tools, normalise_peak
from export.corpus.styles import STYLES
from export.data.synth import (COUPLINGS, coupling_summary, dance, dancer_style, drive_ranges, drives,
                               measured_couplings, ou_walk, stimulus_features)

DATASET_VERSION = "synth-v2"
TEMPO_RANGE_BPM = (60.0, 180.0)
HELD_OUT_TEMPOS_BPM = (70.0, 104.0, 137.0, 166.0)  # the test songs' tempos
HELD_OUT_BAND = 0.04  # no training song within +-4 % of a held-out tempo, before or after a change
STYLE_RANGE_STRETCH = 1.2  # a style plays up to 20 % outside its own range (export/corpus/styles.py)
CHANGE_KINDS = (("ritardando", 0.85), ("accelerando", 1.15), ("jump", 1.25), ("jump", 0.8))
CHANGE_EVERY = 3  # one song in three changes tempo
DEGRADED_FRACTION = 0.5  # of the songs heard through the microphone chain
PREFERRED_RATE_HZ = (1.1, 2.2)  # a dancer's comfortable bounce rate, drawn per dancer
# Bounces a beat a dancer may choose: on the beat or half time. (Double time was tried: the joints'
# speed then peaks at 4x the beat, which no dancer of real songs does: its speed peaks at 1/2-2x.)
STEP_RATIOS = (0.5, 1.0)
HALF_ARMS_ABOVE_HZ = 1.8  # a dancer with slow arms swings them every other bounce above this rate
FOLLOW_TAU_S = 0.8  # seconds: the dancer's tempo follows the beat's with this time constant
BEAT_PULL_RAD_S = 8.0  # rad/s: phase pull at full body drive (version 1's)
PULL_FLOOR = 0.25  # the pull's part that does not need a clear pulse (a break keeps the beat)
MAX_WORKERS = 2


# ---------------------------------------------------------------- songs


def _in_held_out_band(bpm: float) -> bool:
    return any(abs(bpm / h - 1.0) < HELD_OUT_BAND for h in HELD_OUT_TEMPOS_BPM)


def _style_for(bpm: float, rng: np.random.Generator) -> str:
    """A style whose own tempo range holds bpm (four times in five, where there is one), else one
    whose range stretched by STYLE_RANGE_STRETCH does (the nearest where none does)."""
    own = [n for n, s in STYLES.items() if s.bpm_range[0] <= bpm <= s.bpm_range[1]]
    if own and rng.uniform() < 0.8:
        return own[int(rng.integers(len(own)))]
    fits = [n for n, s in STYLES.items()
            if s.bpm_range[0] / STYLE_RANGE_STRETCH <= bpm <= s.bpm_range[1] * STYLE_RANGE_STRETCH]
    if not fits:
        fits = [min(STYLES, key=lambda n: min(abs(np.log(bpm / b)) for b in STYLES[n].bpm_range))]
    return fits[int(rng.integers(len(fits)))]


def song_plan(n_songs: int, seed: int, seconds: float) -> list[SongSpec]:
    """The training/validation songs (split "train") then the test songs (split "test", one per
    held-out tempo, the second and fourth with a tempo change) and the declared unseen song."""
    rng = np.random.default_rng([seed, 2002])
    specs = []
    while len(specs) < n_songs:
        i = len(specs)
        kind, ratio = ("constant", 1.0)
        if i % CHANGE_EVERY == CHANGE_EVERY - 1:  # every third song changes tempo, the kinds in turn
            kind, ratio = CHANGE_KINDS[(i // CHANGE_EVERY) % len(CHANGE_KINDS)]
        bpm = float(np.exp(rng.uniform(*np.log(TEMPO_RANGE_BPM))))
        end = bpm * ratio
        if _in_held_out_band(bpm) or _in_held_out_band(end) or not TEMPO_RANGE_BPM[0] <= end <= TEMPO_RANGE_BPM[1]:
            continue
        lo, hi = sorted((bpm, end))
        if kind != "jump" and any(lo < h < hi for h in HELD_OUT_TEMPOS_BPM):  # a ramp through a held-out tempo
            continue
        style = _style_for(bpm, rng)
        specs.append(SongSpec(f"s{i:02d}_{style}_{bpm:.0f}", style, "train", seed * 100_003 + 3000 + i,
                              round(bpm, 1), kind, ratio, float(seconds)))
    test_changes = {1: ("jump", 1.2), 3: ("ritardando", 0.85)}
    for j, bpm in enumerate(HELD_OUT_TEMPOS_BPM):
        kind, ratio = test_changes.get(j, ("constant", 1.0))
        style = _style_for(bpm, rng)
        specs.append(SongSpec(f"test{j}_{style}_{bpm:.0f}", style, "test", seed * 100_003 + 4000 + j,
                              bpm, kind, ratio, float(seconds)))
    style = _style_for(HELD_OUT_TEMPOS_BPM[2], rng)
    specs.append(SongSpec(f"unseen_{style}", style, "unseen", seed * 100_003 + 4100, HELD_OUT_TEMPOS_BPM[2],
                          "jump", 0.8, float(seconds)))
    return specs


def _render(task: tuple) -> dict:
    """Process-pool entry: render one song into out (audio/ID.wav at 44.1 kHz, midi/, beats/);
    with `heard` the wav is the degraded (microphone) version, resampled back to 44.1 kHz."""
    spec, out, heard = task
    entry = render_song(spec, out, degraded=heard)
    if heard:
        dirty, _ = sf.read(str(out / entry["degraded_path"]), dtype="float64")
        write_wav(out / entry["clean_path"], normalise_peak(resample(dirty, OUT_SAMPLE_RATE_HZ, SAMPLE_RATE)),
                    SAMPLE_RATE)
        (out / entry["degraded_path"]).unlink()
        entry["heard_through"] = "microphone chain (export/corpus/degrade.py), resampled to 44.1 kHz"
    return entry


# ---------------------------------------------------------------- dancers


def beat_index(beats: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Continuous beat count at times t (T,): k at beat k, linear between beats, extrapolated at the
    first and last periods outside them. beats (B,) seconds, B >= 2."""
    k = np.interp(t, beats, np.arange(len(beats), dtype=float))
    first, last = beats[1] - beats[0], beats[-1] - beats[-2]
    k = np.where(t < beats[0], (t - beats[0]) / first, k)
    return np.where(t > beats[-1], len(beats) - 1 + (t - beats[-1]) / last, k)


def dancer_rates(dancer: int, seed: int) -> dict:
    """A dancer's own tempo habits (version 2), fixed for all its recordings."""
    rng = np.random.default_rng([seed, 2000 + dancer])
    return {"preferred_rate_hz": float(rng.uniform(*PREFERRED_RATE_HZ)),
            "slow_arms": bool(rng.uniform() < 0.5),
            "bar_sway": float(rng.uniform(0.0, 0.12)),
            "phase_offset": float(rng.normal(0.0, 0.15))}  # radians: a dancer a touch ahead or behind


def step_ratio(bpm: float, preferred_hz: float) -> float:
    """The simple ratio (bounces a beat) that brings bpm closest to the preferred rate, in log."""
    return min(STEP_RATIOS, key=lambda m: abs(np.log(bpm / 60.0 * m / preferred_hz)))


def locked_phase(beats: np.ndarray | None, ratio: float, body: np.ndarray, rates: dict,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """-> (step phase (T,), the beat count (T,) or zeros). A phase-locked loop on ratio x the beat
    phase (module docstring); with no beats, a free oscillator at the dancer's own rate."""
    n = len(body)
    dt = 1.0 / FPS
    t = np.arange(n) * dt
    ph = rng.uniform(0, 2 * np.pi)
    phi = np.empty(n)
    if beats is None or len(beats) < 2:
        w = 2 * np.pi * rates["preferred_rate_hz"] * (1.0 + ou_walk(rng, n, 4.0, 0.06))
        for i in range(n):
            phi[i] = ph
            ph += dt * w[i]
        return phi, np.zeros(n)
    k = beat_index(beats, t)
    target = 2 * np.pi * ratio * k + rates["phase_offset"]
    w_target = np.gradient(target, dt)
    pull = BEAT_PULL_RAD_S * (PULL_FLOOR + body)
    a = np.exp(-dt / FOLLOW_TAU_S)
    w = w_target[0] * (1.0 + 0.1 * rng.standard_normal())  # the first guess of the tempo
    for i in range(n):
        phi[i] = ph
        w = a * w + (1 - a) * w_target[i]
        ph += dt * (w + pull[i] * np.sin(target[i] - ph))
    return phi, k


def _split_recordings(ids: list[tuple[str, str]], rng: np.random.Generator) -> dict[str, str]:
    """Test recordings are those of test songs; ~10 % of the rest validation."""
    out = {rid: "test" for rid, split in ids if split == "test"}
    rest = [rid for rid, split in ids if split != "test"]
    n_val = max(1, int(round(0.1 * len(rest))))
    for k, idx in enumerate(rng.permutation(len(rest))):
        out[rest[idx]] = "val" if k < n_val else "train"
    return out


def _render_songs(out: Path, specs: list[SongSpec], seed: int, seconds: float, progress: bool, workers: int) -> list[dict]:
    """Render every song (two processes at most), the chord and the noise; -> the songs' entries."""
    heard_rng = np.random.default_rng([seed, 2003])
    tasks = [(spec, out, bool(heard_rng.uniform() < DEGRADED_FRACTION)) for spec in specs]
    with ProcessPoolExecutor(max_workers=max(1, min(workers, MAX_WORKERS))) as pool:
        entries = list(tqdm(pool.map(_render, tasks), total=len(tasks), desc="rendering songs", unit="song",
                            disable=not progress))
    shutil.rmtree(out / "degraded", ignore_errors=True)
    n_chord = int(round(seconds * SAMPLE_RATE))
    chord = normalise_peak(sustained_chord(seconds, out / "midi" / "chord.mid"))[:n_chord]
    write_wav(out / AUDIO_DIR / "chord.wav", chord, SAMPLE_RATE)
    noise = normalise_peak(white_noise(seconds, np.random.default_rng([seed, 2004])))
    write_wav(out / AUDIO_DIR / "noise.wav", noise, SAMPLE_RATE)
    return entries


def _dance_jobs(entries: list[dict], dancers: int, test_dancers: int) -> list[tuple[int, str, str]]:
    """(dancer, stimulus, split): every dancer dances every training song and the chord; each test
    song has test_dancers dancers, a different set each song."""
    tests = [e["id"] for e in entries if e["split"] == "test"]
    jobs = []
    for e in entries:
        if e["split"] == "train":
            jobs += [(d, e["id"], "train") for d in range(1, dancers + 1)]
        elif e["split"] == "test":
            j = tests.index(e["id"])
            jobs += [(1 + (j * test_dancers + q) % dancers, e["id"], "test") for q in range(test_dancers)]
    return jobs + [(d, "chord", "train") for d in range(1, dancers + 1)]


def dance_recording(song: dict | None, feats: np.ndarray, dancer: int, seed: int, rng: np.random.Generator,
                    ranges: dict) -> tuple[np.ndarray, dict]:
    """One dancer to one song (None: the beatless chord) -> (root-centred motion (T, 22, 3), its tempo ratios)."""
    style, rates = dancer_style(dancer, seed), dancer_rates(dancer, seed)
    ratio, arm_ratio, beats, meter = 1.0, 1.0, None, 4
    if song is not None:
        bpm0 = song["tempo_segments"][0]["bpm_start"]
        ratio = step_ratio(bpm0, rates["preferred_rate_hz"])
        arm_ratio = 0.5 if rates["slow_arms"] and bpm0 / 60.0 * ratio > HALF_ARMS_ABOVE_HZ else 1.0
        beats, meter = np.asarray(song["beats"]), song["meter"]
    style.update(arm_ratio=arm_ratio, bar_sway=rates["bar_sway"])
    phi, k = locked_phase(beats, ratio, drives(feats, ranges)["body"], rates, rng)
    _, motion = dance(feats, None, style, ranges, rng, phase=phi, bar_phase=2 * np.pi * k / meter)
    return motion, {"steps_per_beat": ratio, "arm_swings_per_step": arm_ratio,
                    "bar_sway_rad": round(rates["bar_sway"], 4), "preferred_rate_hz": round(rates["preferred_rate_hz"], 3)}


def _stimuli(entries: list[dict]) -> dict:
    """The manifest's "stimuli": each song (the held-out one as `unseen`) with its beats and tempo map."""
    stimuli = {}
    for e in entries:
        stimuli["unseen" if e["split"] == "unseen" else e["id"]] = {
            "audio": e["clean_path"], "description": f"{e['style']}: {e['description']}",
            "tempo_bpm": e["tempo_segments"][0]["bpm_start"], "tempo_segments": e["tempo_segments"],
            "beats": e["beats"], "meter": e["meter"], "key": e["key"], "beat": True, "style": e["style"],
            "in_training": e["split"] == "train", "split": e["split"], "heard_through": e.get("heard_through", "clean"),
            "midi": e["midi_path"], "events": e["events"]}
    stimuli["chord"] = {"audio": f"{AUDIO_DIR}/chord.wav", "description": "a sustained chord, no beat",
                        "tempo_bpm": None, "beat": False, "in_training": True}
    stimuli["noise"] = {"audio": f"{AUDIO_DIR}/noise.wav", "description": "white noise (evaluation only)",
                        "tempo_bpm": None, "beat": False, "in_training": False}
    return stimuli


def write_dataset(out_dir, seed: int = 0, seconds: float = 60.0, dancers: int = 6, songs: int = 24,
                  test_dancers: int = 2, progress: bool = True, workers: int = MAX_WORKERS) -> Path:
    """Write the version-2 dataset folder and return its path (see the module docstring)."""
    out = Path(out_dir)
    if dancers < 1 or songs < 1 or not seconds >= 10.0 or not 1 <= test_dancers <= dancers:
        raise UsageError(f"need dancers >= 1, songs >= 1, seconds >= 10 and 1 <= test dancers <= dancers, "
                         f"got {dancers}, {songs}, {seconds}, {test_dancers}")
    try:
        for sub in (MOTION_DIR, AUDIO_DIR, "midi", "beats", "degraded"):
            (out / sub).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot write the dataset to {out}: {exc.strerror or exc}") from None
    check_tools()
    t0 = time.perf_counter()
    entries = _render_songs(out, song_plan(songs, seed, seconds), seed, seconds, progress, workers)
    song_by_id = {e["id"]: e for e in entries}
    n_frames = int(round(seconds * FPS))
    jobs = _dance_jobs(entries, dancers, test_dancers)
    feats = {}
    for name in tqdm(sorted({name for _, name, _ in jobs}), desc="features", disable=not progress, leave=False):
        audio, _ = sf.read(str(out / AUDIO_DIR / f"{name}.wav"), dtype="float64")
        feats[name] = stimulus_features(audio, n_frames)
    ranges = drive_ranges()
    ids = [(f"d{d}_{name}", split) for d, name, split in jobs]
    split_of = _split_recordings(ids, np.random.default_rng([seed, 7]))
    recordings, per_coupling = [], {i: [] for i in range(len(COUPLINGS))}
    for (d, name, _), (rid, _) in tqdm(list(zip(jobs, ids)), desc="dancing", disable=not progress):
        rng = np.random.default_rng([seed, d, sum(map(ord, name))])
        motion, ratios = dance_recording(song_by_id.get(name), feats[name], d, seed, rng, ranges)
        np.save(out / MOTION_DIR / f"{rid}.npy", motion.astype(np.float32))
        rs = measured_couplings(motion, feats[name])
        for i, r in enumerate(rs):
            per_coupling[i].append(r)
        recordings.append({"id": rid, "motion": f"{MOTION_DIR}/{rid}.npy", "audio": f"{AUDIO_DIR}/{name}.wav",
                           "dancer": f"d{d}", "stimulus": name, "take": 1, "split": split_of[rid], "frames": n_frames,
                           "coupling_r": {f"{c['measure']}~{c['feature']}": round(r, 4) for c, r in zip(COUPLINGS, rs)},
                           "tempo_ratios": ratios})
    manifest = {
        "id": f"{DATASET_VERSION}-seed{seed}-{dancers}x{songs}-{seconds:g}s",
        "version": 2, "seed": seed, "fps": FPS, "joints": list(JOINTS), "sample_rate": SAMPLE_RATE,
        "seconds": seconds, "generator": "export/data/synth_v2.py", "recordings": recordings,
        "splits": {k: sum(1 for r in recordings if r["split"] == k) for k in SPLITS},
        "couplings": coupling_summary(per_coupling),
        "tempo": {"range_bpm": list(TEMPO_RANGE_BPM), "held_out_bpm": list(HELD_OUT_TEMPOS_BPM),
                  "held_out_band": HELD_OUT_BAND, "step_ratios": list(STEP_RATIOS),
                  "preferred_rate_hz": list(PREFERRED_RATE_HZ), "follow_tau_s": FOLLOW_TAU_S,
                  "description": "each dancer bounces at the ratio of the song's initial tempo closest to its "
                                 "preferred rate; a phase-locked loop on the MIDI beats (export/data/synth_v2.py)"},
        "beat_locking": {"feature": "the song's MIDI beats", "pull_rad_s": BEAT_PULL_RAD_S, "pull_floor": PULL_FLOOR,
                         "description": "step phase pulled to steps_per_beat x the beat phase with strength "
                                        "pull_rad_s * (pull_floor + body drive); bounce deepest on the dancer's beat"},
        "drive_ranges": {k: list(v) for k, v in ranges.items()},
        "render_seconds": round(time.perf_counter() - t0, 1),
        "stimuli": _stimuli(entries),
    }
    (out / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1))
    return out
