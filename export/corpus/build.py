"""The corpus: which songs, rendering them (two processes at most) and the manifest.

Songs: two per style, variant 0 in split "tune", variant 1 in split "heldout" (the fixed rule,
`SPLIT_RULE`), each with its own seed and a tempo from the other half of the style's range (which
half alternates by style, so neither split is the slow one). Six songs change tempo
(`TEMPO_CHANGES`): a ritardando, an accelerando and a sudden jump in each split. Plus the beatless
signals of export/corpus/nobeat.py, one of each kind per split.

Layout of DIR (paths in the manifest are relative to DIR):
  manifest.json, midi/ID.mid, audio/ID.wav (44.1 kHz mono 16-bit), degraded/ID.wav (48 kHz mono
  16-bit; absent with degraded=False), beats/ID.beats.txt (one beat time in seconds per line).
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile

from engine.audio_io import write_wav
from export.corpus import CORPUS_VERSION, DEFAULT_SECONDS, DEFAULT_SEED
from export.corpus import nobeat
from export.corpus.arrange import arrange
from export.corpus.degrade import OUT_SAMPLE_RATE_HZ, degrade
from export.corpus.midi import JITTER_STD_MAX_S, JITTER_STD_MIN_S, write_midi
from export.corpus.render import SAMPLE_RATE_HZ, SOUNDFONT_PATH, check_tools, normalise_peak, render_midi
from export.corpus.styles import STYLES
from export.corpus.tempo import TempoMap, bpm_to_tempo_us, build_tempo_map, plan_segments, tempo_us_to_bpm

MANIFEST = "manifest.json"
LEAD_IN_RANGE_S = (0.3, 1.0)  # seconds of silence before beat 0, drawn per song
TAIL_S = 2.0  # seconds after the final hit (its decay), no beats annotated there
MIN_BARS = 6
MAX_WORKERS = 2  # the machine is shared: never more than two renderers
SPLITS = ("tune", "heldout")
SPLIT_RULE = "variant 0 of each style is 'tune', variant 1 is 'heldout'; no_beat signals: one of each kind per split"
# (style, split) -> (tempo kind, ratio of the final to the initial tempo)
TEMPO_CHANGES = {
    ("piano-strings", "tune"): ("ritardando", 0.75),
    ("waltz", "heldout"): ("ritardando", 0.75),
    ("rock", "tune"): ("accelerando", 1.2),
    ("samba", "heldout"): ("accelerando", 1.2),
    ("cha-cha", "tune"): ("jump", 1.2),
    ("tango", "heldout"): ("jump", 0.8),
}


@dataclass(frozen=True)
class SongSpec:
    id: str
    style: str
    split: str
    seed: int
    bpm: float  # the initial (nominal) tempo, BPM, as written (integer microseconds per beat)
    tempo_kind: str
    change_ratio: float
    seconds: float  # target length of the file


def song_specs(seed: int = DEFAULT_SEED, seconds: float = DEFAULT_SECONDS, styles: list[str] | None = None) -> list[SongSpec]:
    """The songs of the corpus, in a fixed order; a style keeps its spec when others are left out."""
    specs = []
    for i, name in enumerate(STYLES):
        lo, hi = STYLES[name].bpm_range
        mid = (lo + hi) / 2
        for variant, split in enumerate(SPLITS):
            song_seed = seed * 100_003 + i * 101 + variant * 7 + 1
            rng = np.random.default_rng(song_seed)
            lower = (variant + i) % 2 == 0  # which half of the tempo range this variant draws from
            bpm = float(rng.uniform(lo, mid) if lower else rng.uniform(mid, hi))
            bpm = tempo_us_to_bpm(bpm_to_tempo_us(round(bpm, 1)))
            kind, ratio = TEMPO_CHANGES.get((name, split), ("constant", 1.0))
            if styles is None or name in styles:
                specs.append(SongSpec(f"{name}_{split}", name, split, song_seed, bpm, kind, ratio, float(seconds)))
    return specs


def _choose_bars(spec: SongSpec, meter: int, lead_in_s: float) -> tuple[int, TempoMap]:
    """The whole number of bars whose music (lead-in + bars + final hit + tail) comes closest to
    spec.seconds, with its tempo map (a tempo change makes the bars longer or shorter)."""
    target = spec.seconds - TAIL_S
    guess = max(MIN_BARS, int(round((target - lead_in_s) * spec.bpm / 60.0 / meter)))
    best = None
    for n_bars in range(max(MIN_BARS, guess - 6), guess + 7):
        segments = plan_segments(spec.tempo_kind, spec.bpm, n_bars * meter, meter, spec.change_ratio)
        tempo = build_tempo_map(segments, lead_in_s)
        final_s = float(tempo.beat_times_s(n_bars * meter + 1)[-1])
        err = abs(final_s - target)
        if best is None or err < best[0]:
            best = (err, n_bars, tempo)
    return best[1], best[2]


def render_song(spec: SongSpec, out: Path, degraded: bool = True) -> dict:
    """Write one song's MIDI, clean wav, degraded wav and beats file; returns its manifest entry."""
    style = STYLES[spec.style]
    rng = np.random.default_rng(spec.seed)
    lead_in_s = float(rng.uniform(*LEAD_IN_RANGE_S))
    n_bars, tempo = _choose_bars(spec, style.meter, lead_in_s)
    notes, sections, key = arrange(style, n_bars, rng)
    n_beats = n_bars * style.meter + 1  # the final hit is the last beat
    beats = tempo.beat_times_s(n_beats)
    end_s = float(beats[-1]) + TAIL_S
    end_tick = tempo.ticks_at_seconds(end_s)
    n_samples = int(np.ceil(end_s * SAMPLE_RATE_HZ))
    jitter_std_s = float(rng.uniform(JITTER_STD_MIN_S, JITTER_STD_MAX_S))

    midi_path = out / "midi" / f"{spec.id}.mid"
    write_midi(midi_path, style, notes, sections, tempo, end_tick, jitter_std_s, rng)
    clean_rel = f"audio/{spec.id}.wav"
    write_wav(out / clean_rel, normalise_peak(render_midi(midi_path, n_samples)), SAMPLE_RATE_HZ)
    entry = _entry_common(spec.id, "song", spec.split, out, clean_rel, degraded, spec.seed)
    beat_list = [float(b) for b in beats]
    _write_beats(out / "beats" / f"{spec.id}.beats.txt", beat_list)

    def at_bar(bar: int) -> float:
        return float(beats[bar * style.meter])

    sec = {s.name: s for s in sections}
    brk = sec["break"]
    events = {
        "sections": [{"name": s.name, "start_s": at_bar(s.start_bar), "bars": s.n_bars,
                      "roles": sorted(s.roles), "level": s.level} for s in sections],
        "break": {"start_s": at_bar(brk.start_bar), "end_s": at_bar(brk.start_bar + brk.n_bars),
                  "drums_out": style.has_drums},
        "drops_s": [at_bar(sec["drop"].start_bar)],
        "final_hit_s": float(beats[-1]),
    }
    segments = []
    for seg in tempo.segments:
        start_s = float(beats[seg.start_beat])
        end_b = seg.start_beat + seg.n_beats
        segments.append({"kind": seg.kind, "start_s": start_s, "end_s": float(beats[end_b]),
                         "start_beat": seg.start_beat, "n_beats": seg.n_beats,
                         "bpm_start": _written_bpm(seg.bpm_start), "bpm_end": _written_bpm(seg.bpm_end)})
        if seg.kind == "jump":
            events["tempo_jump_s"] = start_s
        elif seg.kind in ("ritardando", "accelerando"):
            events[seg.kind] = {"start_s": start_s, "end_s": float(beats[end_b])}
    entry.update({
        "style": spec.style, "meter": style.meter, "bpm": spec.bpm, "tempo_kind": spec.tempo_kind,
        "tempo_segments": segments, "key": key, "bars": n_bars,
        "beats": beat_list, "downbeats": beat_list[:: style.meter], "music_start_s": beat_list[0],
        "events": events, "jitter_std_s": jitter_std_s, "beats_path": f"beats/{spec.id}.beats.txt",
        "midi_path": f"midi/{spec.id}.mid", "lead_in_ticks": tempo.lead_in_ticks,
        "ticks_per_beat": tempo.ticks_per_beat, "description": style.description,
    })
    return entry


