"""Test-time learning curves of a student from its training snapshots, and the training
CPU it needs to reach an accuracy (the paper's efficiency claim made concrete).

A student trained with ``snapshot_every`` keeps its weights at those steps
(``RUN/<cat>/<student>/snapshots/step_<N>.pt``, :func:`~pipspose.training.trainer.snapshot_path`).
Each step common to every category becomes a *snapshot view*: a run folder
``RUN/snapshots/<student>/step_<N>/`` whose ``<cat>/<student>/checkpoint.pt`` is a hard
link to that snapshot and whose samplers are links to the run's, so the full estimator
scores it exactly as it scores the finished student (same queries, fit and metrics;
cached like any evaluation). The CPU of a point on the curve is the student stage's
process CPU at that step (``extra["cpu_s"]``), averaged over the categories.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pipspose.experiments.common import ExperimentContext, evaluate, link_tree
from pipspose.training.checkpoint import load_checkpoint
from pipspose.training.stages import SAMPLER_FOLDERS
from pipspose.training.trainer import list_snapshots

__all__ = ["first_reaching", "snapshot_curve", "snapshot_views", "stage_cpu_s"]


def stage_cpu_s(run_dir: Path, stage: str, categories: Sequence[str]) -> float:
    """Process CPU seconds of the finished ``stage`` per category (mean over
    ``categories``; from each checkpoint's ``extra["cpu_s"]``), NaN where one lacks it."""
    vals = []
    for c in categories:
        ck = Path(run_dir) / c / stage / "checkpoint.pt"
        v = load_checkpoint(ck).extra.get("cpu_s") if ck.is_file() else None
        vals.append(float(v) if isinstance(v, int | float) else math.nan)
    return sum(vals) / len(vals) if vals else math.nan


def snapshot_views(
    run_dir: Path, student: str, categories: Sequence[str]
) -> list[tuple[int, Path, float]]:
    """``(step, view run folder, mean CPU s at that step)`` for every snapshot step that
    every category has, by step (empty when the student kept none)."""
    run_dir = Path(run_dir)
    per_cat = {c: dict(list_snapshots(run_dir / c / student)) for c in categories}
    steps = sorted(set.intersection(*(set(d) for d in per_cat.values()))) if per_cat else []
    out = []
    for step in steps:
        view = run_dir / "snapshots" / student / f"step_{step:06d}"
        cpu = []
        for c in categories:
            snap = per_cat[c][step]
            link_tree(snap, view / c / student / "checkpoint.pt")
            for s in SAMPLER_FOLDERS:
                src = run_dir / c / s / "checkpoint.pt"
                if src.is_file():
                    link_tree(src, view / c / s / "checkpoint.pt")
            v = load_checkpoint(snap).extra.get("cpu_s")
            cpu.append(float(v) if isinstance(v, int | float) else math.nan)
        out.append((step, view, sum(cpu) / len(cpu)))
    return out


def snapshot_curve(
    ctx: ExperimentContext,
    run_dir: Path,
    data: Path,
    student: str,
    categories: Sequence[str],
    splits: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """``[{"step", "cpu_s", "acc_5deg5cm", "rot_err_median_deg", "trans_err_median_cm",
    "num_queries"}]`` of every snapshot of ``student``, scored by the full estimator on
    the test splits of ``data`` (cached per view)."""
    rows = []
    for step, view, cpu in snapshot_views(run_dir, student, categories):
        summ = evaluate(ctx, view, data, student, splits)["all"]
        rows.append(
            {
                "step": step,
                "cpu_s": cpu,
                **{
                    k: summ[k]
                    for k in (
                        "acc_5deg5cm",
                        "rot_err_median_deg",
                        "trans_err_median_cm",
                        "num_queries",
                    )
                },
            }
        )
    return rows


def first_reaching(
    curve: Sequence[dict[str, Any]], target: float, key: str = "acc_5deg5cm"
) -> dict[str, Any] | None:
    """The first point of ``curve`` (by step) whose ``key`` is at least ``target``, or
    None when none is.

    >>> first_reaching([{"step": 1, "acc_5deg5cm": 0.2}, {"step": 2, "acc_5deg5cm": 0.5}], 0.4)
    {'step': 2, 'acc_5deg5cm': 0.5}
    >>> first_reaching([{"step": 1, "acc_5deg5cm": 0.2}], 0.4) is None
    True
    """
    for row in sorted(curve, key=lambda r: r["step"]):
        if row[key] >= target:
            return dict(row)
    return None
