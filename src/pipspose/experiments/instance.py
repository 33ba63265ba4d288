"""Instance level on the BOP-format synthetic set (the paper's LM-O table): one network
per object, BOP19 AR (VSD, MSSD, MSPD) and time per image, against the classical
FPFH + RANSAC + ICP registration of the true CAD model.

**Data.** The synthetic BOP set draws its test subsets from other instances than its
training split (the category-level design: unseen shapes), so no test image shows a
training object. This experiment therefore derives an instance-level set from the
BOP *training* split (``work/data/bop_instance_s<seed>``, hard links): per object, every
5th image showing it (as the first annotated object) becomes ``test/`` with a
``test_targets_bop19.json`` (instances at least 10 % visible), the others ``train/``.
Test poses are thus unseen views of the training objects (like LM-O's held-out frames).

**Objects.** ``--category obj_<id>`` (repeatable); default: per category of the run
preset, the object with the most training images.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shutil
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from pipspose.data import bop_io
from pipspose.data.bop import BopDataset
from pipspose.data.sdf import sample_surface
from pipspose.errors import DataFormatError
from pipspose.evaluation.bop_ar import evaluate_bop19
from pipspose.evaluation.bop_results import average_time_per_image, read_bop_results
from pipspose.experiments.classical import ClassicalConfig, estimate_classical
from pipspose.experiments.common import (
    ExperimentContext,
    ExperimentResult,
    PaperTable,
    base_config,
    ensure_data,
    train_variant,
    write_tables,
)
from pipspose.runs.eval_export import bop_estimates, predict_bop
from pipspose.utils.atomic import atomic_write_json, atomic_write_text

__all__ = ["PAPER_LMO", "default_objects", "instance_dataset", "run", "score_run"]

log = logging.getLogger(__name__)

#: Table tab:lmo, row "Ours" (RGB-D, no refinement): AR 77.3 (as a fraction) and
#: 0.39 s per image (the paper's GPU).
PAPER_LMO = PaperTable(
    "Table tab:lmo (LineMOD-O), row 'Ours'",
    {"PIPS-S (learned, per object)": {"AR": 0.773, "time_s": 0.39}},
)
LEARNED = "PIPS-S (learned, per object)"
CLASSICAL = "classical FPFH + RANSAC + ICP (true CAD model)"
COLUMNS: tuple[tuple[str, str], ...] = (
    ("method", "method"), ("objects", "objects"), ("AR", "AR"), ("AR_VSD", "AR_VSD"),
    ("AR_MSSD", "AR_MSSD"), ("AR_MSPD", "AR_MSPD"), ("time_s", "time / image (s)"),
    ("n_targets", "targets"),
)  # fmt: skip
_HELD_OUT_EVERY = 5


def _link(a: Path, b: Path) -> None:
    b.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(a, b)
    except OSError:
        shutil.copy2(a, b)


def _held_out(scene_gt: dict[str, list[dict[str, Any]]]) -> set[int]:
    """Image ids held out for testing: per object (the image's first annotated one),
    its 5th, 10th, ... image, so every object seen 5 times gets test views."""
    seen: Counter[int] = Counter()
    held = set()
    for k in sorted(scene_gt, key=int):
        if not scene_gt[k]:
            continue
        obj = int(scene_gt[k][0]["obj_id"])
        seen[obj] += 1
        if seen[obj] % _HELD_OUT_EVERY == 0:
            held.add(int(k))
    return held


def targets_for(data: Path, objects: list[str], out: Path) -> Path:
    """The test targets of ``objects`` only (the recall's denominator must not count
    objects that were not trained), written to ``out``."""

    ids = {int(o.removeprefix("obj_")) for o in objects}
    tg = [t for t in bop_io.read_targets(data / "test_targets_bop19.json") if t.obj_id in ids]
    if not tg:
        raise DataFormatError(data / "test_targets_bop19.json", f"no test target of {objects}")
    out.parent.mkdir(parents=True, exist_ok=True)
    bop_io.write_targets(out, tg)
    return out


def instance_dataset(ctx: ExperimentContext, seed: int = 0) -> Path:
    """The derived instance-level BOP set (module docstring), made once."""

    src = ensure_data(ctx, fmt="bop", seed=seed)
    out = ctx.work_dir / "data" / f"bop_instance_s{seed}"
    if (out / "DONE").is_file():
        return out
    if out.exists():
        shutil.rmtree(out)
    for folder in ("models", "models_eval"):
        for f in sorted((src / folder).iterdir()):
            _link(f, out / folder / f.name)
    shutil.copy2(src / "synth_info.json", out / "synth_info.json")
    targets = []
    for sid in bop_io.list_scene_ids(src, "train"):
        sdir = bop_io.scene_dir(src, "train", sid)
        tables = {n: json.loads((sdir / f"{n}.json").read_text())
                  for n in ("scene_gt", "scene_gt_info", "scene_camera")}  # fmt: skip
        held = _held_out(tables["scene_gt"])
        for split in ("train", "test"):
            ddir = out / split / f"{sid:06d}"
            ims = sorted(
                int(k) for k in tables["scene_gt"] if (int(k) in held) == (split == "test")
            )
            for n, table in tables.items():
                atomic_write_json(ddir / f"{n}.json", {str(i): table[str(i)] for i in ims})
            for sub in ("rgb", "depth", "mask", "mask_visib"):
                for f in sorted((sdir / sub).glob("*")) if (sdir / sub).is_dir() else []:
                    if int(f.name[:6]) in ims:
                        _link(f, ddir / sub / f.name)
            if split == "test":
                for i in ims:
                    counts = Counter(
                        g["obj_id"] for g, gi in zip(tables["scene_gt"][str(i)],
                                                     tables["scene_gt_info"][str(i)])
                        if gi.get("visib_fract", 0.0) >= 0.1
                    )  # fmt: skip
                    targets += [bop_io.Target(sid, i, o, c) for o, c in sorted(counts.items())]
    if not targets:
        raise DataFormatError(src / "train", "no held-out image with a visible object")
    bop_io.write_targets(out / "test_targets_bop19.json", targets)
    atomic_write_text(out / "DONE", "instance-level split of the BOP training images\n")
    return out


def default_objects(ctx: ExperimentContext, data: Path) -> list[str]:
    """``ctx.categories`` when given, else per preset category the object with the most
    training images (``obj_<id:06d>``)."""
    if ctx.categories:
        return [f"obj_{int(c.removeprefix('obj_')):06d}" for c in ctx.categories]
    info = json.loads((data / "synth_info.json").read_text())
    cat_of = {int(i["obj_id"]): i["category"] for i in info["instances"]}
    counts: Counter[int] = Counter()
    for f in sorted((data / "train").glob("*/scene_gt.json")):
        for gts in json.loads(f.read_text()).values():
            counts.update(g["obj_id"] for g in gts)
    cats = base_config(ctx, data, 0).categories
    out = []
    for c in cats:
        cands = [(n, -o) for o, n in counts.items() if cat_of.get(o) == c]
        if cands:
            out.append(f"obj_{-max(cands)[1]:06d}")
    if not out:
        raise DataFormatError(data / "train", f"no training object of the categories {cats}")
    return out


def score_run(
    ctx: ExperimentContext, run: Path, data: Path, student: str = "student"
) -> dict[str, Any]:
    """BOP19 scores (``BopScores.to_dict``) of the run's per-object students on the
    derived test split, with the estimation time per image."""

    csv = run / "eval" / f"exp_instance_{student}.csv"
    args = argparse.Namespace(
        run=str(run), data=str(data), category=None, student=student, ransac_iters=0,
        device=ctx.device, split="test", seed=0, batch_size=8, progress=False,
        results_out=str(csv),
    )  # fmt: skip
    predict_bop(args)
    objs = [p.name for p in run.glob("obj_*") if (p / student / "checkpoint.pt").is_file()]
    tg = targets_for(data, objs, run / "eval" / "exp_instance_targets.json")
    scores = evaluate_bop19(data, csv, targets=tg, split="test").to_dict()
    scores["time_s"] = average_time_per_image(read_bop_results(csv))
    return scores


def classical_scores(ctx: ExperimentContext, data: Path, objects: list[str]) -> dict[str, Any]:
    """BOP19 scores of the classical baseline with each object's true CAD model."""

    info = bop_io.read_models_info(bop_io.models_info_path(data, "models"))
    ids = {int(o[4:]) for o in objects}
    cfg = ClassicalConfig(seed=ctx.seeds[0])
    models = {}
    for oid in ids:
        ply = bop_io.read_ply_model(bop_io.model_path(data, oid, "models"))
        centre = np.asarray(info[oid].min_xyz) + np.asarray(info[oid].size_xyz) / 2
        diag = float(np.linalg.norm(info[oid].size_xyz)) / 1000.0
        pts = (
            sample_surface(ply.vertices, ply.faces, cfg.model_points, cfg.seed) - centre
        ) / 1000.0
        ext = np.asarray(info[oid].size_xyz, np.float64) / 1000.0 / diag
        models[oid] = (pts / diag, ext, diag)
    n = base_config(ctx, data, ctx.seeds[0], fmt="bop").n_points
    ds = BopDataset(data, split="test", targets=data / "test_targets_bop19.json", n_points=n)
    results = []
    for s in ds:
        if s.obj_id in models:
            pts, ext, diag = models[s.obj_id]
            results.append(estimate_classical(s, "test", pts, ext, diag, (1.0,), cfg))
    return score_records(ctx, data, objects, results)


def score_records(
    ctx: ExperimentContext, data: Path, objects: list[str], results: list[Any]
) -> dict[str, Any]:
    """BOP19 scores of instance-level ``eval_run.ObjectResult`` records (the learned
    estimator's record format) on the derived test split, targets of ``objects`` only."""

    info = bop_io.read_models_info(bop_io.models_info_path(data, "models"))
    ests = bop_estimates(results, info)
    tg = targets_for(data, objects, ctx.work_dir / "eval" / "instance_targets.json")
    scores = evaluate_bop19(data, ests, targets=tg, split="test").to_dict()
    scores["time_s"] = average_time_per_image(ests) if ests else float("nan")
    return scores


def run(ctx: ExperimentContext) -> ExperimentResult:
    """``pipspose experiment instance``."""

    data = instance_dataset(ctx, 0)
    objects = default_objects(ctx, data)
    keys = ("AR", "AR_VSD", "AR_MSSD", "AR_MSPD", "time_s", "n_targets")
    learned: dict[str, list[float]] = {k: [] for k in keys}
    for seed in ctx.seeds:
        run_dir, name, _ = train_variant(ctx, data, seed, "instance", fmt="bop",
                                         categories=tuple(objects))  # fmt: skip
        sc = score_run(ctx, run_dir, data, name)
        for k in keys:
            learned[k].append(float(sc[k]))
    rows: list[dict[str, Any]] = [{"method": LEARNED, "objects": " ".join(objects), **learned}]
    notes = []
    try:
        cl = classical_scores(ctx, data, objects)
        rows.append({"method": CLASSICAL, "objects": " ".join(objects),
                     **{k: float(cl[k]) for k in keys}})  # fmt: skip
        diff = float(np.mean(learned["AR"])) - float(cl["AR"])
        word = "reproduces" if diff > 0 else "does not reproduce at this scale"
        verdict = (f"learned per-object PIPS estimator vs classical registration with the true "
                   f"CAD model: AR {np.mean(learned['AR']):.3f} vs {cl['AR']:.3f} "
                   f"({diff:+.3f}): {word}")  # fmt: skip
    except ImportError as err:
        rows.append({"method": CLASSICAL, "objects": "not available", "AR": str(err)})
        verdict = (f"learned AR {np.mean(learned['AR']):.3f}; the classical baseline is not "
                   f"available ({err})")  # fmt: skip
    ar = float(np.mean(learned["AR"]))
    notes.append(
        f"Paper (LM-O, real images): AR 0.773 at 0.39 s per image; here AR {ar:.3f} "
        + ("" if math.isnan(ar) else "on the synthetic held-out views ")
        + "on this CPU. The classical baseline is given the true CAD model (scale known)."
    )
    notes.append(
        "Instance-level set: every 5th BOP training image held out (see the module "
        "docstring of pipspose.experiments.instance); times are the estimators' own "
        "per-image totals (sampler + field + fit, or FPFH + RANSAC + ICP)."
    )
    return write_tables(ctx, rows, COLUMNS, PAPER_LMO, title="Instance level (LM-O table)",
                        verdict=verdict, notes=notes)  # fmt: skip
