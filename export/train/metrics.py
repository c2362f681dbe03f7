"""A training run's record: RUN_DIR/metrics.csv (one row per epoch) and learning_curve.png.

NLL columns are nats per frame (summed over the pose coordinates, normalised units); the val_gen_*
columns are the closed-loop check's (export/train/closed_loop.py), empty when it could not run.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

METRIC_FIELDS = ("epoch", "train_nll", "val_nll", "val_nll_shuffled_audio", "val_gen_hand_flux_r",
                 "val_gen_hand_flux_r_shuffled_audio", "val_gen_in_range", "val_gen_speed_ratio", "seconds")


def read_metrics(path: Path) -> list[dict]:
    """metrics.csv -> one dict per epoch (epoch int, numbers float, empty cells None); [] when absent."""
    if not path.is_file():
        return []
    with path.open() as f:
        return [{k: (int(v) if k == "epoch" else None if v in (None, "") else float(v)) for k, v in row.items()}
                for row in csv.DictReader(f)]


def write_metrics(rows: list[dict], path: Path) -> None:
    """Write every epoch's row (None as an empty cell)."""
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRIC_FIELDS, restval="")
        writer.writeheader()
        writer.writerows({k: ("" if v is None else v) for k, v in r.items()} for r in rows)


def plot_learning_curve(rows: list[dict], path: Path) -> None:
    """learning_curve.png: train and validation NLL per epoch, the free-run r on its own axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r["epoch"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(epochs, [r["train_nll"] for r in rows], "o-", label="train")
    ax.plot(epochs, [r["val_nll"] for r in rows], "o-", label="validation")
    ax.plot(epochs, [r["val_nll_shuffled_audio"] for r in rows], "o--", label="validation, shuffled audio")
    ax.set_xlabel("epoch")
    ax.set_ylabel("NLL per frame (nats)")
    ax.legend(loc="upper left")
    ax.grid(alpha=0.3)
    ax2 = None
    for key, style, label in (("val_gen_hand_flux_r", "s:", "free-run r(hand speed, flux_high)"),
                              ("val_gen_hand_flux_r_shuffled_audio", "x:", "same, shuffled audio")):
        gen = [(r["epoch"], r[key]) for r in rows if r.get(key) is not None]
        if gen:  # the free-running check on its own scale, -1..1
            ax2 = ax2 or ax.twinx()
            ax2.plot(*zip(*gen), style, label=label)
    if ax2 is not None:
        ax2.set_ylim(-1, 1)
        ax2.set_ylabel("Pearson r")
        ax2.legend(loc="upper right")
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)
