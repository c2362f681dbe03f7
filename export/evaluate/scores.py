"""The scores of `dancer evaluate`: the motion measures of every run, the recordings' own figures
they are read against, the follow-mode likelihoods and the trivial predictors.

Measures are defined in export/evaluate/measures.py; the couplings use export/measures.py, the same
code that measured the dataset's true couplings. A spread entry is em.spread's {mean, std, ...}
over recordings x seeds.
"""

from __future__ import annotations

import numpy as np

from engine.contract import FEATURE_NAMES, FPS, JOINT_SHAPE, MODES
from export.evaluate import measures as em
from export.evaluate.conditions import CONDITIONS
from export.measures import MEASURES, coupling_r
from export.evaluate.tempo_following import change_measures, tempo_measures

# Seconds per block for the spread of NLL within recordings, and the independent units of the
# listening verdict: a dance's NLL is correlated over seconds (phrases, tempo), so 10 s blocks
# understated the standard error; blocks of 20 s or more are close to independent.
NLL_BLOCK_S = 20.0


def motion_measures(motion: np.ndarray, features: np.ndarray, reference: np.ndarray, beats: tuple,
                    couplings: list[dict], start: int, period_s: float | None, changes=()) -> dict:
    """Every per-motion measure. motion/reference (T, 22, 3) metres, features (T, 3) raw; frames >= start.
    beats: export/evaluate/conditions.py's music_beats, (beats, half beats) in s on the song's clock.
    period_s: the music's beat period (None without a tempo); changes: its tempo changes
    (export/evaluate/tempo_following.py's tempo_changes, on the song's clock, frame 0 at 0 s)."""
    seg = motion[start:]
    out = dict(em.jitter(seg))
    out.update({f"speed_{k}_mps": v for k, v in em.mean_speeds(seg).items()})
    out["distance_to_priming_m"] = em.distance_to(seg, reference[start:])
    for c in couplings:
        out[f"r_{c['measure']}~{c['feature']}"] = (
            None if not np.any(features[:, FEATURE_NAMES.index(c["feature"])])
            else coupling_r(motion, features, c["measure"], c["feature"], FPS, lag_s=float(c.get("lag_s", 0.0))))
    motion_beats = em.kinematic_beats(seg) + start / FPS
    on, half = (b[b >= start / FPS] for b in beats)
    out["beat_align"] = em.beat_alignment(on, motion_beats)
    # The other phase: the same motion against the half beats, the midpoints of neighbouring beats
    # (they move with the beat through a tempo change). None where there are none.
    out["beat_align_offbeat"] = em.beat_alignment(half, motion_beats) if half.size else None
    out.update(tempo_measures(seg, 60.0 / period_s if period_s else None))
    out.update(change_measures(seg, list(changes), start / FPS))
    return out


TEMPO_KEYS = ("rhythm_hz", "tempo_ratio", "tempo_ratio_distance", "tempo_follows", "tempo_changes_followed",
              "tempo_follow_time_s")
MEASURE_KEYS_BASE = ("accel_mps2", "jerk_mps3", "speed_head_mps", "speed_hands_mps", "speed_feet_mps",
                     "speed_body_mps", "distance_to_priming_m", "beat_align", "beat_align_offbeat") + TEMPO_KEYS


def dataset_couplings(dataset) -> list[dict]:
    """The dataset's documented couplings; hand~flux_high and body~pulse_clarity are always measured."""

    found = [dict(c) for c in dataset.manifest.get("couplings") or []
             if c.get("measure") in MEASURES and c.get("feature") in FEATURE_NAMES]
    have = {(c["measure"], c["feature"]) for c in found}
    for measure, feature in (("hand_speed", "flux_high"), ("body_speed", "pulse_clarity")):
        if (measure, feature) not in have:
            found.append({"measure": measure, "feature": feature, "lag_s": 0.0, "strength": None, "measured_r": None})
    return found


def shifted(entry: dict, offset: float) -> dict:
    """A spread entry moved by a constant (the metres Jacobian): mean, min and max shift, spreads stay."""
    return {k: (v + offset if k in ("mean", "min", "max") and v is not None else v) for k, v in entry.items()}


def block_means(values: np.ndarray, block: int) -> np.ndarray:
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
            err_mm.append(1000 * float(np.linalg.norm((e * span_m).reshape(len(e), *JOINT_SHAPE), axis=-1).mean()))
        s = em.spread(per_rec)
        out[kind] = {"nll": s, "nll_m": shifted(s, log_jac), "mean_joint_error_mm": em.spread(err_mm)}
    return out


# ----- the experiment ---------------------------------------------------------------------------


