"""The main comparison at category level (the paper's ShapeNet-C table) and the NOCS
mAP table, on the synthetic benchmark.

``main``: the full method (student trained on PIPS-S points) against students trained
on dense random, near-surface and observed points (NOCS-style correspondence): each a
fresh field trained on its strategy's points for the same steps, the PIPS one on the
sampler of the seed's teacher; per test subset and overall; plus the
classical registration baseline of :mod:`pipspose.experiments.classical` when that
module and Open3D are installed.

``nocs_map``: the full method's estimates scored with the NOCS protocol, both 3D IoU
variants labelled (legacy: the published per-corner bug; corrected: true boxes).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

from pipspose.errors import PipsposeError
from pipspose.evaluation.nocs_map import HEADLINE_KEYS, compute_nocs_map
from pipspose.experiments import paper_numbers as pn
from pipspose.experiments.common import (
    ExperimentContext,
    ExperimentResult,
    VariantResult,
    difference_verdict,
    ensure_data,
    estimate,
    evaluate,
    markdown_table,
    metric_row,
    new_figure,
    run_variants,
    save_figure,
    seed_mean,
    train_variant,
    write_tables,
)
from pipspose.experiments.curves import first_reaching, snapshot_curve, stage_cpu_s
from pipspose.runs.eval_export import nocs_records

__all__ = ["FULL", "MAIN_VARIANTS", "METRICS", "run", "run_nocs_map"]

log = logging.getLogger(__name__)

FULL = "PIPS-S (full method)"
#: ``(row label, run overrides)`` of the in-harness comparison.
MAIN_VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    (FULL, {}),
    ("dense random", {"student_strategy": "dense"}),
    ("near-surface", {"student_strategy": "near_surface"}),
    ("observed points (NOCS-style)", {"student_strategy": "observed"}),
)
#: ``(summary key, header)`` of the ShapeNet-C table.
METRICS: tuple[tuple[str, str], ...] = (
    ("rot_err_mean_deg", "rot mean (°)"),
    ("rot_err_median_deg", "rot median (°)"),
    ("acc_5deg", "5°"),
    ("trans_err_mean_cm", "trans mean (cm)"),
    ("trans_err_median_cm", "trans median (cm)"),
    ("acc_5deg5cm", "5°5cm"),
)
_CLASSICAL = "classical (FPFH + RANSAC + ICP, mean shape)"
TEACHER = "dense-trained teacher (reference)"
ORACLE = "oracle (ground-truth coordinates)"
CENTROID = "centroid (translation only)"


def _classical(ctx: ExperimentContext, data: Path) -> tuple[dict[str, Any] | None, str]:
    """The classical baseline's summary (``evaluate`` format) or None and why not."""
    try:
        from pipspose.experiments.classical import evaluate_classical
    except ImportError as err:
        return None, f"not installed ({err}): pip install open3d"
    try:
        return evaluate_classical(ctx, data), ""
    except ImportError as err:
        return None, f"not installed ({err}): pip install open3d"
    except PipsposeError as err:
        return None, f"not run: {err}"


def _plot(ctx: ExperimentContext, rows: list[dict[str, Any]], splits: list[str]) -> Path:
    fig, axes = new_figure(ncols=2, figsize=(10, 3.6))
    labels = [lab for lab, _ in MAIN_VARIANTS]
    width = 0.8 / len(labels)
    for ax, key, title in ((axes[0], "acc_5deg5cm", "5°5cm"), (axes[1], "acc_5deg", "5°")):
        for i, lab in enumerate(labels):
            ys = [
                next((seed_mean(r, key) for r in rows if r["method"] == lab and r["split"] == s),
                     float("nan"))
                for s in ["all", *splits]
            ]  # fmt: skip
            ax.bar([j + i * width for j in range(len(ys))], ys, width, label=lab)
        ax.set_xticks([j + 0.4 - width / 2 for j in range(len(splits) + 1)])
        ax.set_xticklabels(["all", *[s.replace("test_", "") for s in splits]], rotation=20)
        ax.set_ylabel(f"accuracy {title}")
        ax.set_ylim(0, 1)
    axes[0].legend(fontsize=7)
    return save_figure(ctx, fig, ctx.name)


