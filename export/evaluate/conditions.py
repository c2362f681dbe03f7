"""The audio conditions of `dancer evaluate`: what each test recording hears, and its music beats.

Four conditions (the paper's Figure 3): the recording's own music, a song no training recording
used (`unseen`: the manifest's declared held-out song, else another recording's song, else the
package's synthesised stimulus), white noise and silence. Features are raw (R, T, F), aligned to
motion frames; music beats are a stimulus's tempo grid where the pulse is clear.
"""

from __future__ import annotations

import numpy as np

from engine.contract import FPS, SAMPLE_RATE
from export.evaluate import measures as em

CONDITIONS = ("own", "unseen", "noise", "silence")
CONDITION_LABELS = {"own": "own music", "unseen": "unseen song", "noise": "white noise", "silence": "silence"}
BEAT_PC_MIN = 0.3  # a tempo-grid beat counts as a music beat where pulse clarity is at least this


def stimulus_features_by_name(dataset, name: str, n_frames: int) -> np.ndarray:
    """Raw aligned features (n_frames, F) of a named stimulus: its wav in the dataset, else synthesised.
    F and the columns are the dataset's loaded feature set (the model's: `dataset.feature_names`)."""
    from engine.audio_io import load_audio
    from engine.features import align_to_frames, extract

    entry = (dataset.manifest.get("stimuli") or {}).get(name) or {}
    path = dataset.path / entry["audio"] if entry.get("audio") else None
    if path is not None and path.is_file():
        audio, sr = load_audio(path)
    else:
        from engine.music import make_stimulus

        audio, sr = make_stimulus(name, n_frames / FPS + 1.0), SAMPLE_RATE
    feats = extract(audio, sr, names=getattr(dataset, "feature_names", None))
    # Longer than the song: loop its features (the music repeats) rather than hold the last row.
    n_song = max(len(feats), 1)
    return align_to_frames(np.resize(feats, (max(n_frames, n_song), feats.shape[1])), n_frames)


def unseen_songs(dataset, recordings, n_frames: int) -> tuple[np.ndarray, list[dict]]:
    """The `unseen` condition per test recording: (R, n_frames, 3) raw features and where each came from.

    In this order: the manifest's declared held-out song (stimuli.unseen.audio, a file in the
    folder); else real music from the dataset: the song of the next recording (manifest order,
    cyclic) whose stimulus this recording was not danced to; else the package's synthesised
    `unseen` stimulus (engine.music), which the report then says is not real music."""
    declared = (dataset.manifest.get("stimuli") or {}).get("unseen") or {}
    if declared.get("audio") and (dataset.path / declared["audio"]).is_file():
        feats = stimulus_features_by_name(dataset, "unseen", n_frames)
        what = f"declared held-out song {declared['audio']} (manifest stimuli.unseen" + (
            f": {declared['description']})" if declared.get("description") else ")")
        return (np.repeat(feats[None], len(recordings), axis=0),
                [{"recording": r.id, "kind": "declared", "stimulus": "unseen", "source": what} for r in recordings])
    everyone = dataset.recordings
    out, info = [], []
    for rec in recordings:
        i = next(k for k, r in enumerate(everyone) if r.id == rec.id)
        donor = next((everyone[(i + k) % len(everyone)] for k in range(1, len(everyone))
                      if everyone[(i + k) % len(everyone)].stimulus != rec.stimulus), None)
        if donor is None:
            break
        out.append(np.resize(donor.features, (n_frames, donor.features.shape[1])))  # looped if shorter
        info.append({"recording": rec.id, "kind": "recording", "stimulus": donor.stimulus,
                     "source": f"recording {donor.id}'s song ({donor.audio_path.name}, stimulus {donor.stimulus!r})"})
    else:
        return np.stack(out), info
    feats = stimulus_features_by_name(dataset, "unseen", n_frames)
    return (np.repeat(feats[None], len(recordings), axis=0),
            [{"recording": r.id, "kind": "synthesised", "stimulus": "unseen",
              "source": "the package's synthesised 'unseen' stimulus (engine.music), not real music: the dataset "
                        "declares no held-out song and all its recordings share one song"} for r in recordings])


