"""Cross-task generality of PIPS (paper Sec. "Cross-task Generality", Fig. generality).

(a) **Shape reconstruction.** Two fields with the SDF head (:mod:`pipspose.training.
sdf_stage`) learn the signed distance from single-view depth: one on random (dense)
query points, one on the PIPS-C points of the sampler trained on *pose* (the seed's
base run, shared with the other experiments). Reported: the training curves (SDF error
on a fixed uniform query set vs step), Marching-Cubes reconstructions of unseen test
objects (``test_holdout_pose``, queried on a grid in the camera frame around the
observation, so no pose is needed; SDF invariant) rendered to PNG, and their Chamfer
distance to the true mesh (mm, symmetric mean of nearest-neighbour distances).

(b) **Sampler reuse at instance level.** On the derived instance-level BOP set of
:mod:`pipspose.experiments.instance`, a per-object student trained on the PIPS-S points
of the *category* sampler (``PIPS_CAT``, reused as is, also at test time) against the
instance experiment's student with its own sampler (``PIPS_INS``), BOP19 AR.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipspose.data.sdf import (
    chamfer_distance,
    marching_cubes_mesh,
    mesh_for_nocs_source,
    sample_surface,
)
from pipspose.errors import DegenerateInputError
from pipspose.experiments.common import (
    ExperimentContext,
    ExperimentResult,
    base_config,
    ensure_data,
    link_tree,
    mean_std,
    new_figure,
    save_figure,
    train_variant,
    write_tables,
)
from pipspose.experiments.instance import default_objects, instance_dataset, score_run
from pipspose.runs.evaluate import synth_samples
from pipspose.runs.sdf import train_sdf_fields
from pipspose.runs.train import run_training
from pipspose.training.stages import load_field

__all__ = ["MC_RES", "read_curve", "reconstruct", "run"]

log = logging.getLogger(__name__)

#: Marching-cubes grid per side (camera frame, cube of side 2 x category diagonal).
MC_RES = 32
#: Points of the training curve (evaluations per run, plus the last step).
CURVE_POINTS = 10
#: Test objects reconstructed per category.
N_RECON = 3
SDF_STRATEGIES = ("dense", "pips_c")


def read_curve(log_csv: Path, name: str = "eval_sdf_l1") -> tuple[list[int], list[float]]:
    """``(steps, values)`` of one logged scalar of a stage's ``log.csv``."""
    steps, vals = [], []
    with Path(log_csv).open(newline="") as f:
        for row in csv.DictReader(f):
            if row.get("name") == name:
                steps.append(int(row["step"]))
                vals.append(float(row["value"]))
    return steps, vals


