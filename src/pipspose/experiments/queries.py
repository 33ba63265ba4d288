"""Cross-evaluation: every field of the main comparison queried at every test-time
point set (not a table of the paper; a diagnosis of it).

Between two rows of ``main`` two things change at once: the points a field was
*trained* on, and the points it is *queried* at when a pose is estimated (the PIPS-S
student queries the sampler's ``P_S``, the dense-random one 1024 uniform cube points,
the near-surface and observed ones the observed points). The paper's claim is about the
first, the positive incentive of the PIPS-S points for learning the field (its Sec.
"PIPS", Eq. (pips-s)). Here each trained field of ``main`` (its students are reused,
or trained when missing) is evaluated with :attr:`EstimatorConfig.queries` set to each
of :data:`QUERIES`, which separates the two:

- *training*: the PIPS-S field against the dense-random field, both queried at ``P_S``;
- *test time*: the dense-random field queried at ``P_S`` against its own dense points.
"""

from __future__ import annotations

from typing import Any

from pipspose.experiments.common import (
    ExperimentContext,
    ExperimentResult,
    VariantResult,
    difference_verdict,
    ensure_data,
    evaluate,
    metric_row,
    new_figure,
    run_variants,
    save_figure,
    seed_mean,
    write_tables,
)
from pipspose.experiments.main import FULL, MAIN_VARIANTS
from pipspose.pose.queries import default_queries

__all__ = ["OWN_QUERIES", "QUERIES", "run"]

#: Test-time query sets of every field (:attr:`EstimatorConfig.queries` values).
QUERIES = ("pips", "dense", "observed")
#: The query set each main row uses (what :meth:`PoseEstimator.from_run` picks).
OWN_QUERIES = {
    lab: default_queries(str(ov.get("student_strategy", "pips_s"))) for lab, ov in MAIN_VARIANTS
}
DENSE = "dense random"
_KEYS = ("rot_err_median_deg", "trans_err_median_cm", "acc_5deg", "acc_5deg5cm", "num_queries")
_COLS = (
    ("method", "field (trained on)"),
    ("queries", "queried at (test)"),
    ("own", "own queries"),
    ("rot_err_median_deg", "rot median (°)"),
    ("trans_err_median_cm", "trans median (cm)"),
    ("acc_5deg", "5°"),
    ("acc_5deg5cm", "5°5cm"),
    ("num_queries", "fit points / object"),
    ("fallback", "fallback (fraction of objects)"),
)
#: ``PoseEstimate.query_source`` of an object estimated at each query set as asked.
_SOURCE = {"pips": "pips_s", "dense": "dense", "observed": "observed"}


def _fallback(v: VariantResult, queries: str) -> float:
    """Fraction of the objects not estimated from the query set asked for (``pips``:
    fewer than 3 ``P_S`` points, so ``P_C`` or the observed points); failed ones excluded."""
    counts = v.summary["all"].get("query_source") or {}
    done = sum(n for k, n in counts.items() if k != "none")
    return float("nan") if done == 0 else 1.0 - counts.get(_SOURCE[queries], 0) / done


def _cross(ctx: ExperimentContext, data: Any, v: VariantResult, queries: str) -> VariantResult:
    """``v`` evaluated with its field queried at ``queries`` (its own summary when that is
    the field's own query set: the estimator is deterministic)."""
    if queries == OWN_QUERIES[v.label]:
        return v
    summ = evaluate(ctx, v.run_dir, data, v.student, overrides={"queries": queries})
    return VariantResult(v.label, v.seed, v.run_dir, v.student, v.train_wall_s, summ)


def _rot_verdict(ours: dict[str, Any], other: dict[str, Any], claim: str) -> str:
    """:func:`difference_verdict` on the rotation median (lower is better, degrees)."""
    return difference_verdict(
        ours, other, "rot_err_median_deg", claim, higher_better=False, scale=1.0, unit="deg"
    )


def _plot(ctx: ExperimentContext, rows: list[dict[str, Any]]) -> Any:
    fig, axes = new_figure(ncols=2, figsize=(11, 3.4))
    fields = [lab for lab, _ in MAIN_VARIANTS]
    width = 0.8 / len(QUERIES)
    for ax, key, title in ((axes[0], "rot_err_median_deg", "rotation median (°)"),
                           (axes[1], "acc_5deg5cm", "5°5cm")):  # fmt: skip
        for i, q in enumerate(QUERIES):
            ys = [seed_mean(next(r for r in rows if r["method"] == f and r["queries"] == q), key)
                  for f in fields]  # fmt: skip
            ax.bar([j + i * width for j in range(len(fields))], ys, width, label=f"queried at {q}")
        ax.set_xticks([j + 0.4 - width / 2 for j in range(len(fields))])
        ax.set_xticklabels([f.split(" (")[0] for f in fields], rotation=15)
        ax.set_ylabel(title)
        ax.set_xlabel("field trained on")
    axes[1].legend(fontsize=7)
    return save_figure(ctx, fig, ctx.name)


def run(ctx: ExperimentContext) -> ExperimentResult:
    """``pipspose experiment queries``."""
    data = ensure_data(ctx)
    res = run_variants(ctx, data, MAIN_VARIANTS)
    rows = []
    for lab, _ in MAIN_VARIANTS:
        for q in QUERIES:
            vs = [_cross(ctx, data, v, q) for v in res[lab]]
            own = "yes" if q == OWN_QUERIES[lab] else ""
            row = metric_row(vs, _KEYS, "all", method=lab, queries=q, own=own)
            rows.append({**row, "fallback": [_fallback(v, q) for v in vs]})
    at = {(r["method"], r["queries"]): r for r in rows}
    train_rot = _rot_verdict(
        at[FULL, "pips"], at[DENSE, "pips"], "training: the field trained on PIPS-S "
        "points has a lower rotation median than the dense-random field, both queried at P_S",
    )  # fmt: skip
    train_acc = difference_verdict(
        at[FULL, "pips"], at[DENSE, "pips"], "acc_5deg5cm",
        "training: the PIPS-S field beats the dense-random field on 5°5cm, both queried at P_S",
    )  # fmt: skip
    test_rot = _rot_verdict(
        at[DENSE, "pips"], at[DENSE, "dense"], "test time: P_S queries give the "
        "dense-random field a lower rotation median than its own dense queries",
    )  # fmt: skip
    test_full = _rot_verdict(
        at[FULL, "pips"], at[FULL, "dense"], "test time: the PIPS-S field queried at "
        "P_S has a lower rotation median than queried at dense points",
    )  # fmt: skip
    notes = [
        train_acc,
        test_full,
        "Every field is the main comparison's student of the same seed (same training run, "
        "same evaluation); 'own queries' marks the row that is the main table's. 'pips' "
        "queries the seed's sampler (P_S, the expected-size gate) on the test object, "
        "'dense' 1024 uniform points of the grid cube, 'observed' the N observed points.",
        "Fit points: the mean number of points the similarity fit gets per object; "
        "fallback: the fraction of objects estimated from another set than asked (with "
        "fewer than 3 P_S points the estimator falls back to P_C, then the observed points).",
    ]
    fig = _plot(ctx, rows)
    return write_tables(
        ctx, rows, _COLS, None,
        title="Cross-evaluation: training points vs test-time query points",
        verdict=f"{train_rot}; {test_rot}", notes=notes, figures=[fig],
    )  # fmt: skip