def reference_measures(real: np.ndarray, features: np.ndarray, beats: list, periods: list, couplings: list[dict],
                       prime: int, train, changes: list | None = None) -> dict:
    """The measures of the test recordings themselves (real (R, T, 22, 3) metres, hearing their own
    music), and the FID_k of the training recordings against them: the floor of FID_k.
    changes: each recording's song's tempo changes (none when None)."""
    R = len(real)
    changes = changes or [[] for _ in range(R)]
    rows = [motion_measures(real[r], features[r], real[r], beats[r], couplings, prime, periods[r], changes[r])
            for r in range(R)]
    reference = {k: em.spread([row[k] for row in rows]) for k in rows[0]}
    reference["tempo_by_recording"] = tempo_by_recording(rows, periods, 1)
    fid_floor = em.fid_k([r.motion for r in train], [real[r, prime:] for r in range(R)]) if train else None
    reference["fid_k"] = {"mean": fid_floor, "note": "FID_k of the training recordings against the test recordings"}
    return reference


def condition_scores(run: dict, motions: dict, mean_m: np.ndarray, real: np.ndarray, feats: dict, beats: dict,
                     periods: dict, couplings: list[dict], prime: int, start: int, log_jac: float,
                     changes: dict | None = None) -> dict:
    """{condition: {mode: {measure: spread}}}: the motion measures and FID_k of every mode, the
    resets of generate, the likelihoods of follow. motions[mode] (C, R, S, T, 22, 3) and mean_m
    (C, R, T, 22, 3) metres; run: rollout_conditions' outputs; scored from frame `start` (NLL)
    and `prime` (motion). changes: {condition: each recording's song's tempo changes}."""
    C, R, S, T = motions["follow"].shape[:4]
    nll = run["nll"].reshape(C, R, T)
    changes = changes or {c: [[] for _ in range(R)] for c in CONDITIONS}
    results: dict = {}
    for ci, c in enumerate(CONDITIONS):
        results[c] = {}
        for mode in MODES:
            rows = [motion_measures(motions[mode][ci, r, s], feats[c][r], real[r], beats[c][r], couplings, prime,
                                    periods[c][r], changes[c][r])
                    for r in range(R) for s in range(S)]
            entry = {k: em.spread([row[k] for row in rows]) for k in rows[0]}
            entry["tempo_by_recording"] = tempo_by_recording(rows, periods[c], S)
            fids = [em.fid_k([real[r, prime:] for r in range(R)], [motions[mode][ci, r, s, prime:] for r in range(R)])
                    for s in range(S)]
            entry["fid_k"] = em.spread(fids)
            if mode == "generate":
                minutes = (T - prime) / FPS / 60
                entry["resets_per_min"] = em.spread(run["resets"].reshape(C, R, S)[ci].reshape(-1) / minutes)
                entry["collapsed_fraction"] = em.spread(run["collapses"].reshape(C, R, S)[ci].reshape(-1) / (T - prime))
                entry["steered_fraction"] = em.spread(run["steered"].reshape(C, R, S)[ci].reshape(-1) / (T - prime))
            if mode == "follow":
                entry.update(follow_likelihood(nll, ci, mean_m[ci], real, start, log_jac))
            results[c][mode] = entry
    return results


def follow_likelihood(nll: np.ndarray, ci: int, mean_m: np.ndarray, real: np.ndarray, start: int,
                      log_jac: float) -> dict:
    """Condition ci's follow-mode likelihood entries: NLL per recording and per NLL_BLOCK_S block (in
    units and in metres), the mixture mean's joint error, and (not own music) the gap to own music.
    nll (C, R, T) nats per frame; mean_m, real (R, T, 22, 3) metres."""
    R = nll.shape[1]
    block = int(NLL_BLOCK_S * FPS)
    entry = {}
    per_rec = [float(np.nanmean(nll[ci, r, start:])) for r in range(R)]
    entry["nll"] = em.spread(per_rec)
    entry["nll_m"] = shifted(entry["nll"], log_jac)
    entry["nll_blocks"] = em.spread(np.concatenate([block_means(nll[ci, r, start:], block) for r in range(R)]))
    err = np.linalg.norm(mean_m[:, start:] - real[:, start:], axis=-1).mean(axis=(1, 2))
    entry["mean_joint_error_mm"] = em.spread(1000 * err)
    if CONDITIONS[ci] != "own":
        gap_rec = [float(np.nanmean(nll[ci, r, start:] - nll[0, r, start:])) for r in range(R)]
        gap_blk = np.concatenate([block_means(nll[ci, r, start:] - nll[0, r, start:], block) for r in range(R)])
        entry["nll_gap_vs_own"] = {"recordings": em.spread(gap_rec), "blocks": em.spread(gap_blk)}
    return entry


def tempo_by_recording(rows: list[dict], periods: list, seeds: int) -> list[dict]:
    """Tempo following per recording (rows: motion_measures' of recording r, seed s at r * seeds + s):
    [{tempo_bpm (None without a tempo), and per seed rhythm_hz, tempo_ratio, tempo_ratio_distance,
    tempo_follows}], in the order of the report's settings.recordings."""
    out = []
    for r, period in enumerate(periods):
        mine = rows[r * seeds:(r + 1) * seeds]
        out.append({"tempo_bpm": 60.0 / period if period else None,
                    **{k: [row[k] for row in mine] for k in TEMPO_KEYS[:4]}})
    return out
