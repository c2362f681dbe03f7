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
found, learning_curves.png. The measures are defined in export/evaluate/measures.py; the couplings use
export/measures.py, the same code that measured the dataset's true couplings; tempo following (the
dance's dominant rhythm against the song's tempo, the time to follow a tempo change) is
export/evaluate/tempo_following.py (docs/datasets.md, "Tempo following in `dancer evaluate`").

This module is the command and the experiment's outline; its parts: export/evaluate/conditions.py (what
each recording hears), export/evaluate/rollout.py (the batched rollouts), export/evaluate/scores.py (the
measures), export/evaluate/report.py (headline, findings, report.md) and export/evaluate/pictures.py.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from engine.contract import FPS, JOINT_SHAPE, MANIFEST_NAME, MODES, POSE_DIM
from engine.errors import UsageError
from engine.normalise import pose_to_unit
from export.evaluate import measures as em
from export.evaluate.conditions import (BEAT_PC_MIN, CONDITIONS, beat_periods, condition_features, condition_stimuli,
                                    music_beats, stimulus_tempo_changes)
from export.evaluate.pictures import draw_pictures
from export.evaluate.report import findings, headline, jsonable, read_training_metrics, report_markdown
from export.evaluate.rollout import rollout_conditions, stability_run
from export.evaluate.scores import condition_scores, dataset_couplings, reference_measures, trivial_baselines

DEFAULT_SECONDS = 60.0  # seconds of each test recording used (the synthetic recordings are 60 s)
DEFAULT_SEEDS = 5  # sampled rollouts per recording, condition and mode
MIN_SECONDS = 3.0  # seconds: the prime plus a second of scored frames
MAX_SEEDS = 64
PRIME_S = 2.0  # seconds of follow before `generate` feeds back its own samples
SCORE_FROM_S = 1.0  # seconds: NLL and motion measures start here (the LSTM starts from zeros)
STABILITY_S = 600.0  # seconds of free-running `generate` for the stability measure
STABILITY_SEEDS = 3  # free runs per condition (the first test recording primes them)
BASE_SEED = 0


def evaluate(model_path, data_dir, out_dir, seconds: float = DEFAULT_SECONDS, seeds: int = DEFAULT_SEEDS, *,
             stability_s: float = STABILITY_S, temperature: float = 1.0, sigma_temperature: float = 1.0,
             metrics_path: str | None = None, seed: int = BASE_SEED, progress: bool = True, steer: bool = True) -> dict:
    """Run the experiment, write the report into out_dir and return report.json's content.
    steer: generate and follow draws go through the engine's body keeper (engine.steer), as
    `dancer run` does; False measures the model under the reset rule alone."""
    from engine.model import DancerModel
    from engine.steer import model_steer
    from export.data.dataset import load_dataset

    check_settings(seconds, seeds, stability_s, temperature, sigma_temperature)
    t_start = time.monotonic()
    model_path, out = Path(model_path), Path(out_dir)
    model = DancerModel(model_path, threads=1)
    keeper = model_steer(model, on=steer)  # None: off, or a model without a body range
    dataset = load_dataset(data_dir, progress=progress, features=model.features)  # what the model hears
    test = dataset.split("test")
    if not test:
        raise UsageError(f"{dataset.path / MANIFEST_NAME}: no recordings with split 'test' to prime from")
    T = min(int(round(seconds * FPS)), min(r.n_frames for r in test))
    P, start = int(round(PRIME_S * FPS)), int(round(SCORE_FROM_S * FPS))
    if T < P + FPS:
        raise UsageError(f"test recordings are {T / FPS:.1f} s; the experiment needs at least {(P + FPS) / FPS:g} s")
    out.mkdir(parents=True, exist_ok=True)
    R, C, S = len(test), len(CONDITIONS), seeds

    # Inputs: real poses (R, T, 66) metres and features per condition (C, R, T, 3).
    real_m = np.stack([r.motion[:T].reshape(T, POSE_DIM).astype(np.float64) for r in test])
    unseen_from: dict = {}
    feats = condition_features(dataset, test, T, unseen_from)
    frames = np.stack([model.encode(real_m, feats[c]) for c in CONDITIONS])  # (C, R, T, 66 + F)
    units = frames[0, :, :, :POSE_DIM]  # (R, T, 66)
    run = rollout_conditions(model, frames.reshape(C * R, T, -1),
                             np.repeat(frames[..., POSE_DIM:].reshape(C * R, T, -1), S, axis=0),
                             np.repeat(np.tile(units[:, :P], (C, 1, 1)), S, axis=0), S, np.tile(units, (C, 1, 1)),
                             seed, temperature, sigma_temperature, desc="priming", progress=progress,
                             steer=keeper)
    t_rollout = time.monotonic() - t_start

    def metres(u):  # (..., 66) units -> (..., 22, 3) metres
        return model.decode(u.reshape(-1, POSE_DIM)).reshape(*u.shape[:-1], *JOINT_SHAPE)

    real = real_m.reshape(R, T, *JOINT_SHAPE)
    motions = {mode: metres(run[mode]).reshape(C, R, S, T, *JOINT_SHAPE) for mode in MODES}
    scores = score(model, dataset, test, run, motions, metres(run["mean"]).reshape(C, R, T, *JOINT_SHAPE), real,
                   units, feats, unseen_from, P, start)
    stability = stability_run(model, test[0], feats, units[0, :P], stability_s, min(S, STABILITY_SEEDS), seed,
                              temperature, sigma_temperature, scores["reference"]["speed_body_mps"]["mean"], progress,
                              keeper) \
        if stability_s > 0 else None
    report = {**describe_run(model, model_path, dataset, test, unseen_from, T / FPS, S, temperature,
                             sigma_temperature, seed, scores["log_jacobian_m"], keeper is not None),
              "couplings": scores["couplings"], "reference": scores["reference"], "baselines": scores["baselines"],
              "conditions": scores["conditions"], "stability": stability, "timing_s": {"rollout": t_rollout}}
    return write_report(report, out, model, model_path, metrics_path, real, motions, stability, t_start)