def _rows_of(label: str, summaries: list[dict[str, Any]]) -> list[VariantResult]:
    """Per seed a VariantResult holding ``summary`` (with its ``per_split``) for a row
    that is not a trained variant (the teacher, the bound rows)."""
    return [
        VariantResult(label, i, Path(), "", 0.0, {"all": s, "per_split": s.get("per_split", {})})
        for i, s in enumerate(summaries)
    ]


def _equal_cpu_and_accuracy(
    ctx: ExperimentContext, data: Path, res: dict[str, list[VariantResult]], cats: list[str]
) -> tuple[list[dict[str, Any]], str]:
    """The table of 5°5cm against student CPU (from the students' snapshots) and a
    verdict part: each student's 5°5cm at the CPU the cheapest finished student used,
    and the CPU it needed to reach the dense-random student's final 5°5cm."""
    curves = {
        lab: [snapshot_curve(ctx, v.run_dir, data, v.student, cats) for v in res[lab]]
        for lab, _ in MAIN_VARIANTS
    }
    if not all(c for cs in curves.values() for c in cs):
        return [], "no snapshots (train with snapshot_every > 0) for the equal-accuracy table"
    dense = "dense random"
    rows = []
    for lab, _ in MAIN_VARIANTS:
        row: dict[str, Any] = {"method": lab}
        reach_cpu, reach_step, at_cpu = [], [], []
        for i, curve in enumerate(curves[lab]):
            budget = min(cs[i][-1]["cpu_s"] for cs in curves.values())  # the cheapest's
            within = [p for p in curve if p["cpu_s"] <= budget * 1.0001]
            at_cpu.append(within[-1]["acc_5deg5cm"] if within else math.nan)
            hit = first_reaching(curve, res[dense][i].summary["all"]["acc_5deg5cm"])
            reach_cpu.append(hit["cpu_s"] / 60 if hit else math.nan)
            reach_step.append(float(hit["step"]) if hit else math.nan)
        for p in curves[lab][0]:
            row[f"step_{p['step']}"] = [
                next((q["acc_5deg5cm"] for q in c if q["step"] == p["step"]), math.nan)
                for c in curves[lab]
            ]
        row.update(
            cpu_min=[c[-1]["cpu_s"] / 60 for c in curves[lab]],
            at_equal_cpu=at_cpu,
            reach_cpu_min=reach_cpu,
            reach_step=reach_step,
            queries=[c[-1]["num_queries"] for c in curves[lab]],
        )
        rows.append(row)
    full, dn = rows[0], next(r for r in rows if r["method"] == dense)
    part = (
        f"at equal student CPU ({seed_mean(dn, 'cpu_min'):.3g} CPU-min per category for "
        f"the dense student) PIPS-S {seed_mean(full, 'at_equal_cpu'):.3g} vs dense "
        f"{seed_mean(dn, 'at_equal_cpu'):.3g} 5°5cm; to reach the dense student's final "
        f"5°5cm PIPS-S {_reach(full['reach_cpu_min'])} (dense {_cpu_min(dn['reach_cpu_min'])}) "
        f"at {seed_mean(full, 'queries'):.3g} query points per object (dense "
        f"{seed_mean(dn, 'queries'):.3g})"
    )
    return rows, part


def _cpu_min(vals: list[float]) -> str:
    """The mean CPU-minutes over the seeds that reach the accuracy ("never": none)."""
    ok = [v for v in vals if not math.isnan(v)]
    if not ok:
        return "never"
    s = f"{sum(ok) / len(ok):.3g}"
    return s if len(ok) == len(vals) else f"{s} ({len(ok)} of {len(vals)} seeds reach it)"


def _reach(vals: list[float]) -> str:
    """``needs X CPU-min``, or that no seed reaches it within its steps."""
    m = _cpu_min(vals)
    return "does not reach it within its steps" if m == "never" else f"needs {m} CPU-min"


