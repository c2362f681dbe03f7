"""`dancer evaluate`: the paper's priming experiment (its Figure 3), measured.

    dancer evaluate --model M.onnx --data DIR --out REPORT_DIR [--seconds S] [--seeds N]

Every test recording of DIR primes the model under four audio conditions — its own music, the
song no training recording used (`unseen`), white noise and silence — in two modes
(docs/contract.md): `follow` (input = the recording's pose at t with the condition's features at t;
the output is the prediction) and `generate` (PRIME_S of follow, then the model's own samples are
fed back). All conditions, recordings and seeds run as one batch, one onnxruntime call per frame;
the STABILITY_S free run (10 minutes of `generate`) is batched the same way.

Writes REPORT_DIR/report.json (every number), report.md (tables, findings, pictures),
figure3_COND.png (hand and toe trajectories and keyframes: recording, follow, generate),
measures.png (bar chart across conditions), stability.png and, when the training metrics are
found, learning_curves.png. The measures are defined in export/eval_measures.py; the couplings use
export/measures.py, the same code that measured the dataset's true couplings.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from engine.errors import UsageError
from engine.loop import ResetGlide, good_output, margin_units
from engine.normalise import pose_to_unit
from export import eval_measures as em

FPS = 30  # motion frames per second (contract)
CONDITIONS = ("own", "unseen", "noise", "silence")
CONDITION_LABELS = {"own": "own music", "unseen": "unseen song", "noise": "white noise", "silence": "silence"}
MODES = ("follow", "generate")
DEFAULT_SECONDS = 60.0  # seconds of each test recording used (the synthetic recordings are 60 s)
DEFAULT_SEEDS = 5  # sampled rollouts per recording, condition and mode
MIN_SECONDS = 3.0  # seconds: the prime plus a second of scored frames
MAX_SEEDS = 64
PRIME_S = 2.0  # seconds of follow before `generate` feeds back its own samples
SCORE_FROM_S = 1.0  # seconds: NLL and motion measures start here (the LSTM starts from zeros)
# Seconds per block for the spread of NLL within recordings, and the independent units of the
# listening verdict: a dance's NLL is correlated over seconds (phrases, tempo), so 10 s blocks
# understated the standard error; blocks of 20 s or more are close to independent.
NLL_BLOCK_S = 20.0
STABILITY_S = 600.0  # seconds of free-running `generate` for the stability measure
STABILITY_SEEDS = 3  # free runs per condition (the first test recording primes them)
BEAT_PC_MIN = 0.3  # a tempo-grid beat counts as a music beat where pulse clarity is at least this
BASE_SEED = 0


# ----- inputs -----------------------------------------------------------------------------------


def _stimulus_features(dataset, name: str, n_frames: int) -> np.ndarray:
    """Raw aligned features (n_frames, F) of a named stimulus: its wav in the dataset, else synthesised.
    F and the columns are the dataset's loaded feature set (the model's: `dataset.feature_names`)."""
    from engine.audio_io import load_audio
    from engine.features import align_to_frames, extract

    entry = (dataset.manifest.get("stimuli") or {}).get(name) or {}
    path = dataset.path / entry["audio"] if entry.get("audio") else None
    if path is not None and path.is_file():
        audio, sr = load_audio(path)
    else:
        from engine.music import SAMPLE_RATE, make_stimulus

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
        feats = _stimulus_features(dataset, "unseen", n_frames)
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
    feats = _stimulus_features(dataset, "unseen", n_frames)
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
    out["noise"] = np.repeat(_stimulus_features(dataset, "noise", n_frames)[None], len(recordings), axis=0)
    out["silence"] = np.zeros_like(own)  # engine.features.extract of zeros gives [0, 0, 0] rows
    return out


def _stimulus_info(dataset, name: str) -> dict:
    from engine.music import STIMULI

    info = dict(STIMULI.get(name, {}))
    info.update((dataset.manifest.get("stimuli") or {}).get(name) or {})
    return info


def music_beats(dataset, stimulus: str, features: np.ndarray) -> np.ndarray:
    """Beat times (s) of a stimulus: its tempo grid where the pulse is clear (pc >= BEAT_PC_MIN).

    The package's stimuli put kicks on the grid k * 60 / tempo from t = 0 and have beatless sections;
    pulse clarity is how the model hears whether a beat is there. No tempo (noise, drones): no beats.
    """
    info = _stimulus_info(dataset, stimulus)
    tempo = info.get("tempo_bpm")
    beats = em.beats_from_tempo(tempo or 0.0, len(features) / FPS)
    if beats.size == 0:
        return beats
    idx = np.minimum(np.round(beats * FPS).astype(int), len(features) - 1)
    return beats[features[idx, 0] >= BEAT_PC_MIN]


def read_metrics(model, model_path: Path, metrics_path: str | None) -> list[dict]:
    """Training curves: --metrics CSV, else meta["training"]["metrics"], else M.metrics.csv / metrics.csv beside M."""
    candidates = [Path(metrics_path)] if metrics_path else []
    embedded = (model.meta.get("training") or {}).get("metrics") or (model.meta.get("training") or {}).get("history")
    if not candidates and isinstance(embedded, list) and embedded:
        return [dict(row) for row in embedded]
    candidates += [model_path.with_suffix(".metrics.csv"), model_path.parent / "metrics.csv"]
    for path in candidates:
        if path.is_file():
            try:
                with path.open() as f:
                    return [{k: float(v) for k, v in row.items() if v not in (None, "")} for row in csv.DictReader(f)]
            except (OSError, ValueError) as exc:
                raise UsageError(f"{path}: not a readable metrics CSV ({exc})") from None
        elif metrics_path and path == Path(metrics_path):
            raise UsageError(f"{path}: no such metrics file")
    return []


# ----- the batched rollout ----------------------------------------------------------------------


def rollout(model, follow_frames: np.ndarray, gen_features: np.ndarray, gen_prime: np.ndarray, samples: int,
            targets: np.ndarray | None, seed: int, temperature: float, sigma_temperature: float,
            desc: str = "rollout", progress: bool = True, guard: bool = True) -> dict:
    """Follow and generate rows in one batch, one `model.step` per frame.

    guard: the generate rows follow the live engine's bad-output rule (engine/loop.py): a draw that
    is not finite or leaves the divergence margin puts that row's state and pose back where they
    were right after the prime (counted in `resets`, (Ng,); those that broke the body-plausibility
    rule also in `collapses`), and `generate` holds what the engine
    would emit (the ResetGlide from the last good pose), not the snapped poses it feeds back.
    guard=False is the bare model, for the stability measure.

    follow_frames (Nf, T, 66+F) model inputs; each follow row's prediction is sampled `samples` times.
    gen_features (Ng, T, F) normalised features; gen_prime (Ng, P, 66) units fed before free running.
    targets (Nf, T, 66) units: the true poses the follow rows are scored against (or None).
    Returns nll (Nf, T) nats (NaN at t = 0), mean (Nf, T, 66) mixture means in units,
    follow (Nf * samples, T, 66) and generate (Ng, T, 66) sampled units, float32; row f * samples + s
    is follow row f's sample s. Frame 0 of each output is the input pose of frame 0.
    """
    from engine.sampler import MixtureSampler

    nf, T, width = follow_frames.shape
    ng, P = gen_prime.shape[0], gen_prime.shape[1]
    n_dim = width - gen_features.shape[2]
    batch = nf + ng
    model.reset(batch=batch)
    sample_rows = np.concatenate([np.repeat(np.arange(nf), samples), nf + np.arange(ng)])
    n_follow_samples = nf * samples
    sampler = MixtureSampler(seed=seed, batch=len(sample_rows), n_dim=n_dim)
    frame = np.zeros((batch, width), np.float32)
    nll = np.full((nf, T), np.nan)
    mean = np.zeros((nf, T, n_dim), np.float32)
    follow = np.zeros((n_follow_samples, T, n_dim), np.float32)
    gen = np.zeros((ng, T, n_dim), np.float32)
    if nf:
        follow[:, 0] = np.repeat(follow_frames[:, 0, :n_dim], samples, axis=0)
        mean[:, 0] = follow_frames[:, 0, :n_dim]
    gen[:, :P] = gen_prime[:, :T]
    resets = np.zeros(ng, np.int64)
    collapses = np.zeros(ng, np.int64)  # draws that broke the body-plausibility rule (each also a reset)
    margin = margin_units(model.pose_min, model.pose_max)
    snapshot = None  # (state rows of the generate dancers, their first free pose) once primed
    glide = ResetGlide(ng, model.bone_lengths)
    fed = gen.copy()  # what the generate rows are fed (== gen without resets)
    last_out = model.decode(gen[:, max(P - 1, 0)]) if ng else None  # metres, what went out last
    from tqdm import tqdm

    for t in tqdm(range(T - 1), desc=desc, unit="frame", disable=not progress, leave=False, mininterval=1.0):
        frame[:nf] = follow_frames[:, t]
        frame[nf:, :n_dim] = fed[:, t]
        frame[nf:, n_dim:] = gen_features[:, t]
        pi, mu, sigma = model.step(frame)
        if nf:
            if targets is not None:
                nll[:, t + 1] = em.mixture_nll(pi[:nf], mu[:nf], sigma[:nf], targets[:, t + 1])
            mean[:, t + 1] = em.mixture_mean(pi[:nf], mu[:nf])
        draw = sampler.sample(pi[sample_rows], mu[sample_rows], sigma[sample_rows], temperature, sigma_temperature)
        finite = np.isfinite(draw).all(axis=1)
        draw[finite] = model.project(draw[finite])  # as the engine does (Engine.bone_lock)
        follow[:, t + 1] = draw[:n_follow_samples]
        if t + 1 >= P:
            g = draw[n_follow_samples:]
            if guard and ng:
                good, body_ok = good_output(g, model.decode(g), model.body_bounds, margin,
                                            sampler.last_bad[n_follow_samples:])
                bad = ~good
                if snapshot is None:
                    g[bad] = gen[bad, t]  # the first free pose: the prime's last where it failed
                    snapshot = ([a[nf:].copy() for a in model.state], g.copy())
                elif bad.any():
                    resets += bad
                    collapses += ~body_ok
                    state = model.state
                    for array, saved in zip(state, snapshot[0]):
                        array[nf:][bad] = saved[bad]
                    model.state = state
                    g[bad] = snapshot[1][bad]
                    glide.start(bad, last_out)
                fed[:, t + 1] = g
                last_out = glide.apply(model.decode(g))
                gen[:, t + 1] = pose_to_unit(last_out, model.pose_min, model.pose_max)
            else:
                fed[:, t + 1] = g
                gen[:, t + 1] = g
    return {"nll": nll, "mean": mean, "follow": follow, "generate": gen, "resets": resets, "collapses": collapses}


# ----- measures ---------------------------------------------------------------------------------


def motion_measures(motion: np.ndarray, features: np.ndarray, reference: np.ndarray, beats: np.ndarray,
                    couplings: list[dict], start: int, offbeat_s: float | None) -> dict:
    """Every per-motion measure. motion/reference (T, 22, 3) metres, features (T, 3) raw; frames >= start."""
    from export.measures import coupling_r

    seg = motion[start:]
    out = dict(em.jitter(seg))
    out.update({f"speed_{k}_mps": v for k, v in em.mean_speeds(seg).items()})
    out["distance_to_priming_m"] = em.distance_to(seg, reference[start:])
    for c in couplings:
        out[f"r_{c['measure']}~{c['feature']}"] = (
            None if not np.any(features[:, ("pulse_clarity", "flux_low", "flux_high").index(c["feature"])])
            else coupling_r(motion, features, c["measure"], c["feature"], FPS, lag_s=float(c.get("lag_s", 0.0))))
    motion_beats = em.kinematic_beats(seg) + start / FPS
    beats = beats[beats >= start / FPS]
    out["beat_align"] = em.beat_alignment(beats, motion_beats)
    # Chance level: the same motion against the grid shifted by half a beat.
    out["beat_align_offbeat"] = em.beat_alignment(beats + offbeat_s, motion_beats) if offbeat_s else None
    return out


MEASURE_KEYS_BASE = ("accel_mps2", "jerk_mps3", "speed_head_mps", "speed_hands_mps", "speed_feet_mps",
                     "speed_body_mps", "distance_to_priming_m", "beat_align", "beat_align_offbeat")


def _couplings(dataset) -> list[dict]:
    """The dataset's documented couplings; hand~flux_high and body~pulse_clarity are always measured."""
    from export.measures import MEASURES

    found = [dict(c) for c in dataset.manifest.get("couplings") or []
             if c.get("measure") in MEASURES and c.get("feature") in ("pulse_clarity", "flux_low", "flux_high")]
    have = {(c["measure"], c["feature"]) for c in found}
    for measure, feature in (("hand_speed", "flux_high"), ("body_speed", "pulse_clarity")):
        if (measure, feature) not in have:
            found.append({"measure": measure, "feature": feature, "lag_s": 0.0, "strength": None, "measured_r": None})
    return found


