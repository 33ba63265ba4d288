"""Efficiency: the paper's statistics figure (query points, training time and accuracy
of students trained on random, PIPS-C and PIPS-S points).

The number of query points is what the student is trained on per object: the preset's
``student_queries`` for random sampling, the mean size of the cached ``P_C`` / ``P_S``
sets for PIPS (``RUN/train_summary.json``). Training time is the student stage's
recorded wall time; the PIPS rows also list the one-off cost they depend on (teacher,
pseudo ground truth and sampler), which random sampling does not need.
"""

from __future__ import annotations

from typing import Any

from pipspose.experiments.common import (
    ExperimentContext,
    ExperimentResult,
    base_config,
    difference_verdict,
    ensure_data,
    mean_std,
    metric_row,
    new_figure,
    run_variants,
    save_figure,
    seed_mean,
    train_stats,
    write_tables,
)

__all__ = ["EFFICIENCY_VARIANTS", "run"]

#: ``(row label, run overrides)``.
EFFICIENCY_VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("random", {"student_strategy": "dense"}),
    ("PIPS-C", {"student_strategy": "pips_c"}),
    ("PIPS-S", {}),
)
_STRATEGY = {"random": "dense", "PIPS-C": "pips_c", "PIPS-S": "pips_s"}
_COLS = (
    ("method", "sampling"),
    ("points", "query points / object (train)"),
    ("train_s", "student train (s)"),
    ("s_per_step", "s / student step"),
    ("overhead_s", "teacher + pseudo-GT + sampler (s)"),
    ("rot_err_median_deg", "rot median (°)"),
    ("acc_5deg", "5°"),
    ("acc_5deg5cm", "5°5cm"),
)


def _plot(ctx: ExperimentContext, rows: list[dict[str, Any]]) -> Any:
    fig, axes = new_figure(ncols=3, figsize=(11, 3.2))
    names = [r["method"] for r in rows]
    for ax, key, title in zip(
        axes,
        ("points", "train_s", "acc_5deg5cm"),
        ("query points / object", "student training time (s)", "5°5cm"),
    ):
        m = [mean_std(r[key])[0] for r in rows]
        s = [mean_std(r[key])[1] for r in rows]
        ax.bar(names, m, yerr=s, color=["#999999", "#4c72b0", "#dd8452"][: len(rows)])
        ax.set_title(title)
    return save_figure(ctx, fig, ctx.name)


def run(ctx: ExperimentContext) -> ExperimentResult:
    """``pipspose experiment efficiency``."""
    data = ensure_data(ctx)
    res = run_variants(ctx, data, EFFICIENCY_VARIANTS)
    rows = []
    missing: list[int] = []
    for lab, _ in EFFICIENCY_VARIANTS:
        row = metric_row(res[lab], ["rot_err_median_deg", "acc_5deg", "acc_5deg5cm"], "all",
                         method=lab)  # fmt: skip
        pts, overhead, per_step = [], [], []
        unrecorded: list[int] = []
        for v in res[lab]:
            cfg = base_config(ctx, data, v.seed)
            st = train_stats(v.run_dir)
            walls = st["wall_s"]
            if lab == "random":
                pts.append(float(cfg.student_queries))
                overhead.append(0.0)
            else:
                pts.append(st["points_per_object"].get(_STRATEGY[lab], float("nan")))
                if {"teacher", "sampler"} <= st["trained"]:
                    overhead.append(
                        sum(walls.get(k, 0.0) for k in ("teacher", "pseudo_gt", "sampler"))
                    )
                else:  # trained by a call that was stopped before it wrote its record
                    overhead.append(float("nan"))
                    unrecorded.append(v.seed)
            per_step.append(v.train_wall_s / max(cfg.student.max_steps, 1))
        row.update(points=pts, train_s=[v.train_wall_s for v in res[lab]], s_per_step=per_step,
                   overhead_s=overhead)  # fmt: skip
        rows.append(row)
        if unrecorded and not missing:
            missing = unrecorded
    rnd, pipss = rows[0], rows[-1]
    fewer = seed_mean(rnd, "points") / max(seed_mean(pipss, "points"), 1e-9)
    time_ratio = seed_mean(pipss, "train_s") / max(seed_mean(rnd, "train_s"), 1e-9)
    acc = difference_verdict(pipss, rnd, "acc_5deg5cm", "PIPS-S vs random on 5°5cm")
    ok = fewer > 1 and time_ratio < 1 and acc.endswith(": reproduces")
    verdict = (
        f"PIPS-S trains on {fewer:.3g}x fewer points per object than random; its student's "
        f"training takes {time_ratio:.3g}x the random student's time; {acc}; the paper's "
        f"claim (fewer points, less time, better accuracy): "
        f"{'reproduces' if ok else 'does not fully reproduce at this scale'}"
    )
    notes = [
        "'random' is the dense-random student (uniform in the grid cube, the preset's "
        "student_queries per object); it needs no teacher or sampler, so its one-off cost "
        "is 0. Every student runs the preset's student steps; 's / student step' is its "
        "recorded time divided by those steps.",
        "The paper's statistics figure (fig:statistics, NOCS-REAL275) gives no numbers in "
        "the source, so there is no side-by-side column.",
    ]
    if missing:
        notes.append(
            "The teacher + pseudo-GT + sampler cost is the mean over the seeds whose run "
            f"folder records the teacher's and sampler's training; seed(s) {missing} do not "
            "(trained by a call stopped before it wrote train_summary.json)."
        )
    fig = _plot(ctx, rows)
    return write_tables(
        ctx, rows, _COLS, None, title="Efficiency: query points, training time, accuracy",
        verdict=verdict, notes=notes, figures=[fig],
    )  # fmt: skip
