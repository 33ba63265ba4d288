"""Robustness in challenging scenarios (the paper's robustness figure, Sec.
"Robustness Evaluation"): the full method against the strongest in-harness baseline on
the four test subsets (holdout pose, novel shape, high occlusion, severe noise).

The paper compares with AG-Pose, a published method we do not run; here the baseline
is the strongest of the main comparison's students (dense random, near-surface,
observed points), chosen by the overall 5°5cm averaged over seeds. The students are
the main comparison's (same work folder, so they are trained once and shared).

``perturbation`` (PIPS-S points perturbed at training and at test) is in
:mod:`pipspose.experiments.perturbation`; :func:`run_perturbation` is its registry
entry point.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from pipspose.experiments.common import (
    ExperimentContext,
    ExperimentResult,
    ensure_data,
    metric_row,
    new_figure,
    run_variants,
    save_figure,
    seed_mean,
    write_tables,
)
from pipspose.experiments.main import FULL, MAIN_VARIANTS
from pipspose.experiments.perturbation import run as run_pert

__all__ = ["SUBSETS", "run", "run_perturbation", "strongest_baseline"]

log = logging.getLogger(__name__)

#: The four challenging subsets, in the figure's order, with their labels.
SUBSETS: tuple[tuple[str, str], ...] = (
    ("test_holdout_pose", "holdout pose"),
    ("test_novel_shape", "novel shape"),
    ("test_occlusion", "high occlusion"),
    ("test_noise", "severe noise"),
)
METRICS: tuple[tuple[str, str], ...] = (
    ("rot_err_median_deg", "rot median (°)"),
    ("trans_err_median_cm", "trans median (cm)"),
    ("acc_5deg", "5°"),
    ("acc_5deg5cm", "5°5cm"),
)


def strongest_baseline(rows_all: dict[str, dict[str, Any]], key: str = "acc_5deg5cm") -> str:
    """The baseline label with the highest seed-mean ``key`` (NaN counts as lowest).

    >>> strongest_baseline({"a": {"acc_5deg5cm": [0.1, 0.3]}, "b": {"acc_5deg5cm": [0.25]}})
    'b'
    """

    def score(label: str) -> float:
        v = seed_mean(rows_all[label], key)
        return -math.inf if math.isnan(v) else v

    return max(rows_all, key=score)


def _plot(ctx: ExperimentContext, rows: list[dict[str, Any]], labels: list[str]) -> Any:
    fig, axes = new_figure(ncols=2, figsize=(10, 3.6))
    names = [n for _, n in SUBSETS]
    width = 0.38
    for ax, key, title, ylim in (
        (axes[0], "acc_5deg5cm", "5°5cm accuracy", (0, 1)),
        (axes[1], "rot_err_median_deg", "median rotation error (°)", None),
    ):
        for i, lab in enumerate(labels):
            ys, es = [], []
            for sp, _ in SUBSETS:
                r = next((x for x in rows if x["method"] == lab and x["split"] == sp), None)
                vals = [v for v in (r or {}).get(key, []) if not math.isnan(v)]
                ys.append(sum(vals) / len(vals) if vals else float("nan"))
                es.append(
                    (sum((v - ys[-1]) ** 2 for v in vals) / (len(vals) - 1)) ** 0.5
                    if len(vals) > 1
                    else 0.0
                )
            ax.bar([j + i * width for j in range(len(ys))], ys, width, yerr=es, label=lab)
        ax.set_xticks([j + width / 2 for j in range(len(names))])
        ax.set_xticklabels(names, rotation=15)
        ax.set_ylabel(title)
        if ylim:
            ax.set_ylim(*ylim)
    axes[0].legend(fontsize=8)
    return save_figure(ctx, fig, ctx.name)


def run(ctx: ExperimentContext) -> ExperimentResult:
    """``pipspose experiment robustness``."""

    data = ensure_data(ctx)
    res = run_variants(ctx, data, MAIN_VARIANTS)
    keys = [k for k, _ in METRICS]
    overall = {lab: metric_row(res[lab], ["acc_5deg5cm"], "all") for lab, _ in MAIN_VARIANTS}
    base = strongest_baseline({k: v for k, v in overall.items() if k != FULL})
    labels = [FULL, base]
    rows = [
        metric_row(res[lab], keys, sp, method=lab, split=sp) for sp, _ in SUBSETS for lab in labels
    ]
    wins, total, parts = 0, 0, []
    for sp, name in SUBSETS:
        ours = next(r for r in rows if r["method"] == FULL and r["split"] == sp)
        theirs = next(r for r in rows if r["method"] == base and r["split"] == sp)
        a, b = seed_mean(ours, "acc_5deg5cm"), seed_mean(theirs, "acc_5deg5cm")
        if math.isnan(a) or math.isnan(b):
            parts.append(f"{name}: no numbers")
            continue
        total += 1
        wins += a > b
        parts.append(f"{name} {a:.2f} vs {b:.2f}")
    claim = "the full method is more robust than the strongest baseline on every subset"
    word = "reproduces" if total == len(SUBSETS) and wins == total else (
        f"does not reproduce at this scale ({wins} of {total} subsets won)")  # fmt: skip
    if total and all(seed_mean(r, "acc_5deg5cm") == 0 for r in rows):
        word = "inconclusive (5°5cm is 0 for both everywhere: the models are not trained enough)"
    verdict = f"{claim} (5°5cm, full vs {base}: {'; '.join(parts)}): {word}"
    notes = [
        f"Strongest baseline by overall 5°5cm: {base} ("
        + ", ".join(f"{k}: {seed_mean(v, 'acc_5deg5cm'):.3f}" for k, v in overall.items())
        + ").",
        "The paper's figure compares with AG-Pose (not run here) and gives no numbers, "
        "only bars; its claim is that the method is better on all four subsets.",
    ]
    fig = _plot(ctx, rows, labels)
    cols = [("method", "method"), ("split", "subset"), *METRICS]
    return write_tables(
        ctx, rows, cols, None, title="Robustness on the four challenging subsets",
        verdict=verdict, notes=notes, figures=[fig],
    )  # fmt: skip


def run_perturbation(ctx: ExperimentContext) -> ExperimentResult:
    """``pipspose experiment perturbation`` (see :mod:`pipspose.experiments.perturbation`)."""

    return run_pert(ctx)
