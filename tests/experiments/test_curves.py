"""Snapshot views and the equal-CPU / equal-accuracy table of the main page."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from pipspose.experiments import curves, main
from pipspose.experiments.common import ExperimentContext, VariantResult
from pipspose.training.checkpoint import load_checkpoint, save_checkpoint
from pipspose.training.trainer import snapshot_path


def _ckpt(path: Path, step: int, cpu: float, value: float) -> None:
    save_checkpoint(path, model={"w": torch.full((2,), value)}, step=step, config={},
                    extra={"cpu_s": cpu})  # fmt: skip


def test_snapshot_views_link_each_step_with_the_samplers(tmp_path: Path) -> None:
    run = tmp_path / "run"
    for cat, k in (("mug", 1.0), ("laptop", 3.0)):
        for step in (5, 10):
            _ckpt(snapshot_path(run / cat / "student", step), step, k * step, step)
        _ckpt(run / cat / "student" / "checkpoint.pt", 10, k * 10, 10)
        _ckpt(run / cat / "sampler" / "checkpoint.pt", 3, 0.0, -1)
    _ckpt(snapshot_path(run / "mug" / "student", 15), 15, 15.0, 15)  # only one category
    views = curves.snapshot_views(run, "student", ["laptop", "mug"])
    assert [(s, cpu) for s, _, cpu in views] == [(5, 10.0), (10, 20.0)]  # mean over cats
    step, view, _ = views[1]
    assert view == run / "snapshots" / "student" / "step_000010"
    ck = load_checkpoint(view / "mug" / "student" / "checkpoint.pt")
    assert ck.step == 10 and float(ck.model["w"][0]) == 10.0
    assert (view / "laptop" / "sampler" / "checkpoint.pt").samefile(
        run / "laptop" / "sampler" / "checkpoint.pt"
    )
    assert curves.snapshot_views(run, "student", ["laptop", "mug"]) == views  # idempotent
    assert curves.stage_cpu_s(run, "student", ["laptop", "mug"]) == 20.0
    assert math.isnan(curves.stage_cpu_s(run, "field_dense", ["mug"]))
    assert curves.snapshot_views(run, "field_dense", ["mug"]) == []


def _curve(accs: list[float], cpu_per_step: float) -> list[dict]:
    return [
        {"step": 500 * (i + 1), "cpu_s": 60 * cpu_per_step * (i + 1), "acc_5deg5cm": a,
         "rot_err_median_deg": 1.0, "trans_err_median_cm": 1.0, "num_queries": 10.0 * (i + 1)}
        for i, a in enumerate(accs)
    ]  # fmt: skip


def test_equal_cpu_and_accuracy_reads_the_curves(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # PIPS-S: 1.2 CPU-min a snapshot, reaches the dense final 0.5 at step 1000;
    # dense: 1.0 a snapshot; the others never reach it
    table = {
        main.FULL: _curve([0.3, 0.55, 0.6, 0.62], 1.2),
        "dense random": _curve([0.2, 0.3, 0.4, 0.5], 1.0),
        "near-surface": _curve([0.1, 0.2, 0.3, 0.35], 1.0),
        "observed points (NOCS-style)": _curve([0.1, 0.2, 0.3, 0.45], 0.5),
    }
    monkeypatch.setattr(main, "snapshot_curve", lambda ctx, run, data, st, cats: table[st])
    res = {
        lab: [VariantResult(lab, 0, tmp_path, lab, 0.0,
                            {"all": {"acc_5deg5cm": table[lab][-1]["acc_5deg5cm"]}})]
        for lab, _ in main.MAIN_VARIANTS
    }  # fmt: skip
    ctx = ExperimentContext("main", "tiny", [0], tmp_path, tmp_path)
    rows, part = main._equal_cpu_and_accuracy(ctx, tmp_path, res, ["mug"])
    by = {r["method"]: r for r in rows}
    full, dense = by[main.FULL], by["dense random"]
    assert full["reach_step"] == [1000.0] and full["reach_cpu_min"] == [2.4]
    assert dense["reach_step"] == [2000.0] and dense["reach_cpu_min"] == [4.0]
    assert math.isnan(by["near-surface"]["reach_cpu_min"][0])
    # the cheapest finished student used 2 CPU-min: PIPS-S's last snapshot within it
    # is step 500 (1.2), dense's is step 1000 (2.0)
    assert full["at_equal_cpu"] == [0.3] and dense["at_equal_cpu"] == [0.3]
    assert full["step_1500"] == [0.6] and full["queries"] == [40.0]
    assert "PIPS-S needs 2.4 CPU-min (dense 4)" in part
    assert "never" not in part
