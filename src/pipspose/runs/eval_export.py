"""The ``--run``/``--data`` forms of ``pipspose eval nocs`` and ``eval bop``: a trained
run's estimates written in the published result formats (the NOCS per-image results
JSON, the BOP19 CSV), which the metric code of :mod:`pipspose.evaluation` then scores.
The estimation itself is :func:`pipspose.runs.evaluate.estimate_samples`.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipspose.data import bop_io
from pipspose.data.bop import BopDataset
from pipspose.data.layout import no_bop_scenes
from pipspose.errors import DataFormatError, InputError
from pipspose.evaluation.bop_results import BopEstimate, write_bop_results
from pipspose.evaluation.nocs_results import write_results_json
from pipspose.geometry.symmetry import NOCS_CLASS_IDS, NOCS_MUG_ID
from pipspose.pose.estimator import PoseEstimator
from pipspose.pretrained import default_field
from pipspose.runs.evaluate import (
    ObjectResult,
    default_splits,
    estimate_samples,
    estimator_overrides,
    find_categories,
    load_estimators,
    synth_samples,
)

__all__ = ["bop_estimates", "nocs_records", "predict_bop", "predict_nocs"]

log = logging.getLogger(__name__)


def nocs_records(results: Sequence[ObjectResult]) -> list[dict[str, Any]]:
    """NOCS per-image result records (``pipspose.evaluation.nocs_results`` keys), one per
    frame, ground truth = the estimated categories' objects of that frame."""

    frames: dict[str, list[ObjectResult]] = {}
    for r in results:
        frames.setdefault(r.sample.source.split("#")[0], []).append(r)
    recs = []
    for objs in frames.values():
        ids = [NOCS_CLASS_IDS[r.sample.category] for r in objs]  # type: ignore[index]
        hv = [
            0 if i == NOCS_MUG_ID and r.sample.symmetry.axis is not None else 1
            for i, r in zip(ids, objs)
        ]
        recs.append(
            {
                "gt_class_ids": ids,
                "gt_RTs": [r.M_gt.tolist() for r in objs],
                "gt_scales": [(r.sample.size / r.sample.scale).tolist() for r in objs],
                "gt_handle_visibility": hv,
                "pred_class_ids": ids,
                "pred_RTs": [r.M_pred.tolist() for r in objs],
                "pred_scales": [r.extents.tolist() for r in objs],
                "pred_scores": [r.score for r in objs],
            }
        )
    return recs


def predict_nocs(args: argparse.Namespace) -> Path:
    """Estimate the run on NOCS-layout data and write the NOCS results JSON; returns its
    path (``--results-out``, default ``RUN/eval/nocs_results.json``)."""

    if args.run is None or args.data is None:
        raise InputError("--run and --data go together: pipspose eval nocs --run RUN --data DIR")
    run, data = Path(args.run), Path(args.data)
    args.student = args.student or default_field(run)
    overrides = estimator_overrides(args)
    ests = load_estimators(run, args.category, args.device, args.student, **overrides)
    n = next(iter(ests.values())).config.n_points
    splits = default_splits(data, args.split)
    results, skipped = estimate_samples(
        ests, synth_samples(data, splits, n, args.seed), args.batch_size, args.device, args.progress
    )
    if skipped:
        log.info("not scored (category not trained in the run): %s", skipped)
    out = Path(args.results_out) if args.results_out else run / "eval" / "nocs_results.json"
    write_results_json(out, nocs_records(results))
    log.info("wrote %d NOCS result records to %s", len(results), out)
    return out


def bop_estimates(results: Sequence[ObjectResult], models_info: dict[int, Any]) -> list[Any]:
    """BOP19 estimates (model frame, mm) of instance-level results; ``time`` is the
    image's total estimation time, as the BOP format asks."""

    per_image: dict[tuple[int, int], float] = {}
    keyed = []
    for r in results:
        _split, scene, im = r.sample.source.split("#")[0].rsplit("/", 2)
        key = (int(scene), int(im))
        per_image[key] = per_image.get(key, 0.0) + sum(r.times)
        keyed.append((key, r))
    out = []
    for key, r in keyed:
        info = models_info[int(r.sample.obj_id)]  # type: ignore[arg-type]
        centre_mm = np.asarray(info.min_xyz, np.float64) + np.asarray(info.size_xyz) / 2
        s = np.cbrt(np.linalg.det(r.M_pred[:3, :3]))
        R = r.M_pred[:3, :3] / s
        # x_cam = s R x + t with x = (x_model - centre) / s  =>  t_model = t - R centre.
        t_mm = r.M_pred[:3, 3] * 1000.0 - R @ centre_mm
        out.append(
            BopEstimate(key[0], key[1], int(r.sample.obj_id), r.score, R, t_mm, per_image[key])  # type: ignore[arg-type]
        )
    return out


def predict_bop(args: argparse.Namespace) -> Path:
    """Estimate an instance-level run on a BOP dataset and write the BOP19 CSV; returns
    its path (``--results-out``, default ``RUN/eval/bop_results.csv``)."""

    if args.run is None or args.data is None:
        raise InputError("--run and --data go together: pipspose eval bop --run RUN --data DIR")
    run, data = Path(args.run), Path(args.data)
    if not (data / args.split).is_dir() or not bop_io.list_scene_ids(data, args.split):
        raise no_bop_scenes(data, args.split, hint="score it with `pipspose eval nocs --run`")
    args.student = args.student or default_field(run)
    info = bop_io.read_models_info(bop_io.models_info_path(data, "models"))
    objs = [
        c for c in find_categories(run, args.student) if c.startswith("obj_") and c[4:].isdigit()
    ]
    if args.category:
        objs = [c for c in objs if c in args.category]
    if not objs:
        raise DataFormatError(run, "no instance-level folder RUN/obj_<id:06d>/student to evaluate")
    extra = estimator_overrides(args)
    ests = {}
    for c in objs:
        oid = int(c[4:])
        if oid not in info:
            raise DataFormatError(data, f"object {oid} of the run is not in models_info.json")
        size = np.asarray(info[oid].size_xyz, np.float64) / 1000.0
        diag = float(np.linalg.norm(size))
        ests[c] = PoseEstimator.from_run(
            run, obj_id=oid, device=args.device, student=args.student, object_scale=diag,
            model_extents=tuple((size / diag).tolist()), **extra,
        )  # fmt: skip
    n = next(iter(ests.values())).config.n_points
    targets = data / f"{args.split}_targets_bop19.json"
    ds = BopDataset(
        data, split=args.split, targets=targets if targets.is_file() else None, n_points=n,
        seed=args.seed,
    )  # fmt: skip
    results, skipped = estimate_samples(
        ests, ((args.split, s) for s in ds), args.batch_size, args.device, args.progress
    )
    if skipped:
        log.info("not estimated (object not trained in the run): %s", skipped)
    out = Path(args.results_out) if args.results_out else run / "eval" / "bop_results.csv"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_bop_results(out, bop_estimates(results, info))
    log.info("wrote %d BOP estimates to %s", len(results), out)
    return out