def _written_bpm(bpm: float) -> float:
    return tempo_us_to_bpm(bpm_to_tempo_us(bpm))


def render_no_beat(kind: str, split: str, seed: int, seconds: float, out: Path, degraded: bool = True) -> dict:
    """One beatless signal (nobeat.NO_BEAT_KINDS) as a manifest entry with beats []."""
    item_id = f"nobeat-{kind}_{split}"
    rng = np.random.default_rng(seed)
    if kind == "noise":
        audio = nobeat.white_noise(seconds, rng)
    elif kind == "babble":
        audio = nobeat.babble(seconds, rng)
    elif kind == "chord":
        audio = nobeat.sustained_chord(seconds, out / "midi" / f"{item_id}.mid")
    else:
        raise ValueError(f"unknown no-beat kind {kind!r}")
    clean_rel = f"audio/{item_id}.wav"
    write_wav(out / clean_rel, normalise_peak(audio), SAMPLE_RATE_HZ)
    _write_beats(out / "beats" / f"{item_id}.beats.txt", [])
    entry = _entry_common(item_id, "no_beat", split, out, clean_rel, degraded, seed)
    entry.update({"style": f"no_beat-{kind}", "no_beat_kind": kind, "meter": None, "bpm": None,
                  "tempo_kind": None, "tempo_segments": [], "beats": [], "downbeats": [],
                  "music_start_s": None, "events": {}, "beats_path": f"beats/{item_id}.beats.txt"})
    return entry


