"""``benchmarks/busy_cpu.py`` on the mini dataset: both conditions run the real CLI and
the summary carries the busy / idle ratio."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.benchmarks.conftest import load_script
from tests.training.conftest import make_mini_dataset


def test_busy_cpu_reports_the_ratio(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = make_mini_dataset(tmp_path / "data")
    mod = load_script("busy_cpu")
    argv = ["--data", str(data), "--out", str(tmp_path / "o"), "--category", "mug",
            "--steps", "2", "--repeats", "1", "--threads", "default"]  # fmt: skip
    assert mod.main(argv) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    row = lines[0]
    assert row["threads"] == "default" and row["idle_s"] > 0 and row["busy_s"] > 0
    assert row["busy_over_idle"] == round(row["busy_s"] / row["idle_s"], 2)
    assert lines[-1]["summary"] == {"default": row["busy_over_idle"]}
    assert (tmp_path / "o" / "default_busy_0" / "mug" / "teacher" / "checkpoint.pt").is_file()