def _shifted(entry: dict, offset: float) -> dict:
    """A spread entry moved by a constant (the metres Jacobian): mean, min and max shift, spreads stay."""
    return {k: (v + offset if k in ("mean", "min", "max") and v is not None else v) for k, v in entry.items()}


def _blocks(values: np.ndarray, block: int) -> np.ndarray:
    """(T,) with NaN for unscored frames -> means of consecutive `block`-frame blocks (partial last dropped if short)."""
    v = values[np.isfinite(values)]
    n = max(len(v) // block, 1)
    return np.array([v[i * block:(i + 1) * block].mean() for i in range(n)]) if len(v) else np.zeros(0)


def trivial_baselines(train_units: list[np.ndarray], test_units: np.ndarray, start: int, log_jac: float,
                      span_m: np.ndarray) -> dict:
    """Hold-last-pose and constant-velocity with a Gaussian fitted to their training-split errors.

    train_units: list of (T_i, 66) units; test_units (R, T, 66). Scored on test targets t >= start.
    """
    out = {}
    for kind in ("hold", "constant_velocity"):
        mean, std = em.fit_gaussian(np.concatenate([em.baseline_errors(u, kind) for u in train_units]))
        per_rec, err_mm = [], []
        for units in test_units:
            e = em.baseline_errors(units, kind)[max(start - 2, 0):]  # row i is target i + 2
            per_rec.append(float(em.gaussian_nll(e, mean, std).mean()))
            err_mm.append(1000 * float(np.linalg.norm((e * span_m).reshape(len(e), 22, 3), axis=-1).mean()))
        s = em.spread(per_rec)
        out[kind] = {"nll": s, "nll_m": _shifted(s, log_jac), "mean_joint_error_mm": em.spread(err_mm)}
    return out


# ----- the experiment ---------------------------------------------------------------------------


def evaluate(model_path, data_dir, out_dir, seconds: float = DEFAULT_SECONDS, seeds: int = DEFAULT_SEEDS, *,
             stability_s: float = STABILITY_S, temperature: float = 1.0, sigma_temperature: float = 1.0,
             metrics_path: str | None = None, seed: int = BASE_SEED, progress: bool = True) -> dict:
    """Run the experiment, write the report into out_dir and return report.json's content."""
    from engine.model import DancerModel
    from export.dataset import load_dataset

    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds >= MIN_SECONDS):
        raise UsageError(f"--seconds must be at least {MIN_SECONDS:g}, got {seconds}")
    if not (isinstance(seeds, int) and 1 <= seeds <= MAX_SEEDS):
        raise UsageError(f"--seeds must be 1..{MAX_SEEDS}, got {seeds}")
    if not (math.isfinite(stability_s) and stability_s >= 0):
        raise UsageError(f"--stability-seconds must be >= 0, got {stability_s}")
    if not (temperature > 0 and sigma_temperature >= 0):
        raise UsageError("--temperature must be > 0 and --sigma-temperature >= 0")
    t_start = time.monotonic()
    model_path, out = Path(model_path), Path(out_dir)
    model = DancerModel(model_path, threads=1)
    dataset = load_dataset(data_dir, progress=progress, features=model.features)  # what the model hears
    test = dataset.split("test")
    if not test:
        raise UsageError(f"{dataset.path / 'manifest.json'}: no recordings with split 'test' to prime from")
    T = min(int(round(seconds * FPS)), min(r.n_frames for r in test))
    P, start = int(round(PRIME_S * FPS)), int(round(SCORE_FROM_S * FPS))
    if T < P + FPS:
        raise UsageError(f"test recordings are {T / FPS:.1f} s; the experiment needs at least {(P + FPS) / FPS:g} s")
    out.mkdir(parents=True, exist_ok=True)
    R, C, S = len(test), len(CONDITIONS), seeds

    # Inputs: real poses (R, T, 66) metres and features per condition (C, R, T, 3).
    real_m = np.stack([r.motion[:T].reshape(T, 66).astype(np.float64) for r in test])
    unseen_from: dict = {}
    feats = condition_features(dataset, test, T, unseen_from)
    stimulus = {"own": [r.stimulus for r in test], "unseen": [u["stimulus"] for u in unseen_from["unseen"]],
                "noise": ["noise"] * len(test), "silence": ["silence"] * len(test)}  # whose tempo gives the beats
    frames = np.stack([model.encode(real_m, feats[c]) for c in CONDITIONS])  # (C, R, T, 66 + F)
    units = frames[0, :, :, :66]  # (R, T, 66)

    run = rollout(model, frames.reshape(C * R, T, -1), np.repeat(frames[..., 66:].reshape(C * R, T, -1), S, axis=0),
                  np.repeat(np.tile(units[:, :P], (C, 1, 1)), S, axis=0), S, np.tile(units, (C, 1, 1)),
                  seed, temperature, sigma_temperature, desc="priming", progress=progress)
    t_rollout = time.monotonic() - t_start

    def metres(u):  # (..., 66) units -> (..., 22, 3) metres
        return model.decode(u.reshape(-1, 66)).reshape(*u.shape[:-1], 22, 3)

    real = real_m.reshape(R, T, 22, 3)
    motions = {"follow": metres(run["follow"]).reshape(C, R, S, T, 22, 3),
               "generate": metres(run["generate"]).reshape(C, R, S, T, 22, 3)}
    couplings = _couplings(dataset)
    log_jac = em.log_jacobian_m(model.pose_min, model.pose_max)
    span_m = np.maximum(model.pose_max - model.pose_min, 1e-3)

    beats = {c: [music_beats(dataset, stimulus[c][r], feats[c][r]) for r in range(R)]
             for c in CONDITIONS}
    beat_period = {c: [60.0 / t if (t := _stimulus_info(dataset, stimulus[c][r])
                                    .get("tempo_bpm")) else None for r in range(R)] for c in CONDITIONS}

    # The real recordings: the reference every generated figure is read against.
    real_rows = [motion_measures(real[r], feats["own"][r], real[r], beats["own"][r], couplings, P,
                                 beat_period["own"][r] / 2 if beat_period["own"][r] else None) for r in range(R)]
    train = dataset.split("train")
    reference = {k: em.spread([row[k] for row in real_rows]) for k in real_rows[0]}
    fid_floor = em.fid_k([r.motion for r in train], [real[r, P:] for r in range(R)]) if train else None
    reference["fid_k"] = {"mean": fid_floor, "note": "FID_k of the training recordings against the test recordings"}

    results: dict = {}
    nll = run["nll"].reshape(C, R, T)
    mean_m = metres(run["mean"]).reshape(C, R, T, 22, 3)
    block = int(NLL_BLOCK_S * FPS)
    for ci, c in enumerate(CONDITIONS):
        results[c] = {}
        for mode in MODES:
            rows = [motion_measures(motions[mode][ci, r, s], feats[c][r], real[r], beats[c][r], couplings, P,
                                    beat_period[c][r] / 2 if beat_period[c][r] else None)
                    for r in range(R) for s in range(S)]
            entry = {k: em.spread([row[k] for row in rows]) for k in rows[0]}
            fids = [em.fid_k([real[r, P:] for r in range(R)], [motions[mode][ci, r, s, P:] for r in range(R)])
                    for s in range(S)]
            entry["fid_k"] = em.spread(fids)
            if mode == "generate":
                minutes = (T - P) / FPS / 60
                entry["resets_per_min"] = em.spread(run["resets"].reshape(C, R, S)[ci].reshape(-1) / minutes)
                entry["collapsed_fraction"] = em.spread(run["collapses"].reshape(C, R, S)[ci].reshape(-1) / (T - P))
            if mode == "follow":
                per_rec = [float(np.nanmean(nll[ci, r, start:])) for r in range(R)]
                entry["nll"] = em.spread(per_rec)
                entry["nll_m"] = _shifted(entry["nll"], log_jac)
                entry["nll_blocks"] = em.spread(np.concatenate([_blocks(nll[ci, r, start:], block) for r in range(R)]))
                err = np.linalg.norm(mean_m[ci, :, start:] - real[:, start:], axis=-1).mean(axis=(1, 2))
                entry["mean_joint_error_mm"] = em.spread(1000 * err)
                if c != "own":
                    gap_rec = [float(np.nanmean(nll[ci, r, start:] - nll[0, r, start:])) for r in range(R)]
                    gap_blk = np.concatenate([_blocks(nll[ci, r, start:] - nll[0, r, start:], block) for r in range(R)])
                    entry["nll_gap_vs_own"] = {"recordings": em.spread(gap_rec), "blocks": em.spread(gap_blk)}
            results[c][mode] = entry

    train_units = [pose_to_unit(r.motion.reshape(-1, 66), model.pose_min, model.pose_max) for r in train]
    baselines = trivial_baselines(train_units or list(units), units, start, log_jac, span_m) if R else {}

    stability = stability_run(model, test[0], feats, units[0, :P], stability_s, min(S, STABILITY_SEEDS), seed,
                              temperature, sigma_temperature, reference["speed_body_mps"]["mean"], progress) \
        if stability_s > 0 else None

    report = {
        "model": str(model_path), "data": str(dataset.path), "dataset_id": dataset.id,
        "model_dataset": model.meta.get("dataset", {}).get("id") if isinstance(model.meta.get("dataset"), dict) else None,
        "training": {k: v for k, v in (model.meta.get("training") or {}).items() if k != "metrics"},
        "settings": {"seconds": T / FPS, "seeds": S, "recordings": [r.id for r in test],
                     "unseen_song": unseen_from["unseen"],
                     "stimuli": [r.stimulus for r in test], "prime_s": PRIME_S, "score_from_s": SCORE_FROM_S,
                     "temperature": temperature, "sigma_temperature": sigma_temperature, "base_seed": seed,
                     "beat_align": {"definition": "AIST++ / Bailando: mean over music beats of exp(-d^2 / 2 sigma^2), "
                                    "d = distance to the nearest local minimum of the smoothed mean joint speed",
                                    "sigma_s": em.BEAT_SIGMA_S, "smooth_s": em.BEAT_SMOOTH_S,
                                    "music_beats": f"tempo grid where pulse clarity >= {BEAT_PC_MIN}"},
                     "fid_k": {"window_s": em.KINETIC_WINDOW_S, "hop_s": em.KINETIC_HOP_S,
                               "features": "per joint: mean horizontal KE, mean vertical KE, mean |a| (66)"},
                     "nll_units": "nats per frame, summed over 66 normalised coordinates; nll_m adds sum(log span_m)",
                     "log_jacobian_m": log_jac},
        "couplings": couplings,
        "reference": reference,
        "baselines": baselines,
        "conditions": results,
        "stability": stability,
        "timing_s": {"rollout": t_rollout},
    }
    report["headline"] = headline(report)
    metrics = read_metrics(model, model_path, metrics_path)
    report["learning_curve"] = metrics
    report["findings"] = findings(report)
    t_pictures = time.monotonic()
    report["pictures"] = draw_pictures(out, real, motions, report, metrics, stability)
    report["timing_s"]["pictures"] = time.monotonic() - t_pictures
    report["timing_s"]["total"] = time.monotonic() - t_start
    (out / "report.json").write_text(json.dumps(_jsonable(report), indent=1, allow_nan=False))
    (out / "report.md").write_text(report_markdown(report))
    return _jsonable(report)