def _entry_common(item_id: str, kind: str, split: str, out: Path, clean_rel: str, degraded: bool, seed: int) -> dict:
    """Fields every entry has; renders the degraded file from the clean file as written."""
    clean, sr = soundfile.read(str(out / clean_rel), dtype="float64")
    entry = {"id": item_id, "kind": kind, "split": split, "seed": seed, "seconds": len(clean) / sr,
             "clean_path": clean_rel, "clean_sample_rate": sr, "degraded_path": None,
             "degraded_sample_rate": None, "degradation": None}
    if degraded:
        dirty, params = degrade(clean, sr, seed + 1)
        rel = f"degraded/{item_id}.wav"
        write_wav(out / rel, dirty, OUT_SAMPLE_RATE_HZ)
        entry.update({"degraded_path": rel, "degraded_sample_rate": OUT_SAMPLE_RATE_HZ, "degradation": params})
    return entry


def _write_beats(path: Path, beats: list[float]) -> None:
    path.write_text("".join(f"{b:.9f}\n" for b in beats))


def _fluidsynth_version() -> str:
    try:
        proc = subprocess.run(["fluidsynth", "--version"], capture_output=True, text=True, timeout=30)
        return proc.stdout.splitlines()[0].strip()
    except (OSError, IndexError, subprocess.SubprocessError):
        return "unknown"


def _job(task: tuple) -> dict:
    """Process-pool entry point: ("song", spec, out, degraded) or ("no_beat", kind, split, seed, seconds, out, degraded)."""
    if task[0] == "song":
        return render_song(*task[1:])
    return render_no_beat(*task[1:])


def build_corpus(out: Path, seed: int = DEFAULT_SEED, seconds: float = DEFAULT_SECONDS, degraded: bool = True,
                 styles: list[str] | None = None, no_beat: bool = True, workers: int = MAX_WORKERS,
                 progress: bool = False) -> dict:
    """Render the corpus into `out` (created; files of an earlier corpus there are overwritten) and
    write out/manifest.json. Returns the manifest."""
    check_tools()
    out = Path(out)
    for sub in ("midi", "audio", "beats") + (("degraded",) if degraded else ()):
        (out / sub).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tasks: list[tuple] = [("song", spec, out, degraded) for spec in song_specs(seed, seconds, styles)]
    if no_beat:
        for j, split in enumerate(SPLITS):
            for k, kind in enumerate(nobeat.NO_BEAT_KINDS):
                tasks.append(("no_beat", kind, split, seed * 100_003 + 50_000 + j * 10 + k, float(seconds), out, degraded))
    workers = max(1, min(workers, MAX_WORKERS, os.cpu_count() or 1, len(tasks)))
    entries: dict[int, dict] = {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(tasks), desc="rendering", unit="song")
    if workers == 1:
        for i, task in enumerate(tasks):
            entries[i] = _job(task)
            if bar is not None:
                bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(_job, task): i for i, task in enumerate(tasks)}
            for fut in as_completed(futures):
                entries[futures[fut]] = fut.result()
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()
    manifest = {
        "corpus_version": CORPUS_VERSION, "seed": seed, "seconds": float(seconds), "degraded": degraded,
        "clean_sample_rate": SAMPLE_RATE_HZ, "degraded_sample_rate": OUT_SAMPLE_RATE_HZ if degraded else None,
        "soundfont": str(SOUNDFONT_PATH), "soundfont_licence": "MIT (Debian fluid-soundfont-gm, FluidR3_GM by Frank Wen)",
        "fluidsynth": _fluidsynth_version(), "split_rule": SPLIT_RULE,
        "styles": sorted({e["style"] for e in entries.values() if e["kind"] == "song"}, key=list(STYLES).index),
        "render_seconds": round(time.perf_counter() - t0, 2),
        "songs": [entries[i] for i in range(len(tasks))],
    }
    tmp = out / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, out / MANIFEST)  # the manifest appears whole, last: its presence means done
    return manifest


def load_manifest(corpus_dir: Path) -> dict:
    """The manifest with every *_path turned into an absolute path."""
    corpus_dir = Path(corpus_dir)
    manifest = json.loads((corpus_dir / MANIFEST).read_text())
    for e in manifest["songs"]:
        for k in ("clean_path", "degraded_path", "beats_path", "midi_path"):
            if e.get(k):
                e[k] = str(corpus_dir / e[k])
    return manifest

