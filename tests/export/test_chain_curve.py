"""scripts/chain_curve.py: a chain of trainings' metrics read as one curve."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

pytest.importorskip("matplotlib")

from export.train.metrics import METRIC_FIELDS, write_metrics  # noqa: E402
from project_files import load_script  # noqa: E402


def _run(folder: Path, nlls: list[float]) -> Path:
    folder.mkdir()
    rows = [{k: None for k in METRIC_FIELDS} | {"epoch": i + 1, "train_nll": v, "val_nll": v - 1,
                                                "val_nll_shuffled_audio": v + 1} for i, v in enumerate(nlls)]
    write_metrics(rows, folder / "metrics.csv")
    return folder / "metrics.csv"


def test_each_run_is_a_stage_and_the_epochs_run_on_along_the_chain(tmp_path):
    chain = load_script("chain_curve")
    first, second = _run(tmp_path / "a", [-10.0, -20.0, -25.0]), _run(tmp_path / "b", [-24.0, -26.0])
    out_csv, out_png = tmp_path / "chain.csv", tmp_path / "chain.png"
    assert chain.main([str(first), str(second), "--csv", str(out_csv), "--png", str(out_png)]) == 0
    rows = list(csv.DictReader(out_csv.open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3, 4, 5]
    assert [int(r["stage"]) for r in rows] == [1, 1, 1, 2, 2]
    assert [float(r["val_nll"]) for r in rows] == [-11.0, -21.0, -26.0, -25.0, -27.0]
    assert rows[0]["val_gen_in_range"] == ""  # a run without free-run checks leaves them empty
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a chain goes on from its own csv: its stages kept, the next run one stage after its last
    third = _run(tmp_path / "c", [-30.0])
    assert chain.main([str(out_csv), str(third), "--csv", str(tmp_path / "on.csv"), "--png", str(out_png)]) == 0
    rows = list(csv.DictReader((tmp_path / "on.csv").open()))
    assert [int(r["stage"]) for r in rows] == [1, 1, 1, 2, 2, 3] and [int(r["epoch"]) for r in rows] == [1, 2, 3, 4, 5, 6]
