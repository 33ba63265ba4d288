"""The training calls' environment record (``env`` in ``RUN/train_summary.json``) and
what an experiment page says about it: runs are bit-reproducible only for one torch
thread count, so a page names the counts its runs were trained with."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from pipspose.experiments.common import ExperimentContext, write_tables
from pipspose.runs.train_summary import training_env, training_threads


def _summary(run: Path, entries: list[dict]) -> Path:
    run.mkdir(parents=True, exist_ok=True)
    (run / "train_summary.json").write_text(json.dumps(entries))
    return run


def _trained(threads: int | None, skipped: bool = False) -> dict:
    row = {"category": "mug", "stage": "teacher", "steps": 2, "wall_s": 1.0}
    if skipped:
        row["skipped"] = True
    e: dict = {"what": "all", "call": "x", "rows": [{"stage": "load"}, row]}
    if threads is not None:
        e["env"] = {"threads": threads}
    return e


def test_training_env_names_threads_and_versions() -> None:
    env = training_env(2, torch.device("cpu"))
    assert env["threads"] == torch.get_num_threads() and env["torch"] == torch.__version__
    assert env["world_size"] == 2 and env["device"] == "cpu" and env["platform"]


def test_training_threads_counts_training_calls_only(tmp_path: Path) -> None:
    a = _summary(tmp_path / "a", [_trained(1), _trained(None), _trained(4, skipped=True)])
    b = _summary(tmp_path / "b", [_trained(2), {"what": "all", "rows": [{"stage": "load"}]}])
    assert training_threads([a]) == ([1], 1)  # the skipped-only call does not count
    assert training_threads([a, b, a]) == ([1, 2], 1)  # a folder listed twice counts once
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "train_summary.json").write_text("{broken")
    assert training_threads([tmp_path / "c", tmp_path / "none"]) == ([], 1)


def test_page_header_names_the_training_threads(tmp_path: Path) -> None:
    ctx = ExperimentContext("t", "tiny", [0], tmp_path / "out", tmp_path / "work")
    rows, cols = [{"method": "A"}], [("method", "method")]
    md = write_tables(ctx, rows, cols, title="T", verdict="v").md_path.read_text()
    assert "training threads" not in md  # no runs trained for this page
    ctx.runs.add(_summary(tmp_path / "r1", [_trained(1)]))
    md = write_tables(ctx, rows, cols, title="T", verdict="v").md_path.read_text()
    assert "- training threads (torch intra-op): 1\n" in md
    ctx.runs.add(_summary(tmp_path / "r2", [_trained(2), _trained(None)]))
    md = write_tables(ctx, rows, cols, title="T", verdict="v").md_path.read_text()
    assert "1, 2 (mixed: the seeds are not reproducible run by run)" in md
    assert "not recorded for 1 training call(s)" in md
    ctx.runs.clear()
    ctx.runs.add(_summary(tmp_path / "r3", [_trained(None)]))
    md = write_tables(ctx, rows, cols, title="T", verdict="v").md_path.read_text()
    assert "- training threads (torch intra-op): not recorded\n" in md