def stability_run(model, recording, feats: dict, prime_units: np.ndarray, seconds: float, seeds: int, seed: int,
                  temperature: float, sigma_temperature: float, real_speed: float, progress: bool) -> dict:
    """`seconds` of free-running generate per condition x seed, one batch; the music is looped."""
    T = int(round(seconds * FPS))
    P = len(prime_units)
    norm = []
    for c in CONDITIONS:
        f = feats[c][0]
        looped = np.resize(f, (T, f.shape[1]))
        norm.append(model.encode(np.zeros((T, 66)), looped)[:, 66:])
    gen_feats = np.repeat(np.stack(norm), seeds, axis=0)  # (C * seeds, T, F)
    prime = np.repeat(prime_units[None], len(CONDITIONS) * seeds, axis=0)
    empty = np.zeros((0, T, 66 + gen_feats.shape[2]), np.float32)
    run = rollout(model, empty, gen_feats, prime, 1, None, seed + 1, temperature, sigma_temperature,
                  desc="stability", progress=progress, guard=False)  # the bare model: does it stay?
    out = {"seconds": seconds, "seeds": seeds, "prime_recording": recording.id, "conditions": {}}
    for ci, c in enumerate(CONDITIONS):
        runs = []
        for s in range(seeds):
            u = run["generate"][ci * seeds + s]
            m = model.decode(u).reshape(T, 22, 3)
            runs.append(em.stability(m[P:], model.pose_min, model.pose_max, real_speed, body_bounds=model.body_bounds))
        out["conditions"][c] = {"runs": runs, "stable_fraction": float(np.mean([r["stable"] for r in runs])),
                                "in_range_fraction": em.spread([r["in_range_fraction"] for r in runs]),
                                "collapsed_fraction": em.spread([r["collapsed_fraction"] for r in runs])}
    return out


