"""The pictures of `dancer evaluate`: figure3_COND.png (hand and toe trajectories and keyframes:
recording, follow, generate), measures.png (bars across conditions), stability.png and, when the
training metrics are found, learning_curves.png.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from engine.contract import MODES
from export.evaluate import measures as em
from export.evaluate.conditions import CONDITION_LABELS, CONDITIONS
from export.evaluate.report import spread_mean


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
            vals = [spread_mean(report["conditions"][c][mode].get(key)) for c in CONDITIONS]
            errs = [spread_mean(report["conditions"][c][mode].get(key), "std") for c in CONDITIONS]
            if all(v is None for v in vals):
                continue
            ax.bar(x + (k - 0.5) * 0.38, [v if v is not None else 0 for v in vals], 0.38,
                   yerr=[e if e is not None else 0 for e in errs], capsize=3, label=mode)
        ref = spread_mean(report["reference"].get(key))
        if ref is not None:
            ax.axhline(ref, color="k", ls="--", lw=1, label="recordings")
        for kind, style in (("hold", ":"), ("constant_velocity", "-.")):  # the trivial predictors
            base = spread_mean(report["baselines"].get(kind, {}).get(key))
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
        _plot_stability(plt, stability, report, out / "stability.png")
        pics["stability"] = "stability.png"
    if metrics:
        _plot_learning_curves(plt, metrics, out / "learning_curves.png")
        pics["learning_curves"] = "learning_curves.png"
    return pics


def _plot_stability(plt, stability: dict, report: dict, path: Path) -> None:
    """Mean joint speed per stability window of every free run, against the recordings'."""
    fig, ax = plt.subplots(figsize=(9, 4))
    for c, v in stability["conditions"].items():
        for s, run in enumerate(v["runs"]):
            w = np.asarray(run["window_speed_mps"])
            ax.plot((np.arange(len(w)) + 0.5) * em.STABILITY_WINDOW_S / 60, w,
                    color=f"C{CONDITIONS.index(c)}", alpha=0.8, label=CONDITION_LABELS[c] if s == 0 else None)
    ax.axhline(spread_mean(report["reference"]["speed_body_mps"]), color="k", ls="--", label="recordings")
    ax.set_xlabel("minutes of free running")
    ax.set_ylabel(f"mean joint speed per {em.STABILITY_WINDOW_S:g} s (m/s)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_learning_curves(plt, metrics: list[dict], path: Path) -> None:
    """The training run's NLL columns per epoch."""
    fig, ax = plt.subplots(figsize=(7, 4))
    epochs = [row.get("epoch", i + 1) for i, row in enumerate(metrics)]
    for key in ("train_nll", "val_nll", "val_nll_shuffled_audio"):
        if all(key in row for row in metrics):
            ax.plot(epochs, [row[key] for row in metrics], marker="o", label=key)
    ax.set_xlabel("epoch")
    ax.set_ylabel("NLL (nats/frame, normalised units)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