def check_settings(seconds, seeds, stability_s: float, temperature: float, sigma_temperature: float) -> None:
    """UsageError, one line, for settings the experiment cannot run with."""
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds >= MIN_SECONDS):
        raise UsageError(f"--seconds must be at least {MIN_SECONDS:g}, got {seconds}")
    if not (isinstance(seeds, int) and 1 <= seeds <= MAX_SEEDS):
        raise UsageError(f"--seeds must be 1..{MAX_SEEDS}, got {seeds}")
    if not (math.isfinite(stability_s) and stability_s >= 0):
        raise UsageError(f"--stability-seconds must be >= 0, got {stability_s}")
    if not (temperature > 0 and sigma_temperature >= 0):
        raise UsageError("--temperature must be > 0 and --sigma-temperature >= 0")


def score(model, dataset, test, run: dict, motions: dict, mean_m: np.ndarray, real: np.ndarray, units: np.ndarray,
          feats: dict, unseen_from: dict, prime: int, start: int) -> dict:
    """The experiment's figures: the dataset's couplings, the recordings' reference, every
    condition's scores and the trivial predictors' (see export/evaluate/scores.py)."""
    R = len(test)
    stimulus = condition_stimuli(test, unseen_from["unseen"])  # whose tempo gives the beats
    beats = {c: [music_beats(dataset, stimulus[c][r], feats[c][r]) for r in range(R)] for c in CONDITIONS}
    periods = beat_periods(dataset, stimulus)
    changes = stimulus_tempo_changes(dataset, stimulus)
    couplings = dataset_couplings(dataset)
    log_jac = em.log_jacobian_m(model.pose_min, model.pose_max)
    span_m = np.maximum(model.pose_max - model.pose_min, 1e-3)
    # The real recordings: the reference every generated figure is read against.
    train = dataset.split("train")
    reference = reference_measures(real, feats["own"], beats["own"], periods["own"], couplings, prime, train,
                                   changes["own"])
    results = condition_scores(run, motions, mean_m, real, feats, beats, periods, couplings, prime, start, log_jac,
                               changes)
    train_units = [pose_to_unit(r.motion.reshape(-1, POSE_DIM), model.pose_min, model.pose_max) for r in train]
    baselines = trivial_baselines(train_units or list(units), units, start, log_jac, span_m) if R else {}
    return {"couplings": couplings, "reference": reference, "conditions": results, "baselines": baselines,
            "log_jacobian_m": log_jac}