# ----- findings, pictures, report ---------------------------------------------------------------


def _ratio(a, b):
    return None if a is None or b is None or b == 0 else float(a) / float(b)


def headline(report: dict) -> dict:
    """The closed-loop summary, per condition, of `generate` mode (what `dancer run` does) under
    the engine's rules: {condition: {resets_per_min, collapsed_fraction, fid_k, fid_k_ratio,
    hand_speed_ratio, body_speed_ratio, coupling_ratio: {key: generated r / dataset r},
    beat_align, beat_align_offbeat, stable_runs: "k/n" (the bare model's long free run)}}.
    Ratios are against the recordings (speeds, FID_k of training vs test recordings) and the
    dataset's documented couplings; None where undefined (no beats, no coupling, silence)."""
    res, ref = report["conditions"], report["reference"]
    st = report.get("stability") or {"conditions": {}}
    out = {}
    for c in CONDITIONS:
        g = res[c]["generate"]
        row = {"resets_per_min": _m(g.get("resets_per_min")), "collapsed_fraction": _m(g.get("collapsed_fraction")),
               "fid_k": _m(g.get("fid_k")), "fid_k_ratio": _ratio(_m(g.get("fid_k")), _m(ref.get("fid_k"))),
               "hand_speed_ratio": _ratio(_m(g.get("speed_hands_mps")), _m(ref.get("speed_hands_mps"))),
               "body_speed_ratio": _ratio(_m(g.get("speed_body_mps")), _m(ref.get("speed_body_mps"))),
               "coupling_ratio": {}, "beat_align": _m(g.get("beat_align")),
               "beat_align_offbeat": _m(g.get("beat_align_offbeat"))}
        for cp in report["couplings"]:
            key = f"r_{cp['measure']}~{cp['feature']}"
            row["coupling_ratio"][key] = _ratio(_m(g.get(key)), _true_r(cp))
        runs = (st["conditions"].get(c) or {}).get("runs")
        row["stable_runs"] = f"{sum(r['stable'] for r in runs)}/{len(runs)}" if runs else None
        out[c] = row
    return out