def run(ctx: ExperimentContext) -> ExperimentResult:
    """``pipspose experiment main``."""
    data = ensure_data(ctx)
    res = run_variants(ctx, data, MAIN_VARIANTS, bounds=True)
    splits = sorted(res[FULL][0].summary["per_split"])
    cats = sorted(res[FULL][0].summary["per_category"])
    keys = [k for k, _ in METRICS]
    t_eval = [evaluate(ctx, v.run_dir, data, "teacher", bounds=True) for v in res[FULL]]
    bounds = [v.summary["all"]["bounds"] for v in res[FULL]]
    extra = {
        TEACHER: _rows_of(TEACHER, [{**t["all"], "per_split": t["per_split"]} for t in t_eval]),
        ORACLE: _rows_of(ORACLE, [b["oracle"] for b in bounds]),
        CENTROID: _rows_of(CENTROID, [b["centroid"] for b in bounds]),
    }
    labels = [lab for lab, _ in MAIN_VARIANTS]
    for lab in labels:
        for v in res[lab]:
            v.summary["all"]["cpu_min"] = stage_cpu_s(v.run_dir, v.student, cats) / 60
    rows = [
        metric_row(res[lab], [*keys, "coord_rms", "num_queries", "cpu_min"], sp,
                   method=lab, split=sp)
        for sp in ["all", *splits]
        for lab in labels
    ]  # fmt: skip
    rows += [
        metric_row(extra[lab], [*keys, "coord_rms", "num_queries"], sp, method=lab, split=sp)
        for sp in ["all", *splits]
        for lab in extra
    ]
    classical, why = _classical(ctx, data)
    notes = []
    if classical is None:
        rows.append({"method": _CLASSICAL, "split": "all", "rot_err_mean_deg": why})
    else:
        for sp in ["all", *splits]:
            s = classical["all"] if sp == "all" else classical["per_split"].get(sp, {})
            rows.append({"method": _CLASSICAL, "split": sp, **{k: s.get(k) for k in keys}})
    full = rows[0]
    by = {r["method"]: r for r in rows if r["split"] == "all"}
    verdict = "; ".join(
        difference_verdict(full, by[lab], "acc_5deg5cm", f"PIPS-S beats {lab} on 5°5cm")
        for lab in labels[1:]
    )
    beat = seed_mean(full, "trans_err_median_cm") < seed_mean(by[CENTROID], "trans_err_median_cm")
    verdict += (
        f"; PIPS-S translation median {seed_mean(full, 'trans_err_median_cm'):.3g} cm vs the "
        f"centroid's {seed_mean(by[CENTROID], 'trans_err_median_cm'):.3g} cm"
        + ("" if beat else " (BROKEN: no better than the centroid)")
    )
    eq_rows, eq_part = _equal_cpu_and_accuracy(ctx, data, res, cats)
    verdict += "; " + eq_part
    cat_keys = ("acc_5deg5cm", "trans_err_median_cm", "coord_rms")

    def cat_row(label: str, c: str, summaries: list[dict[str, Any]]) -> dict[str, Any]:
        per = [s["per_category"][c] for s in summaries]
        return {"method": label, "category": c,
                **{k: [p.get(k, math.nan) for p in per] for k in cat_keys}}  # fmt: skip

    per_cat = [cat_row(lab, c, [v.summary for v in res[lab]]) for c in cats for lab in labels]
    for c in cats:
        per_cat.append(cat_row(TEACHER, c, t_eval))
        cent = [b["centroid"]["per_category"][c] for b in bounds]
        per_cat.append(
            {
                "method": CENTROID,
                "category": c,
                "trans_err_median_cm": [x["trans_err_median_cm"] for x in cent],
            }
        )
    notes.append(
        "Every student is a fresh field trained on its strategy's query points for the "
        "preset's student steps; the PIPS-S one uses the sampler trained on the seed's "
        "teacher. At test time each student is queried as it was trained (PIPS-S points, "
        "random cube points, or the observed points). 'queries / object' is the test-time "
        "count; 'student CPU' the student stage's process CPU per category."
    )
    notes.append(
        f"Bounds: '{ORACLE}' fits the ground-truth canonical coordinates at the PIPS-S "
        f"student's own fit points through the same fit; '{CENTROID}' takes the observed "
        "points' mean as the translation (no rotation). The teacher row is the "
        "dense-trained field the sampler is distilled from, queried where validation "
        "chose (its estimator.json)."
    )
    notes.append(
        "The paper's other ShapeNet-C rows (published methods, not run here): "
        + "; ".join(
            f"{k}: 5°5cm {v['acc_5deg5cm']:.2f}, rot median {v['rot_err_median_deg']:.2f}°"
            for k, v in pn.SHAPENET_C_OTHERS.rows.items()
        )
    )
    fig = _plot(ctx, rows, splits)
    md = ["## Per category (all test subsets)", "",
          markdown_table(per_cat, [("category", "category"), ("method", "method"),
                                   ("acc_5deg5cm", "5°5cm"),
                                   ("trans_err_median_cm", "trans median (cm)"),
                                   ("coord_rms", "coord_rms")])]  # fmt: skip
    if eq_rows:
        steps = [k for k in eq_rows[0] if k.startswith("step_")]
        md += ["", "## Equal student CPU and equal accuracy (all categories, all subsets)", "",
               "5°5cm of each student's snapshots (full estimator, same test objects), its "
               "CPU, its 5°5cm at the CPU the cheapest student used in all, and the CPU and "
               "steps it needed to first reach the dense-random student's final 5°5cm.", "",
               markdown_table(eq_rows, [("method", "method"),
                                        *[(k, f"5°5cm @ {k[5:]} steps") for k in steps],
                                        ("cpu_min", "student CPU (min / category)"),
                                        ("at_equal_cpu", "5°5cm at equal CPU"),
                                        ("reach_cpu_min", "CPU-min to dense's final 5°5cm"),
                                        ("reach_step", "steps to it"),
                                        ("queries", "queries / object (test)")])]  # fmt: skip
    cols = [("method", "method"), ("split", "split"), *METRICS,
            ("coord_rms", "coord_rms"), ("num_queries", "queries / object"),
            ("cpu_min", "student CPU (min)")]  # fmt: skip
    return write_tables(
        ctx, rows, cols, pn.MAIN_SHAPENET_C,
        title="Main comparison, category level (ShapeNet-C table)", verdict=verdict,
        paper_key=lambda r: r["method"] if r["split"] == "all" else None,
        notes=notes, figures=[fig], extra_md="\n".join(md),
    )  # fmt: skip