def describe_run(model, model_path: Path, dataset, test, unseen_from: dict, seconds: float, seeds: int,
                 temperature: float, sigma_temperature: float, seed: int, log_jac: float, steer: bool) -> dict:
    """report.json's first keys: which model on which data, and every setting of the experiment."""
    return {
        "model": str(model_path), "data": str(dataset.path), "dataset_id": dataset.id,
        "model_dataset": model.meta.get("dataset", {}).get("id") if isinstance(model.meta.get("dataset"), dict) else None,
        "training": {k: v for k, v in (model.meta.get("training") or {}).items() if k != "metrics"},
        "settings": {"seconds": seconds, "seeds": seeds, "recordings": [r.id for r in test],
                     "unseen_song": unseen_from["unseen"],
                     "stimuli": [r.stimulus for r in test], "prime_s": PRIME_S, "score_from_s": SCORE_FROM_S,
                     "temperature": temperature, "sigma_temperature": sigma_temperature, "base_seed": seed,
                     "steer": steer,
                     "beat_align": {"definition": "AIST++ / Bailando: mean over music beats of exp(-d^2 / 2 sigma^2), "
                                    "d = distance to the nearest local minimum of the smoothed mean joint speed",
                                    "sigma_s": em.BEAT_SIGMA_S, "smooth_s": em.BEAT_SMOOTH_S,
                                    "music_beats": "a rendered song's beats (every one), else the tempo grid where pulse "
                                    f"clarity >= {BEAT_PC_MIN}"},
                     "tempo_following": tempo_settings(),
                     "fid_k": {"window_s": em.KINETIC_WINDOW_S, "hop_s": em.KINETIC_HOP_S,
                               "features": "per joint: mean horizontal KE, mean vertical KE, mean |a| (66)"},
                     "nll_units": "nats per frame, summed over 66 normalised coordinates; nll_m adds sum(log span_m)",
                     "log_jacobian_m": log_jac},
    }


def tempo_settings() -> dict:
    """report.json's settings.tempo_following: how the tempo measures are defined (export/evaluate/tempo_following.py)."""
    from export.evaluate import tempo_following as tf

    return {"definition": "dominant rhythm = peak of the spectrum of the mean joint speed (relative to its "
                          f"{tf.LEVEL_WINDOW_S:g} s moving mean) in {tf.RHYTHM_BAND_HZ[0]:g}-{tf.RHYTHM_BAND_HZ[1]:g} Hz; "
                          "follows = within the tolerance of a simple ratio of the beat frequency (tempo / 60)",
            "simple_ratios": list(tf.SIMPLE_RATIOS), "tolerance": tf.FOLLOW_TOLERANCE,
            "follow_window_s": tf.FOLLOW_WINDOW_S, "follow_hop_s": tf.FOLLOW_HOP_S,
            "tempo": "the tempo that holds longest in the stimulus's tempo_segments, else its tempo_bpm "
                     "(manifest stimuli, else engine.music.STIMULI); changes from its tempo_segments"}


def write_report(report: dict, out: Path, model, model_path: Path, metrics_path: str | None, real: np.ndarray,
                 motions: dict, stability: dict | None, t_start: float) -> dict:
    """Add the headline, learning curve, findings and pictures; write report.json and report.md;
    -> report.json's content."""
    report["headline"] = headline(report)
    metrics = read_training_metrics(model, model_path, metrics_path)
    report["learning_curve"] = metrics
    report["findings"] = findings(report)
    t_pictures = time.monotonic()
    report["pictures"] = draw_pictures(out, real, motions, report, metrics, stability)
    report["timing_s"]["pictures"] = time.monotonic() - t_pictures
    report["timing_s"]["total"] = time.monotonic() - t_start
    (out / "report.json").write_text(json.dumps(jsonable(report), indent=1, allow_nan=False))
    (out / "report.md").write_text(report_markdown(report))
    return jsonable(report)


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
    parser.add_argument("--no-steer", action="store_true",
                        help="leave out the engine's body keeper (engine.steer): the model under the reset rule alone")


def main(args: argparse.Namespace) -> int:
    report = evaluate(args.model, args.data, args.out, args.seconds, args.seeds, stability_s=args.stability_seconds,
                      temperature=args.temperature, sigma_temperature=args.sigma_temperature,
                      metrics_path=args.metrics, seed=args.seed, progress=True, steer=not args.no_steer)
    print(f"wrote {Path(args.out) / 'report.md'} and report.json in {report['timing_s']['total']:.0f} s")
    for line in report["findings"]:
        print(f"  - {line}")
    return 0