def _true_r(coupling: dict) -> float | None:
    """The dataset's measured r of a coupling (synth writes measured_r_mean over its recordings)."""
    value = coupling.get("measured_r", coupling.get("measured_r_mean"))
    return None if value is None else float(value)


def _m(entry, key="mean"):
    return None if entry is None else entry.get(key)


def listening_shown(gap: dict) -> bool:
    """The listening verdict from a spread of NLL gaps (other audio - own music) over independent
    units (blocks of NLL_BLOCK_S >= 20 s): shown only when the mean gap exceeds 2 standard errors
    over at least two units; one unit has no standard error, so it shows nothing."""
    mean, sem, n = gap.get("mean"), gap.get("sem"), gap.get("n") or 0
    return mean is not None and n >= 2 and mean > 2 * (sem or 0.0)


def findings(report: dict) -> list[str]:
    """Plain statements of what the numbers say, including where the model does not follow the music."""
    res, base, ref = report["conditions"], report["baselines"], report["reference"]
    lines = []
    own = _m(res["own"]["follow"]["nll"])
    cv = _m(base["constant_velocity"]["nll"])
    hold = _m(base["hold"]["nll"])
    if own is not None and cv is not None:
        verdict = "beats" if own < cv else "does NOT beat"
        lines.append(f"Next-frame NLL with its own music: {own:.1f} nats/frame; the model {verdict} constant-velocity "
                     f"extrapolation ({cv:.1f}) and {'beats' if own < hold else 'does NOT beat'} hold-last-pose ({hold:.1f}).")
    for c in CONDITIONS[1:]:
        gap = res[c]["follow"].get("nll_gap_vs_own", {}).get("blocks", {})
        mean, sem, n = gap.get("mean"), gap.get("sem"), gap.get("n")
        if mean is None:
            continue
        listens = listening_shown(gap)
        where = ""
        if c == "unseen":
            srcs = sorted({u["source"] for u in report["settings"].get("unseen_song") or []})
            where = f" [unseen song: {'; '.join(srcs)}]" if srcs else ""
        lines.append(f"NLL gap {CONDITION_LABELS[c]} - own music: {mean:+.2f} ± {sem:.2f} nats/frame (s.e. over {n} "
                     f"blocks of {NLL_BLOCK_S:g} s){where}: " + (
                         "own music is more likely — evidence of listening." if listens else
                         "listening not shown (the gap is within 2 standard errors, reversed, or from one block)."))
    for c in report["couplings"]:
        key = f"r_{c['measure']}~{c['feature']}"
        gen = _m(res["own"]["generate"].get(key))
        fol = _m(res["own"]["follow"].get(key))
        real = _m(ref.get(key))
        true = _true_r(c)
        if gen is None:
            continue
        weak = real is not None and abs(gen) < 0.5 * abs(real)
        lines.append(f"Coupling {c['measure']} ~ {c['feature']} (lag {float(c.get('lag_s', 0)):.2f} s): generated r = {gen:+.2f} "
                     f"(follow {fol:+.2f}), test recordings {real:+.2f}" + (f", dataset {true:+.2f}" if true is not None else "")
                     + (" — the generated motion does not reproduce this coupling." if weak else "."))
    on, off = (_m(res["own"]["generate"].get(k)) for k in ("beat_align", "beat_align_offbeat"))
    f_on, f_off = (_m(res["own"]["follow"].get(k)) for k in ("beat_align", "beat_align_offbeat"))
    r_on, r_off = (_m(ref.get(k)) for k in ("beat_align", "beat_align_offbeat"))
    if None not in (on, off, r_on, r_off):
        # Locking shows as a difference between the beat grid and the half-beat-shifted grid; the
        # recordings say which side a locked dancer's speed minima fall on.
        rec_lock, gen_lock = r_on - r_off, on - off
        if abs(rec_lock) < 0.1:
            verdict = "the recordings themselves show no beat locking by this measure."
        elif np.sign(gen_lock) == np.sign(rec_lock) and abs(gen_lock) >= 0.5 * abs(rec_lock):
            verdict = "the generated motion locks to the beat as the recordings do."
        else:
            verdict = "the generated motion does NOT lock to the beat as the recordings do."
        lines.append(f"Beat alignment, own music (beat grid / half-beat-shifted grid): recordings {r_on:.2f} / {r_off:.2f}, "
                     f"generate {on:.2f} / {off:.2f}, follow {f_on:.2f} / {f_off:.2f}: {verdict}")
    j_own, j_noise = _m(res["own"]["follow"]["jerk_mps3"]), _m(res["noise"]["follow"]["jerk_mps3"])
    if j_own is not None and j_noise is not None:
        lines.append(f"Jitter (follow, mean jerk): own music {j_own:.1f}, white noise {j_noise:.1f} m/s^3, recordings "
                     f"{_m(ref['jerk_mps3']):.1f} (the paper saw more jitter under noise: "
                     f"{'reproduced' if j_noise > 1.05 * j_own else 'not reproduced'}).")
    resets = {c: _m(res[c]["generate"].get("resets_per_min")) for c in CONDITIONS}
    if resets["own"] is not None:
        lines.append("Generate mode runs under the live engine's bad-output rule (state and pose back to the prime "
                     "snapshot when a draw leaves the range or its body shape leaves the training set's): resets per minute " +
                     ", ".join(f"{CONDITION_LABELS[c]} {v:.1f}" for c, v in resets.items() if v is not None) + ".")
    st = report.get("stability")
    if st:
        bad = [c for c, v in st["conditions"].items() if v["stable_fraction"] < 1.0]
        lines.append(f"Free running for {st['seconds'] / 60:.1f} min, the bare model (no reset rule): " + ("every run stayed in range, neither froze nor exploded."
                     if not bad else f"runs failed (froze, exploded or left the range) under: {', '.join(bad)}."))
    return lines