def run_nocs_map(ctx: ExperimentContext) -> ExperimentResult:
    """``pipspose experiment nocs_map``."""

    data = ensure_data(ctx, fmt="nocs")
    per_seed: dict[tuple[str, str], dict[str, list[float]]] = {}
    for seed in ctx.seeds:
        run_dir, name, _ = train_variant(ctx, data, seed, FULL)
        recs = nocs_records(estimate(ctx, run_dir, data, name))
        for variant in ("legacy", "corrected"):
            r = compute_nocs_map(recs, iou_variant=variant)
            head = r.headline()
            for cls in [*[c for c in r.classes if c not in r.excluded], "mean"]:
                cell = per_seed.setdefault((variant, cls), {})
                for k in HEADLINE_KEYS:
                    v = head[cls][k]
                    cell.setdefault(k, []).append(float("nan") if v is None else float(v))
    rows = [{"iou": v, "class": c, **vals} for (v, c), vals in per_seed.items()]
    mean_c = next(r for r in rows if r["iou"] == "corrected" and r["class"] == "mean")
    ours = seed_mean(mean_c, "5d5cm")
    paper = pn.NOCS_REAL275.rows["corrected"]["5d5cm"]
    verdict = (
        f"mean 5°5cm AP {ours:.3f} vs the paper's {paper:.2f} on NOCS-REAL275 (real data, "
        f"not the same benchmark): {'at or above' if ours >= paper else 'below'} the paper"
    )
    cols = [("iou", "IoU variant"), ("class", "class"), *[(k, k) for k in HEADLINE_KEYS]]
    notes = [
        "legacy: the published NOCS 3D IoU (per-corner max/min bug included); corrected: "
        "axis-aligned camera-frame boxes (the paper's '*', as in CATRE). Pose APs use the "
        "pairs matched at IoU 0.1, so they can differ slightly between the variants.",
        "Estimates of the full method (PIPS-S student) on every test subset of the "
        "NOCS-format synthetic set; values are fractions in [0, 1].",
    ]
    return write_tables(
        ctx, rows, cols, pn.NOCS_REAL275, title="NOCS mAP on the synthetic NOCS-format set",
        verdict=verdict, paper_key=lambda r: r["iou"] if r["class"] == "mean" else None,
        notes=notes,
    )  # fmt: skip
