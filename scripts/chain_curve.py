"""The learning curve of a chain of trainings (each `dancer train --init` the last one's model):
every run's metrics.csv in order, each run a stage of its own, epochs numbered along the chain.

    .venv/bin/python scripts/chain_curve.py runs/a/metrics.csv runs/b/metrics.csv ... \\
        --csv models/NAME.metrics.csv --png models/NAME-learning-curve.png --title "NAME: a | b"

A chain written by this script can be the first input: its stages are kept, and the runs after it
go on from its last (a shipped model's metrics.csv, models/NAME.metrics.csv, then a pass trained on
from it).

Writes the chain's rows (the columns of export/train/metrics.py and `stage`, 1 for the first run)
and a picture: validation NLL with and without the music on the left, the bare model's free-run
checks on the right, a grey line where a stage begins.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from export.train.metrics import METRIC_FIELDS  # noqa: E402

FIELDS = tuple(METRIC_FIELDS) + ("stage",)


def chain_rows(paths: list[Path]) -> list[dict]:
    """Each metrics.csv's rows in order -> the chain's rows, floats (None for an empty cell), with
    `epoch` renumbered 1, 2, ... along the chain and `stage` the run's place in it (1, 2, ...)."""
    rows: list[dict] = []
    for path in paths:
        before = rows[-1]["stage"] if rows else 0
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                out = {k: (float(row[k]) if row.get(k) not in (None, "") else None) for k in METRIC_FIELDS}
                # a chain's own csv keeps its stages; a run's metrics.csv is one stage
                out.update(epoch=len(rows) + 1, stage=before + int(float(row.get("stage") or 1)))
                rows.append(out)
    if not rows:
        raise SystemExit("chain_curve: no epochs in " + ", ".join(map(str, paths)))
    return rows


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r["epoch"] for r in rows]
    starts = [r["epoch"] - 0.5 for a, r in zip(rows, rows[1:]) if r["stage"] != a["stage"]]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    left.plot(epochs, [r["val_nll"] for r in rows], "o-", label="val NLL")
    left.plot(epochs, [r["val_nll_shuffled_audio"] for r in rows], "s--", label="val NLL, shuffled audio")
    left.set(title="likelihood (validation)", xlabel="epoch of the chain", ylabel="nats/frame")
    for key, style, label in (("val_gen_in_range", "o-", "free run in range"),
                              ("val_gen_speed_ratio", "s-", "free-run speed ÷ data"),
                              ("val_gen_hand_flux_r", "^-", "free-run hand~flux r")):
        points = [(r["epoch"], r[key]) for r in rows if r[key] is not None]
        if points:
            right.plot(*zip(*points), style, label=label)
    right.set(title="the bare model, 30 s free runs (no engine rules)", xlabel="epoch of the chain")
    for ax in (left, right):
        for x in starts:
            ax.axvline(x, color="grey", lw=0.8)
        if ax.get_legend_handles_labels()[0]:  # a chain without free-run checks leaves the right empty
            ax.legend()
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("metrics", type=Path, nargs="+", help="each run's metrics.csv, in the chain's order")
    parser.add_argument("--csv", type=Path, required=True, help="the chain's rows, written here")
    parser.add_argument("--png", type=Path, required=True, help="the picture, written here")
    parser.add_argument("--title", default="", help="the picture's title")
    args = parser.parse_args(argv)
    rows = chain_rows(args.metrics)
    with args.csv.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows({k: ("" if r[k] is None else r[k]) for k in FIELDS} for r in rows)
    plot(rows, args.png, args.title)
    print(f"wrote {args.csv} ({len(rows)} epochs, {rows[-1]['stage']} stages) and {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