@torch.no_grad()
def reconstruct(
    field: Any, points: np.ndarray, diagonal: float, res: int = MC_RES, level: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes mesh (camera frame, metres) of the field's SDF for one observed
    cloud ``points (N, 3)``: the SDF queried on a ``res^3`` grid of the cube of side
    ``2 x diagonal`` centred at the cloud mean, iso-surface at ``level`` (canonical
    units; default half a grid step, ``1 / (res - 1)``, so parts thinner than the grid
    step, like a laptop lid, still cross the level; the same for every method)."""

    c = points.mean(0)
    x = np.linspace(-diagonal, diagonal, res)
    grid = np.stack(np.meshgrid(x, x, x, indexing="ij"), -1).reshape(-1, 3) + c
    dtype = next(field.parameters()).dtype
    dev = next(field.parameters()).device
    P = torch.as_tensor(points[None], dtype=dtype, device=dev)
    vals = []
    for a in range(0, len(grid), 4096):
        q = torch.as_tensor(grid[None, a : a + 4096], dtype=dtype, device=dev)
        vals.append(field(P, q).sdf[0].cpu().numpy())
    vol = np.concatenate(vals).reshape(res, res, res)
    lev = 1.0 / (res - 1) if level is None else float(level)
    return marching_cubes_mesh(vol, c - diagonal, 2 * diagonal / (res - 1), lev)


def _recon_eval(ctx: ExperimentContext, data: Path, cat: str, folders: dict[str, Path],
                diagonal: float, n_points: int) -> dict[str, Any]:  # fmt: skip
    """Chamfer (mm) of each strategy's reconstructions of the first test objects."""

    samples = [s for _, s in synth_samples(data, ["test_holdout_pose"], n_points)
               if s.category == cat][:N_RECON]  # fmt: skip
    fields = {k: load_field(f / "checkpoint.pt", ctx.device) for k, f in folders.items()}
    out: dict[str, Any] = {k: {"chamfer_mm": [], "fails": 0, "meshes": []} for k in folders}
    out["gt"] = []
    for s in samples:
        v, f = mesh_for_nocs_source(data, s.source)
        v_cam = s.scale * v @ s.R.T + s.t
        gt_pts = sample_surface(v_cam, f, 2000)
        out["gt"].append((v_cam, f, s.points))
        for k, fld in fields.items():
            try:
                mv, mf = reconstruct(fld, s.points.astype(np.float64), diagonal)
                out[k]["chamfer_mm"].append(
                    1000 * chamfer_distance(sample_surface(mv, mf, 2000), gt_pts)
                )
                out[k]["meshes"].append((mv, mf))
            except DegenerateInputError as err:
                log.warning("%s %s: no surface reconstructed (%s)", k, s.source, err)
                out[k]["fails"] += 1
                out[k]["meshes"].append(None)
    return out


def _render(ctx: ExperimentContext, recon: dict[str, Any], cat: str) -> Path:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    n = len(recon["gt"])
    fig = new_figure(nrows=max(n, 1), ncols=3, figsize=(9, 3 * max(n, 1)),
                     subplot_kw={"projection": "3d"}, squeeze=False)  # fmt: skip
    fig, axes = fig
    for i, (v, f, obs) in enumerate(recon["gt"]):
        for j, (title, mesh) in enumerate((("true mesh", (v, f)),
                                           ("dense (random)", recon["dense"]["meshes"][i]),
                                           ("PIPS-C", recon["pips_c"]["meshes"][i]))):  # fmt: skip
            ax = axes[i][j]
            if mesh is not None:
                mv, mf = mesh
                ax.add_collection3d(Poly3DCollection(mv[mf], alpha=0.6, facecolor="tab:blue",
                                                     edgecolor="none"))  # fmt: skip
            ax.scatter(*obs.T, s=1, c="k")
            lo, hi = v.min(0) - 0.05, v.max(0) + 0.05
            ax.set_xlim(lo[0], hi[0]), ax.set_ylim(lo[1], hi[1]), ax.set_zlim(lo[2], hi[2])
            ax.set_title(title if mesh is not None else f"{title}: no surface", fontsize=9)
            ax.set_axis_off()
    return save_figure(ctx, fig, f"{ctx.name}_recon_{cat}")


def _plot_curves(
    ctx: ExperimentContext, curves: dict[str, list[tuple[list[int], list[float]]]]
) -> Path:
    fig, axes = new_figure(ncols=2, figsize=(10, 3.6))
    for ax, key, title in ((axes[0], "eval_sdf_l1", "clamped L1 SDF error, uniform queries"),
                           (axes[1], "eval_sdf_l1_near", "SDF error, |SDF| < 0.05")):  # fmt: skip
        for strategy, label in (("dense", "random (dense)"), ("pips_c", "PIPS-C")):
            runs = curves.get(f"{strategy}:{key}", [])
            if not runs:
                continue
            steps = runs[0][0]
            vals = np.array([r[1] for r in runs if len(r[1]) == len(steps)])
            ax.plot(steps, vals.mean(0), label=label)
            if len(vals) > 1:
                ax.fill_between(steps, vals.min(0), vals.max(0), alpha=0.2)
        ax.set_xlabel("training step")
        ax.set_ylabel("mean SDF error (canonical units)")
        ax.set_title(title, fontsize=10)
        ax.legend()
    return save_figure(ctx, fig, f"{ctx.name}_curves")


def _sampler_reuse(ctx: ExperimentContext, seed: int) -> dict[str, float]:
    """AR of PIPS_INS and PIPS_CAT (module docstring, part b)."""

    data = instance_dataset(ctx, 0)
    objs = default_objects(ctx, data)
    ins_dir, ins_name, _ = train_variant(ctx, data, seed, "instance", fmt="bop",
                                         categories=tuple(objs))  # fmt: skip
    info = json.loads((data / "synth_info.json").read_text())
    cat_of = {f"obj_{int(i['obj_id']):06d}": i["category"] for i in info["instances"]}
    nocs = ensure_data(ctx)  # every seed's base run is trained on the data of seed 0
    cat_cfg = base_config(ctx, nocs, seed).replace(
        categories=tuple(sorted({cat_of[o] for o in objs}))
    )
    base_dir = ctx.work_dir / "runs" / f"s{seed}"
    run_training(cat_cfg, "teacher", base_dir, ctx.device, ctx.progress)
    run_training(cat_cfg, "sampler", base_dir, ctx.device, ctx.progress)
    cat_dir = ctx.work_dir / "runs" / f"s{seed}-instance_catsampler"
    for o in objs:
        # the category sampler as this object's sampler (the pseudo-GT file is only the
        # student stage's proof that a sampler was trained; it is not read)
        for n in ("sampler", "pseudo_gt.pt"):
            (cat_dir / o).mkdir(parents=True, exist_ok=True)
            link_tree(base_dir / cat_of[o] / n, cat_dir / o / n)
    cfg = base_config(ctx, data, seed, fmt="bop").replace(categories=tuple(objs))
    run_training(cfg, "student", cat_dir, ctx.device, ctx.progress)
    return {"ins": float(score_run(ctx, ins_dir, data, ins_name)["AR"]),
            "cat": float(score_run(ctx, cat_dir, data, "student")["AR"])}  # fmt: skip


def run(ctx: ExperimentContext) -> ExperimentResult:
    """``pipspose experiment crosstask``."""

    data = ensure_data(ctx)
    rec: dict[str, dict[str, list[float]]] = {s: {} for s in SDF_STRATEGIES}
    curves: dict[str, list[tuple[list[int], list[float]]]] = {}
    figures = []
    for seed in ctx.seeds:
        cfg = base_config(ctx, data, seed)
        run_dir = ctx.work_dir / "runs" / f"s{seed}"
        run_training(cfg, "teacher", run_dir, ctx.device, ctx.progress)
        run_training(cfg, "sampler", run_dir, ctx.device, ctx.progress)
        for cat in cfg.categories:
            trained = train_sdf_fields(
                cfg, run_dir, cat, SDF_STRATEGIES, ctx.device, ctx.progress, CURVE_POINTS
            )
            diag = trained["dense"]["diagonal"]
            recon = _recon_eval(ctx, data, cat, {k: v["folder"] for k, v in trained.items()},
                                diag, cfg.n_points)  # fmt: skip
            if seed == ctx.seeds[0]:
                figures.append(_render(ctx, recon, cat))
            for s in SDF_STRATEGIES:
                d = rec[s]
                for key in ("eval_sdf_l1", "eval_sdf_l1_near"):
                    st, vals = read_curve(trained[s]["folder"] / "log.csv", key)
                    curves.setdefault(f"{s}:{key}", []).append((st, vals))
                    d.setdefault(f"final_{key}", []).append(vals[-1] if vals else math.nan)
                    d.setdefault(f"auc_{key}", []).append(
                        float(np.mean(vals)) if vals else math.nan
                    )
                d.setdefault("chamfer_mm", []).append(mean_std(recon[s]["chamfer_mm"])[0])
                d.setdefault("mc_fails", []).append(float(recon[s]["fails"]))
                d.setdefault("queries", []).append(trained[s]["queries"])
                d.setdefault("wall_s", []).append(trained[s]["wall_s"])
    figures.insert(0, _plot_curves(ctx, curves))
    rows: list[dict[str, Any]] = [
        {"part": "(a) SDF", "method": {"dense": "random (dense)", "pips_c": "PIPS-C (pose sampler)"}[s],
         **rec[s]} for s in SDF_STRATEGIES
    ]  # fmt: skip
    a_dense, a_pips = (mean_std(rec[s]["auc_eval_sdf_l1"])[0] for s in SDF_STRATEGIES)
    c_dense, c_pips = (mean_std(rec[s]["chamfer_mm"])[0] for s in SDF_STRATEGIES)
    faster = a_pips < a_dense
    closer = c_pips <= c_dense
    word = ("reproduces" if faster and closer else
            "mixed (curve and Chamfer disagree)" if faster or closer else
            "does not reproduce at this scale")  # fmt: skip
    parts = [
        f"(a) PIPS-C points give a faster SDF error drop and a better shape (mean error over "
        f"the curve {a_pips:.4f} vs random {a_dense:.4f}; Chamfer {c_pips:.1f} vs "
        f"{c_dense:.1f} mm): {word}"
    ]
    n_pc = mean_std(rec["pips_c"]["queries"])[0]
    if n_pc < 10:
        parts.append(
            f"note: the pose sampler found almost no PIPS-C voxels ({n_pc:.1f} points per "
            "object, the fallback), so (a) compares random points with a handful of points"
        )
    notes = [
        "SDF ground truth: the exact SDF of the instance mesh at every step's query "
        "points (canonical units); loss: DeepSDF's clamped L1 (delta 0.1); both fields "
        "have the same size, steps and batch.",
        f"Reconstruction: SDF on a {MC_RES}^3 grid of the sampling cube around each test "
        f"observation (camera frame), marching cubes at half a grid step "
        f"(1/{MC_RES - 1} canonical, so thin lids are not lost), Chamfer to the true mesh "
        "(2000 surface samples each).",
    ]
    try:
        reuse = [_sampler_reuse(ctx, seed) for seed in ctx.seeds]
        ins, cat_ar = [r["ins"] for r in reuse], [r["cat"] for r in reuse]
        rows.append({"part": "(b) instance", "method": "PIPS_INS (own sampler)", "AR": ins})
        rows.append({"part": "(b) instance", "method": "PIPS_CAT (category sampler)", "AR": cat_ar})
        diff = mean_std(cat_ar)[0] - mean_std(ins)[0]
        parts.append(f"(b) the category sampler reused at instance level is comparable "
                     f"(AR {mean_std(cat_ar)[0]:.3f} vs {mean_std(ins)[0]:.3f}, {diff:+.3f}; "
                     f"comparable = within 0.05): "
                     + ("inconclusive (both AR ~ 0: the students are not trained enough)"
                        if max(mean_std(cat_ar)[0], mean_std(ins)[0]) <= 0.01 else
                        "reproduces" if abs(diff) <= 0.05 else
                        "does not reproduce at this scale"))  # fmt: skip
    except Exception as err:  # noqa: BLE001 - part (b) is reported, not fatal
        log.warning("crosstask (b) failed: %s", err)
        notes.append(f"(b) not run: {type(err).__name__}: {err}")
    cols = [("part", "part"), ("method", "method"), ("queries", "queries / object"),
            ("final_eval_sdf_l1", "final SDF err (clamped L1)"), ("final_eval_sdf_l1_near", "final SDF err (near)"),
            ("auc_eval_sdf_l1", "mean clamped SDF err over training"), ("chamfer_mm", "Chamfer (mm)"),
            ("mc_fails", "no surface"), ("wall_s", "train (s)"), ("AR", "AR (b)")]  # fmt: skip
    notes.append("The paper gives curves and renders only (Fig. generality), no numbers.")
    return write_tables(ctx, rows, cols, None, title="Cross-task generality of PIPS",
                        verdict="; ".join(parts), notes=notes, figures=figures)  # fmt: skip