def condition_features(dataset, recordings, n_frames: int, sources: dict | None = None) -> dict[str, np.ndarray]:
    """{condition: (R, n_frames, 3) raw features}. Own music longer than the recording is looped.
    `sources`, when given, receives "unseen": unseen_songs' list of where each unseen song came from."""
    own = np.stack([np.resize(r.features, (n_frames, r.features.shape[1])) for r in recordings])
    out = {"own": own}
    out["unseen"], unseen_info = unseen_songs(dataset, recordings, n_frames)
    if sources is not None:
        sources["unseen"] = unseen_info
    out["noise"] = np.repeat(stimulus_features_by_name(dataset, "noise", n_frames)[None], len(recordings), axis=0)
    out["silence"] = np.zeros_like(own)  # engine.features.extract of zeros gives [0, 0, 0] rows
    return out


def stimulus_info(dataset, name: str) -> dict:
    """What is known of a stimulus: the package's (engine.music.STIMULI) updated by the manifest's."""
    from engine.music import STIMULI

    info = dict(STIMULI.get(name, {}))
    info.update((dataset.manifest.get("stimuli") or {}).get(name) or {})
    return info


def music_beats(dataset, stimulus: str, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Beat times (s) of a stimulus, and its half beats, the midpoints of neighbouring beats
    (export/evaluate/measures.py's half_beats): (beats (n,), half beats (m,)).

    A rendered song's beats are the manifest's (synth-data version 2, docs/corpus.md), every one of
    them: the renderer put a beat there, through a break without drums too, and the dataset's
    dancers lock to them (their phase-locked loop runs on the MIDI beats); its beatless stimuli are
    recordings of their own. Measured on the v2 test songs, a pulse clarity filter kept 7 of 69
    beats of the piano song and 15 of 133 of the drum-and-bass one: an alignment of a handful of beats.
    Any other stimulus has its tempo grid, kept where the pulse is clear (pc >= BEAT_PC_MIN): the
    package's stimuli put kicks on the grid k * 60 / tempo from t = 0 and have beatless sections, and
    pulse clarity is how the model hears whether a beat is there. No tempo (noise, drones): no beats.
    """
    info = stimulus_info(dataset, stimulus)
    if info.get("beats"):
        beats = np.asarray(info["beats"], dtype=float)
        beats = beats[beats < len(features) / FPS]
        return beats, em.half_beats(beats)  # midpoints of beats inside the recording lie inside it
    beats = em.beats_from_tempo(info.get("tempo_bpm") or 0.0, len(features) / FPS)

    def clear(times: np.ndarray) -> np.ndarray:
        idx = np.minimum(np.round(times * FPS).astype(int), len(features) - 1)
        return times[features[idx, 0] >= BEAT_PC_MIN] if times.size else times

    return clear(beats), clear(em.half_beats(beats))


def condition_stimuli(recordings, unseen_info: list[dict]) -> dict[str, list[str]]:
    """{condition: the stimulus name per recording}: whose tempo gives each condition's music beats."""
    return {"own": [r.stimulus for r in recordings], "unseen": [u["stimulus"] for u in unseen_info],
            "noise": ["noise"] * len(recordings), "silence": ["silence"] * len(recordings)}


def beat_periods(dataset, stimuli: dict[str, list[str]]) -> dict[str, list[float | None]]:
    """{condition: the beat period (s) of each recording's stimulus at its main tempo
    (export/evaluate/tempo_following.py's main_tempo_bpm), None without a tempo}."""
    from export.evaluate.tempo_following import main_tempo_bpm

    return {c: [60.0 / t if (t := main_tempo_bpm(stimulus_info(dataset, name))) else None for name in names]
            for c, names in stimuli.items()}


def stimulus_tempo_changes(dataset, stimuli: dict[str, list[str]]) -> dict[str, list[list[tuple]]]:
    """{condition: each recording's stimulus's tempo changes}: export/evaluate/tempo_following.py's
    tempo_changes of the stimulus's `tempo_segments` (the corpus's tempo map, docs/corpus.md, in
    the manifest's stimuli or the package's), [] for a song of one tempo or none."""
    from export.evaluate.tempo_following import tempo_changes

    return {c: [tempo_changes(stimulus_info(dataset, name).get("tempo_segments")) for name in names]
            for c, names in stimuli.items()}
