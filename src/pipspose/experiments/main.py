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
from pathlib import Path
from typing import Any

from pipspose.errors import PipsposeError
from pipspose.evaluation.nocs_map import HEADLINE_KEYS, compute_nocs_map
from pipspose.experiments import paper_numbers as pn
from pipspose.experiments.common import (
    ExperimentContext,
    ExperimentResult,
    difference_verdict,
    ensure_data,
    estimate,
    metric_row,
    new_figure,
    run_variants,
    save_figure,
    seed_mean,
    train_variant,
    write_tables,
)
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


def run(ctx: ExperimentContext) -> ExperimentResult:
    """``pipspose experiment main``."""
    data = ensure_data(ctx)
    res = run_variants(ctx, data, MAIN_VARIANTS)
    splits = sorted(res[FULL][0].summary["per_split"])
    keys = [k for k, _ in METRICS]
    rows = [
        metric_row(res[lab], keys, sp, method=lab, split=sp)
        for sp in ["all", *splits]
        for lab, _ in MAIN_VARIANTS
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
        for lab, _ in MAIN_VARIANTS[1:]
    )
    notes.append(
        "Every student is a fresh field trained on its strategy's query points for the "
        "preset's student steps; the PIPS-S one uses the sampler trained on the seed's "
        "teacher. At test time each student is queried as it was trained (PIPS-S points, "
        "random cube points, or the observed points)."
    )
    notes.append(
        "The paper's other ShapeNet-C rows (published methods, not run here): "
        + "; ".join(
            f"{k}: 5°5cm {v['acc_5deg5cm']:.2f}, rot median {v['rot_err_median_deg']:.2f}°"
            for k, v in pn.SHAPENET_C_OTHERS.rows.items()
        )
    )
    fig = _plot(ctx, rows, splits)
    cols = [("method", "method"), ("split", "split"), *METRICS]
    return write_tables(
        ctx, rows, cols, pn.MAIN_SHAPENET_C,
        title="Main comparison, category level (ShapeNet-C table)", verdict=verdict,
        paper_key=lambda r: r["method"] if r["split"] == "all" else None,
        notes=notes, figures=[fig],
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
