"""``benchmarks/backbone_budget.py`` on the mini dataset: every backbone trains a few
steps with the cpu recipe and logs its validation curve."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from tests.benchmarks.conftest import load_script
from tests.training.conftest import make_mini_dataset


@pytest.mark.parametrize(
    "extra",
    [
        ["--backbone", "vn", "--channels", "8,8,16", "--k", "6"],
        ["--backbone", "vn", "--channels", "8,8,16", "--k", "6", "--global-context"],
        ["--backbone", "gcn3d", "--channels", "8,8,8,8,8", "--k", "4"],
    ],
)
def test_backbone_budget_logs_validation(tmp_path: Path, extra: list[str]) -> None:
    data = make_mini_dataset(tmp_path / "data")
    mod = load_script("backbone_budget")
    argv = ["--train", str(data), "--val", str(data), "--out", str(tmp_path / "o"),
            "--name", "b", "--cat", "mug", "--n", "96", "--q", "16", "--batch", "2",
            "--steps", "2", "--val-every", "1", "--prop", "16", "--head", "16", *extra]  # fmt: skip
    assert mod.main(argv) == 0
    rows = list(csv.DictReader((tmp_path / "o" / "b" / "teacher" / "log.csv").open()))
    names = {r["name"] for r in rows}
    for split in mod.SPLITS:
        assert f"val/{split}/coord_rms" in names and f"val/{split}/5deg5cm" in names