def draw_pictures(out: Path, real: np.ndarray, motions: dict, report: dict, metrics: list[dict],
                  stability: dict | None) -> dict:
    """All the PNGs; returns {name: file name}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pics = {}
    try:
        from engine.render import plot_trajectories
    except ImportError:  # the measures still stand without the drawings
        plot_trajectories = None
    for ci, c in enumerate(CONDITIONS if plot_trajectories else ()):
        name = f"figure3_{c}.png"
        plot_trajectories({"priming recording": real[0], f"follow, {CONDITION_LABELS[c]}": motions["follow"][ci, 0, 0],
                           f"generate, {CONDITION_LABELS[c]}": motions["generate"][ci, 0, 0]}, out / name)
        pics[f"figure3_{c}"] = name  # each row carries its keyframes: no separate keyframe files

    keys = ["nll", "mean_joint_error_mm", "jerk_mps3", "speed_hands_mps", "distance_to_priming_m",
            [k for k in report["conditions"]["own"]["follow"] if k.startswith("r_hand_speed")][0],
            [k for k in report["conditions"]["own"]["follow"] if k.startswith("r_body_speed")][0],
            "beat_align", "fid_k"]
    fig, axes = plt.subplots(3, 3, figsize=(13, 10))
    x = np.arange(len(CONDITIONS))
    for ax, key in zip(axes.ravel(), keys):
        for k, mode in enumerate(MODES):
            vals = [_m(report["conditions"][c][mode].get(key)) for c in CONDITIONS]
            errs = [_m(report["conditions"][c][mode].get(key), "std") for c in CONDITIONS]
            if all(v is None for v in vals):
                continue
            ax.bar(x + (k - 0.5) * 0.38, [v if v is not None else 0 for v in vals], 0.38,
                   yerr=[e if e is not None else 0 for e in errs], capsize=3, label=mode)
        ref = _m(report["reference"].get(key))
        if ref is not None:
            ax.axhline(ref, color="k", ls="--", lw=1, label="recordings")
        for kind, style in (("hold", ":"), ("constant_velocity", "-.")):  # the trivial predictors
            base = _m(report["baselines"].get(kind, {}).get(key))
            if base is not None:
                ax.axhline(base, color="grey", ls=style, lw=1, label=kind.replace("_", " "))
        ax.set_xticks(x, [CONDITION_LABELS[c] for c in CONDITIONS], fontsize=8)
        ax.set_title(key, fontsize=9)
        ax.legend(fontsize=7)
    fig.suptitle("Measures across audio conditions (bars: mean, whiskers: std over recordings x seeds)")
    fig.tight_layout()
    fig.savefig(out / "measures.png", dpi=90)
    plt.close(fig)
    pics["measures"] = "measures.png"

    if stability:
        fig, ax = plt.subplots(figsize=(9, 4))
        for c, v in stability["conditions"].items():
            for s, run in enumerate(v["runs"]):
                w = np.asarray(run["window_speed_mps"])
                ax.plot((np.arange(len(w)) + 0.5) * em.STABILITY_WINDOW_S / 60, w,
                        color=f"C{CONDITIONS.index(c)}", alpha=0.8, label=CONDITION_LABELS[c] if s == 0 else None)
        ax.axhline(_m(report["reference"]["speed_body_mps"]), color="k", ls="--", label="recordings")
        ax.set_xlabel("minutes of free running")
        ax.set_ylabel(f"mean joint speed per {em.STABILITY_WINDOW_S:g} s (m/s)")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "stability.png", dpi=90)
        plt.close(fig)
        pics["stability"] = "stability.png"

    if metrics:
        fig, ax = plt.subplots(figsize=(7, 4))
        epochs = [row.get("epoch", i + 1) for i, row in enumerate(metrics)]
        for key in ("train_nll", "val_nll", "val_nll_shuffled_audio"):
            if all(key in row for row in metrics):
                ax.plot(epochs, [row[key] for row in metrics], marker="o", label=key)
        ax.set_xlabel("epoch")
        ax.set_ylabel("NLL (nats/frame, normalised units)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "learning_curves.png", dpi=90)
        plt.close(fig)
        pics["learning_curves"] = "learning_curves.png"
    return pics


def _fmt(entry, digits=2) -> str:
    if not isinstance(entry, dict) or entry.get("mean") is None:
        return "–"
    std = entry.get("std")
    return f"{entry['mean']:.{digits}f}" + (f" ± {std:.{digits}f}" if std else "")


def report_markdown(report: dict) -> str:
    res, st = report["conditions"], report["settings"]
    lines = [f"# dancer evaluate: {Path(report['model']).name} on {report['dataset_id']}", "",
             f"Test recordings {', '.join(st['recordings'])} ({st['seconds']:g} s each), {st['seeds']} seeds, "
             f"prime {st['prime_s']:g} s, temperature {st['temperature']:g}, sigma temperature {st['sigma_temperature']:g}. "
             f"Values are mean ± std over recordings × seeds (NLL: over recordings; follow-mode NLL has no seed).", "",
             "## Findings", ""]
    lines += [f"- {f}" for f in report["findings"]] + [""]
    lines += headline_markdown(report)
    lines += ["## Likelihood (follow mode)", "",
              "| predictor | NLL (nats/frame, units) | NLL (metres) | mean joint error (mm) | gap to own music (blocks) |",
              "|---|---|---|---|---|"]
    for c in CONDITIONS:
        e = res[c]["follow"]
        gap = e.get("nll_gap_vs_own", {}).get("blocks")
        gap_s = f"{gap['mean']:+.2f} ± {gap['sem']:.2f} (s.e., n={gap['n']})" if gap and gap.get("mean") is not None else "–"
        lines.append(f"| model, {CONDITION_LABELS[c]} | {_fmt(e['nll'])} | {_fmt(e['nll_m'])} | "
                     f"{_fmt(e['mean_joint_error_mm'], 1)} | {gap_s} |")
    for kind, b in report["baselines"].items():
        lines.append(f"| {kind.replace('_', ' ')} (Gaussian fitted on train) | {_fmt(b['nll'])} | {_fmt(b['nll_m'])} | "
                     f"{_fmt(b['mean_joint_error_mm'], 1)} | – |")
    keys = [k for k in res["own"]["follow"] if k in MEASURE_KEYS_BASE or k.startswith("r_")] + ["fid_k", "resets_per_min"]
    lines += ["", "## Motion measures", "", "| measure | recordings | " +
              " | ".join(f"{m} {CONDITION_LABELS[c]}" for m in MODES for c in CONDITIONS) + " |",
              "|---|---|" + "---|" * (len(MODES) * len(CONDITIONS))]
    for k in keys:
        lines.append(f"| {k} | {_fmt(report['reference'].get(k))} | " +
                     " | ".join(_fmt(res[c][m].get(k)) for m in MODES for c in CONDITIONS) + " |")
    lines += ["", "Couplings documented by the dataset: " + "; ".join(
        f"{c['measure']} ~ {c['feature']} (lag {float(c.get('lag_s', 0)):.2f} s, strength {c.get('strength')}, "
        f"measured r {_true_r(c) if _true_r(c) is None else round(_true_r(c), 2)})" for c in report["couplings"]) + ".", "",
        f"Beat alignment: {st['beat_align']['definition']}; sigma {st['beat_align']['sigma_s']} s, speed smoothed "
        f"{st['beat_align']['smooth_s']:.3f} s; music beats = {st['beat_align']['music_beats']}; `beat_align_offbeat` is "
        "the same motion against the grid shifted half a beat (chance level). Undefined (–) without beats.",
        f"FID_k: kinetic features ({st['fid_k']['features']}) of {st['fid_k']['window_s']:g} s windows, z-scored by the "
        "real set, Fréchet distance against the test recordings; `recordings` is training against test recordings.", ""]
    if report.get("stability"):
        s = report["stability"]
        lines += [f"## Free running ({s['seconds'] / 60:.1f} min, {s['seeds']} seeds, primed by {s['prime_recording']})", "",
                  "| condition | stable runs | in range | collapsed | frozen windows | exploded | max |coord| (m) |",
                  "|---|---|---|---|---|---|---|"]
        for c, v in s["conditions"].items():
            runs = v["runs"]
            lines.append(f"| {CONDITION_LABELS[c]} | {sum(r['stable'] for r in runs)}/{len(runs)} | "
                         f"{_fmt(v['in_range_fraction'], 3)} | {_fmt(v.get('collapsed_fraction'), 3)} | "
                         f"{sum(r['frozen_windows'] for r in runs)} | "
                         f"{sum(r['exploded'] for r in runs)} | {max(r['max_abs_m'] for r in runs):.2f} |")
        lines.append("")
    lines += ["## Pictures", ""]
    for key, name in report["pictures"].items():
        lines.append(f"![{key}]({name})")
    if "learning_curves" not in report["pictures"]:
        lines.append("(no training metrics found: pass --metrics RUN_DIR/metrics.csv for learning curves)")
    lines += ["", f"Took {report['timing_s']['total']:.0f} s (rollout {report['timing_s']['rollout']:.0f} s).", ""]
    return "\n".join(lines)


def headline_markdown(report: dict) -> list[str]:
    """The headline table (see `headline`) as markdown lines."""
    head = report.get("headline")
    if not head:
        return []
    keys = [f"r_{cp['measure']}~{cp['feature']}" for cp in report["couplings"]]
    st = report.get("stability")

    def num(v, digits=2):
        return "–" if v is None else f"{v:.{digits}f}"

    rows = [("resets per minute", lambda h: num(h["resets_per_min"])),
            ("collapsed fraction", lambda h: num(h["collapsed_fraction"], 3)),
            ("FID_k (× recordings')", lambda h: "–" if h["fid_k"] is None else
             f"{h['fid_k']:.1f} (×{h['fid_k_ratio']:.1f})" if h["fid_k_ratio"] is not None else f"{h['fid_k']:.1f}"),
            ("hand speed ÷ recordings'", lambda h: num(h["hand_speed_ratio"])),
            ("body speed ÷ recordings'", lambda h: num(h["body_speed_ratio"]))]
    rows += [(f"{k[2:]} r ÷ dataset's", (lambda key: lambda h: num(h["coupling_ratio"].get(key)))(k)) for k in keys]
    rows += [("beat alignment (beat / half-beat grid)", lambda h: "–" if h["beat_align"] is None else
              f"{h['beat_align']:.2f} / {num(h['beat_align_offbeat'])}")]
    if st:
        rows.append((f"bare model, {st['seconds'] / 60:.0f} min free run: stable runs", lambda h: h["stable_runs"] or "–"))
    lines = ["## Headline: free-running `generate` mode under the engine's rules", "",
             "| measure | " + " | ".join(CONDITION_LABELS[c] for c in CONDITIONS) + " |",
             "|---|" + "---|" * len(CONDITIONS)]
    for label, fn in rows:
        lines.append(f"| {label} | " + " | ".join(fn(head[c]) for c in CONDITIONS) + " |")
    ref = report["reference"]
    lines += ["", f"Recordings: FID_k {num(_m(ref.get('fid_k')), 1)} (training vs test recordings), hand speed "
              f"{num(_m(ref.get('speed_hands_mps')))} m/s, body speed {num(_m(ref.get('speed_body_mps')))} m/s, beat alignment "
              f"{num(_m(ref.get('beat_align')))} / {num(_m(ref.get('beat_align_offbeat')))}. A coupling ratio is the generated "
              "motion's r with the features it heard over the dataset's documented r (1 = reproduced).", ""]
    return lines


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    return value


# ----- CLI --------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, help="the ONNX model to evaluate")
    parser.add_argument("--data", required=True, help="dataset folder; its test recordings prime the model")
    parser.add_argument("--out", required=True, help="report folder (report.md, report.json, PNGs)")
    parser.add_argument("--seconds", type=float, default=DEFAULT_SECONDS, help="seconds of each test recording")
    parser.add_argument("--seeds", type=int, default=DEFAULT_SEEDS, help="sampled rollouts per condition and recording")
    parser.add_argument("--stability-seconds", type=float, default=STABILITY_S,
                        help="length of the free-running stability run (0 skips it)")
    parser.add_argument("--temperature", type=float, default=1.0, help="mixture-weight temperature")
    parser.add_argument("--sigma-temperature", type=float, default=1.0, help="spread temperature")
    parser.add_argument("--metrics", default=None, help="training metrics.csv for the learning curves")
    parser.add_argument("--seed", type=int, default=BASE_SEED, help="base seed of the samplers")


def main(args: argparse.Namespace) -> int:
    report = evaluate(args.model, args.data, args.out, args.seconds, args.seeds, stability_s=args.stability_seconds,
                      temperature=args.temperature, sigma_temperature=args.sigma_temperature,
                      metrics_path=args.metrics, seed=args.seed, progress=True)
    print(f"wrote {Path(args.out) / 'report.md'} and report.json in {report['timing_s']['total']:.0f} s")
    for line in report["findings"]:
        print(f"  - {line}")
    return 0
