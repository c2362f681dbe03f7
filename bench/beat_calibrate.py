"""Fit the beat tracker's confidence on the corpus's tune split: a logistic regression of "the phase is
right" (bench/beat_scores.phase_right) on the tracker's three readings: its evidence (nats per frame),
the logit of its phase concentration and the logit of the mass near its most likely tempo. The beatless signals count as never right. Prints the three
constants for engine/features/beat.py (CONF_EVIDENCE_W, CONF_CONC_W, CONF_TEMPO_W, CONF_BIAS) and a reliability
table. The held-out split is never read here.

    NUMBA_CACHE_DIR=.numba_cache .venv/bin/python bench/beat_calibrate.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from beat_corpus import VARIANTS, load_corpus, read  # noqa: E402
from beat_scores import TRIM_S, Track, phase_right  # noqa: E402

FIT_FROM_S = 2.0  # outputs before this are the tracker's start-up, left out of the fit


def readings(split: str = "tune"):
    """-> (X (n, 3) [evidence, logit phase concentration, logit tempo concentration], y (n,) phase
    right, song index (n,)), over the outputs the gates leave open (confidence > 0)."""
    from engine import features as F
    root, manifest = load_corpus()
    xs, ys, ids = [], [], []
    items = [s for s in manifest["songs"] if s["split"] == split]
    for i, song in enumerate(items):
        for variant in VARIANTS:
            x, sr = read(root, song, variant)
            f = F.extract_all(x, sr, beat=True)
            conc = np.clip(f["beat_concentration"], 1e-9, 1 - 1e-9)
            near = np.clip(f["beat_tempo_concentration"], 1e-9, 1 - 1e-9)
            active = f["beat_confidence"] > 0  # the evidence and activity gates stay as they are
            feats = np.column_stack([f["beat_evidence"], np.log(conc / (1 - conc)), np.log(near / (1 - near))])
            if song["kind"] == "song":
                ref = np.asarray(song["beats"])
                tr = Track(np.zeros(0), f["t"], f["beat_phase"], f["beat_bpm"], f["beat_confidence"])
                inside, right = phase_right(tr, ref)
                keep = inside & (f["t"] >= FIT_FROM_S)
            else:
                keep = f["t"] >= FIT_FROM_S
                right = np.zeros(len(f["t"]), bool)
            keep &= active
            xs.append(feats[keep])
            ys.append(right[keep])
            ids.append(np.full(int(keep.sum()), i))
    return np.concatenate(xs), np.concatenate(ys).astype(float), np.concatenate(ids)


def fit_logistic(X: np.ndarray, y: np.ndarray, ridge: float = 1e-3, steps: int = 50) -> np.ndarray:
    """Newton's method for w (F + 1,): p = sigmoid(X @ w[:F] + w[F])."""
    A = np.column_stack([X, np.ones(len(X))])
    w = np.zeros(A.shape[1])
    for _ in range(steps):
        p = 1 / (1 + np.exp(-A @ w))
        g = A.T @ (p - y) + ridge * w
        H = (A * (p * (1 - p))[:, None]).T @ A + ridge * np.eye(len(w))
        w -= np.linalg.solve(H, g)
    return w


def reliability(p: np.ndarray, y: np.ndarray, bins: int = 5) -> list[tuple[float, float, float, int]]:
    """(lo, hi, fraction right, count) per confidence bin."""
    edges = np.linspace(0, 1, bins + 1)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (p >= lo) & (p < hi if hi < 1 else p <= hi)
        out.append((lo, hi, float(y[m].mean()) if m.any() else float("nan"), int(m.sum())))
    return out


def main() -> None:
    X, y, _ = readings("tune")
    w = fit_logistic(X, y)
    p = 1 / (1 + np.exp(-(X @ w[:3] + w[3])))
    print(f"CONF_EVIDENCE_W = {w[0]:.2f}\nCONF_CONC_W = {w[1]:.3f}\nCONF_TEMPO_W = {w[2]:.3f}\nCONF_BIAS = {w[3]:.3f}")
    print(f"fraction right {y.mean():.3f} over {len(y)} outputs (after {FIT_FROM_S} s; scores trim {TRIM_S} s)")
    for lo, hi, frac, n in reliability(p, y):
        print(f"  confidence {lo:.1f}-{hi:.1f}: right {frac:.2f} of {n}")


if __name__ == "__main__":
    main()
