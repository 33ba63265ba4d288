"""``benchmarks/train_throughput.py`` on the mini dataset at the tiny preset: a JSON
row for every stage of ``pipspose train all``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.benchmarks.conftest import load_script
from tests.training.conftest import make_mini_dataset

STAGES = ["teacher", "pseudo_gt", "sampler", "pips_cache_pips_s", "student"]


def test_train_throughput_tiny(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = make_mini_dataset(tmp_path / "data")
    mod = load_script("train_throughput")
    argv = ["--data", str(data), "--presets", "tiny", "--objects", "2", "--steps", "1",
            "--warmup", "1", "--out", str(tmp_path / "runs"), "--json"]  # fmt: skip
    assert mod.main(argv) == 0
    rows = [json.loads(ln) for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    assert [r["stage"] for r in rows] == STAGES
    for r in rows:
        assert r["preset"] == "tiny" and r["threads"] == 1 and r["device"] == "cpu"
        if r["stage"] in ("teacher", "sampler", "student"):
            assert r["steps"] == 1 and r["steps_per_s"] > 0 and r["cpu_s_per_step"] > 0
            assert r["objects_per_s"] == pytest.approx(r["batch"] * r["steps_per_s"])
            # Each trained stage wrote its final checkpoint where `train all` would.
            assert (tmp_path / "runs" / "tiny" / r["stage"] / "checkpoint.pt").is_file()
        else:
            assert r["objects"] == 2 and r["wall_s"] > 0
    assert rows[3]["points_per_object"] >= 3


def test_train_throughput_times_the_student_at_each_query_count(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    data = make_mini_dataset(tmp_path / "data")
    mod = load_script("train_throughput")
    argv = ["--data", str(data), "--presets", "tiny", "--objects", "2", "--steps", "1",
            "--warmup", "1", "--out", str(tmp_path / "runs"), "--json",
            "--student-queries", "8,32"]  # fmt: skip
    assert mod.main(argv) == 0
    rows = [json.loads(ln) for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    students = [r for r in rows if r["stage"] == "student"]
    assert [r["queries"] for r in students] == [8, 32]
    for q in (8, 32):
        assert (
            tmp_path / "runs" / "tiny" / f"student_q{q}" / "student" / "checkpoint.pt"
        ).is_file()


@pytest.mark.parametrize("bad", ["8,x", "0,8"])
def test_train_throughput_rejects_bad_query_counts(tmp_path: Path, bad: str) -> None:
    mod = load_script("train_throughput")
    with pytest.raises(SystemExit):
        mod.main(["--data", str(tmp_path), "--student-queries", bad])


def test_train_throughput_needs_data(tmp_path: Path) -> None:
    mod = load_script("train_throughput")
    with pytest.raises(SystemExit):
        mod.main(["--data", str(tmp_path / "missing")])


def test_train_throughput_refuses_a_device_it_cannot_use(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    mod = load_script("train_throughput")
    with pytest.raises(SystemExit):
        mod.main(["--data", str(tmp_path), "--device", "gpu0"])
    assert "--device: device 'gpu0' is not a torch device; expected cpu, cuda or cuda:N" in (
        capsys.readouterr().err
    )
