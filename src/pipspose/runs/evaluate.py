"""Evaluate a trained run (the pipeline behind ``pipspose eval synth --run RUN --data
DIR``), and the estimation shared with the ``--run``/``--data`` forms of ``eval nocs`` and
``eval bop`` (their result files: :mod:`pipspose.runs.eval_export`).

Every test object is estimated with :class:`pipspose.pose.estimator.PoseEstimator` of
its category (``RUN/<category>/{sampler,student}``); objects of categories the run did
not train are skipped and counted. An object whose estimate fails (no RANSAC
consensus, a singular fit) is not dropped: it gets the *null pose* (identity rotation,
translation = cloud mean, ``s`` = the category diagonal), is flagged ``failed`` and
counts as a miss in every metric.

``eval synth`` writes a JSON summary: the ShapeNet-C keys of
:mod:`pipspose.evaluation.summary` over all subsets, the mean ``num_pips_c`` /
``num_pips_s`` per object, fallbacks, failures, the pose-covariance coverage
(asymmetric objects only: a symmetric object's rotation about its axis is not
determined, so its error there is meaningless) with its 2-fold cross-fitted
calibration (:func:`pipspose.pose.calibration.crossfit_coverage`; factors relative to
the reported covariance, which carries the run's ``calibration.json`` factor, listed
under ``cov_scale``), per-object latency (median and p90,
sampler / field / fit), and the same per subset and per category; beside them the
bound rows of :mod:`pipspose.runs.eval_bounds` (``bounds``: the oracle and the
centroid baseline on the same objects), ``coord_rms`` and the ``broken`` verdict.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from pipspose.configs.overrides import parse_settings
from pipspose.configs.synth_presets import TEST_SPLITS
from pipspose.data.layout import folder_contents, has_bop_scenes
from pipspose.data.nocs import NocsDataset
from pipspose.data.types import Sample
from pipspose.errors import DataFormatError, DegenerateInputError, InputError
from pipspose.evaluation.pose_errors import rotation_errors_deg, translation_errors_cm
from pipspose.evaluation.summary import summarize_errors
from pipspose.pose.calibration import crossfit_coverage
from pipspose.pose.estimator import EstimatorConfig, PoseEstimator
from pipspose.pose.uncertainty import coverage, mahalanobis_sq, pose_error_vector
from pipspose.pretrained import default_field, resolve_run
from pipspose.runs.eval_bounds import add_bounds, batch_bounds
from pipspose.runs.object_result import ObjectResult
from pipspose.runs.run_folder import find_categories

__all__ = [
    "ObjectResult",
    "default_splits",
    "estimate_samples",
    "TEST_SPLITS",
    "estimator_overrides",
    "evaluate_synth",
    "find_categories",
    "summarize_results",
]

log = logging.getLogger(__name__)


def _null(est: PoseEstimator, s: Sample, split: str, msg: str) -> ObjectResult:
    M = np.eye(4)
    M[:3, :3] *= est.config.object_scale
    M[:3, 3] = s.points.mean(0)
    return ObjectResult(
        s, split, M, np.full(3, 3**-0.5), np.eye(6), 0, 0, "none", 0.0, (0.0, 0.0, 0.0), msg
    )


def _points(est: PoseEstimator, batch: list[Sample], device: torch.device) -> torch.Tensor:
    dtype = next(est.field.parameters()).dtype
    return torch.as_tensor(np.stack([s.points for s in batch]), dtype=dtype, device=device)


def _with_bounds(
    est: PoseEstimator,
    res: list[ObjectResult],
    device: torch.device,
    out: Any = None,
    pts: torch.Tensor | None = None,
    feats: torch.Tensor | None = None,
) -> list[ObjectResult]:
    """``res`` with the oracle pose and ``coord_rms`` of :mod:`eval_bounds` filled in
    (``out``, ``pts``, ``feats``: the estimate of the batch and what it was given)."""
    batch = [r.sample for r in res]
    if pts is None:
        pts, feats = _points(est, batch, device), est.sample_features(batch)
    for r, b in zip(res, batch_bounds(est, batch, pts, feats, out)):
        r.M_oracle, r.oracle_failed, r.coord_rms = b
    return res


def _estimate_batch(
    est: PoseEstimator, batch: list[Sample], split: str, device: torch.device, bounds: bool = False
) -> list[ObjectResult]:
    pts = _points(est, batch, device)
    feats = est.sample_features(batch)
    out = est.estimate(pts, rgb_feats=feats)
    per = out.timings.per_object(len(batch))
    M = out.matrix().cpu().numpy()
    res = []
    for b, s in enumerate(batch):
        res.append(
            ObjectResult(
                s,
                split,
                M[b],
                out.extents[b].cpu().numpy(),
                out.cov6[b].cpu().numpy(),
                int(out.num_pips_c[b]),
                int(out.num_pips_s[b]),
                out.query_source[b],
                float(out.num_inliers[b]) / max(int(out.num_queries[b]), 1),
                (per.sampler_s, per.field_s, per.fit_s),
                num_queries=int(out.num_queries[b]),
            )
        )
    return _with_bounds(est, res, device, out, pts, feats) if bounds else res


def estimator_key(sample: Sample) -> str:
    """The estimator a sample goes to: its category, or ``obj_<id>`` at instance level."""
    return sample.category if sample.category is not None else f"obj_{sample.obj_id:06d}"


def estimate_samples(
    estimators: dict[str, PoseEstimator],
    samples: Iterable[tuple[str, Sample]],
    batch_size: int = 8,
    device: torch.device | str = "cpu",
    progress: bool = False,
    bounds: bool = False,
) -> tuple[list[ObjectResult], dict[str, int]]:
    """Estimate every ``(split, sample)`` whose category has an estimator.

    A batch that fails is redone object by object, so one degenerate object does not
    take its batch down; an object that still fails gets the null pose (module
    docstring). ``bounds``: also the oracle pose and ``coord_rms`` of each object
    (:mod:`pipspose.runs.eval_bounds`; ``ObjectResult.M_oracle``, ``coord_rms``).

    Returns:
        the results in input order, and ``{category: count}`` of skipped samples.
    """
    device = torch.device(device)
    results: list[ObjectResult] = []
    skipped: dict[str, int] = {}
    pending: dict[tuple[str, str], list[Sample]] = {}

    def flush(key: tuple[str, str]) -> None:
        cat, split = key
        batch, est = pending.pop(key), estimators[cat]
        try:
            results.extend(_estimate_batch(est, batch, split, device, bounds))
            return
        except DegenerateInputError:
            pass
        for s in batch:
            try:
                results.extend(_estimate_batch(est, [s], split, device, bounds))
            except DegenerateInputError as err:
                log.warning("%s: estimate failed, null pose recorded: %s", s.source, err)
                null = [_null(est, s, split, str(err))]
                results.extend(_with_bounds(est, null, device) if bounds else null)

    for split, s in tqdm(samples, desc="estimate", unit="obj", disable=not progress):
        cat = estimator_key(s)
        if cat not in estimators:
            skipped[cat] = skipped.get(cat, 0) + 1
            continue
        key = (cat, split)
        pending.setdefault(key, []).append(s)
        if len(pending[key]) == batch_size:
            flush(key)
    for key in list(pending):
        flush(key)
    return results, skipped


def _quantiles(x: Sequence[float]) -> dict[str, float]:
    a = np.asarray(x, dtype=np.float64) * 1000
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.quantile(a, 0.9))}


def summarize_results(results: Sequence[ObjectResult]) -> dict[str, Any]:
    """ShapeNet-C summary plus the PIPS mechanics of a list of results."""
    if not results:
        raise DegenerateInputError("no object was estimated (wrong --split or --category?)")
    sym = np.array([r.sample.symmetry.axis is not None for r in results])
    Mp = np.stack([r.M_pred for r in results])
    Mg = np.stack([r.M_gt for r in results])
    out: dict[str, Any] = summarize_errors(
        rotation_errors_deg(Mp, Mg, sym), translation_errors_cm(Mp, Mg)
    )
    out["num_pips_c"] = float(np.mean([r.num_pips_c for r in results]))
    out["num_pips_s"] = float(np.mean([r.num_pips_s for r in results]))
    out["num_queries"] = float(np.mean([r.num_queries for r in results]))
    rot = rotation_errors_deg(Mp, Mg, sym)
    out["acc_10deg10cm"] = float(np.mean((rot < 10) & (translation_errors_cm(Mp, Mg) < 10)))
    out["query_source"] = {
        k: sum(r.query_source == k for r in results)
        for k in ("pips_s", "pips_c", "observed", "dense", "none")
    }
    out["failed"] = sum(r.failed is not None for r in results)
    try:
        d2 = asymmetric_d2(results)
    except InputError as err_:
        out["covariance_coverage"] = {"error": str(err_)}
        d2 = np.zeros(0)
    if d2.size:
        c = coverage(d2)
        out["covariance_coverage"] = {
            "count": c.count,
            "coverage_1sigma": c.coverage_1sigma,
            "coverage_2sigma": c.coverage_2sigma,
            "nominal_1sigma": c.nominal_1sigma,
            "nominal_2sigma": c.nominal_2sigma,
            "median_d2": c.median_d2,
        }
    if d2.size >= 4:
        # What one factor fitted on held-out objects would give (pose.calibration).
        out["covariance_crossfit"] = crossfit_coverage(d2, 2)
    ok = [r for r in results if r.failed is None]
    if ok:
        out["latency_per_object"] = {
            name: _quantiles([r.times[i] for r in ok])
            for i, name in enumerate(("sampler", "field", "fit"))
        } | {"total": _quantiles([sum(r.times) for r in ok])}
    return out


def asymmetric_d2(results: Sequence[ObjectResult]) -> np.ndarray:
    """``(n,)`` squared Mahalanobis distances of the true pose error under each reported
    covariance, for the estimated objects without a symmetry axis (about which the
    rotation error is undefined); ``(0,)`` when there are none.

    Raises:
        InputError: a covariance is not positive definite.
    """
    sym = [r.sample.symmetry.axis is not None for r in results]
    asym = [r for r, sy in zip(results, sym) if not sy and r.failed is None]
    if not asym:
        return np.zeros(0)
    R = torch.as_tensor(np.stack([r.M_pred[:3, :3] for r in asym]))
    s = torch.as_tensor(np.cbrt(np.linalg.det(R.numpy())))
    err = pose_error_vector(
        R / s[:, None, None],
        torch.as_tensor(np.stack([r.M_pred[:3, 3] for r in asym])),
        torch.as_tensor(np.stack([r.sample.R for r in asym])),
        torch.as_tensor(np.stack([r.sample.t for r in asym])),
    )
    d2 = mahalanobis_sq(err, torch.as_tensor(np.stack([r.cov6 for r in asym])))
    return d2.numpy().astype(np.float64)


def _record(r: ObjectResult) -> dict[str, Any]:
    return {
        "source": r.sample.source,
        "split": r.split,
        "category": r.sample.category,
        "M_pred": r.M_pred.tolist(),
        "M_gt": r.M_gt.tolist(),
        "extents": r.extents.tolist(),
        "num_pips_c": r.num_pips_c,
        "num_pips_s": r.num_pips_s,
        "query_source": r.query_source,
        "num_queries": r.num_queries,
        "score": r.score,
        "failed": r.failed,
        "coord_rms": r.coord_rms,
        "M_oracle": None if r.M_oracle is None else r.M_oracle.tolist(),
        "oracle_failed": r.oracle_failed,
    }


def load_estimators(
    run: Path,
    categories: Sequence[str] | None,
    device: str,
    student: str | None = "student",
    **overrides: Any,
) -> dict[str, PoseEstimator]:
    """One :class:`PoseEstimator` per requested (default: every trained) category,
    with the field of ``RUN/<cat>/<student>`` (None: each category's default field,
    :func:`~pipspose.pretrained.default_field`)."""
    if student is None:  # each category's default field
        cats_any = sorted({p.parent.parent.name for p in run.glob("*/*/checkpoint.pt")})
        fields = {c: default_field(run, c) for c in cats_any}
    else:
        fields = {c: student for c in find_categories(run, student)}
    trained = sorted(c for c, f in fields.items() if (run / c / f / "checkpoint.pt").is_file())
    if not trained:
        find_categories(run, student or "student")  # raises, naming the run and the fix
    cats = list(categories) if categories else trained
    unknown = [c for c in cats if c not in trained]
    if unknown:
        raise InputError(f"--category {unknown} not trained in {run} (trained: {trained})")
    return {
        c: PoseEstimator.from_run(run, category=c, device=device, student=fields[c], **overrides)
        for c in cats
    }


def synth_samples(
    data: Path, splits: Sequence[str], n_points: int, seed: int = 0
) -> Iterable[tuple[str, Sample]]:
    """``(split, sample)`` of every object of ``DATA/CAMERA/<split>`` (the synthetic NOCS
    layout, CAMERA encoding), or of ``DATA/<split>`` for a real NOCS split such as
    ``Real/test`` (REAL encoding)."""

    for split in splits:
        folder, kind = data / "CAMERA" / split, "camera"
        if not folder.is_dir() and (data / split).is_dir():
            folder, kind = data / split, "real" if split.startswith("Real") else "camera"
        if not folder.is_dir():
            raise DataFormatError(
                folder,
                "missing test subset of the synthetic NOCS layout; make the data with "
                "`pipspose data synth --format nocs --out DIR`",
            )
        for s in NocsDataset(folder, kind=kind, n_points=n_points, seed=seed):
            yield split, s


def default_splits(data: Path, splits: Sequence[str] | None) -> list[str]:
    """``splits`` if given, else every synthetic test subset found under ``data/CAMERA``.

    Raises:
        DataFormatError: none found (the message lists what the folder holds).
    """
    if splits:
        return list(splits)
    found = [s for s in TEST_SPLITS if (data / "CAMERA" / s).is_dir()]
    if not found:
        bop = " \N{EM DASH} a BOP layout? score it with `pipspose eval bop`"
        raise DataFormatError(
            data,
            f"no test subset ({', '.join(TEST_SPLITS)}) of the synthetic NOCS data "
            f"(expected CAMERA/<subset>/ in it); found {folder_contents(data)}"
            + (bop if has_bop_scenes(data) else ""),
        )
    return found


def _field_name(ests: dict[str, PoseEstimator], student: str | None) -> str:
    """The payload's ``student``: the field every category used, or ``per category``."""
    names = {str(e.field_name) for e in ests.values()}
    if student is not None:
        return student
    return names.pop() if len(names) == 1 else "per category"


def estimate_synth(
    run: Path,
    data: Path,
    splits: Sequence[str],
    student: str | None = "student",
    categories: Sequence[str] | None = None,
    device: str = "cpu",
    batch_size: int = 8,
    seed: int = 0,
    progress: bool = False,
    bounds: bool = False,
    **overrides: Any,
) -> tuple[dict[str, PoseEstimator], list[ObjectResult], dict[str, int]]:
    """Every object of ``DATA``'s ``splits`` estimated by the run's estimators (one per
    category, all with the same ``N``): the estimators, the results in input order and
    the skipped counts of :func:`estimate_samples` (``bounds``: with the bound values)."""
    ests = load_estimators(Path(run), categories, device, student, **overrides)
    n_points = {e.config.n_points for e in ests.values()}
    if len(n_points) != 1:
        raise InputError(f"the run's categories were trained with different N {n_points}")
    samples = synth_samples(Path(data), splits, n_points.pop(), seed)
    results, skipped = estimate_samples(ests, samples, batch_size, device, progress, bounds)
    return ests, results, skipped


def evaluate_synth(
    run: Path,
    data: Path,
    student: str | None = "student",
    categories: Sequence[str] | None = None,
    splits: Sequence[str] | None = None,
    device: str = "cpu",
    batch_size: int = 8,
    seed: int = 0,
    progress: bool = False,
    bounds: bool = True,
    **overrides: Any,
) -> dict[str, Any]:
    """The ``eval synth`` summary of one field of a run (``student`` or a baseline
    folder) on the synthetic test subsets: overall, ``per_split``, ``per_category``
    and every object's record; with ``bounds``, the oracle and centroid rows
    (``bounds``), ``coord_rms`` and the ``broken`` verdict of
    :func:`pipspose.runs.eval_bounds.add_bounds`. ``overrides`` go to
    :class:`EstimatorConfig` (e.g. ``query_noise``, ``ransac_iters``)."""
    run, data = Path(run), Path(data)
    split_list = default_splits(data, splits)
    run = resolve_run(run)  # "pretrained": the shipped run
    ests, results, skipped = estimate_synth(
        run, data, split_list, student, categories, device, batch_size, seed, progress,
        bounds, **overrides,
    )  # fmt: skip
    payload = summarize_results(results)
    payload["per_split"] = {
        sp: summarize_results([r for r in results if r.split == sp])
        for sp in split_list
        if any(r.split == sp for r in results)
    }
    payload["per_category"] = {
        c: summarize_results([r for r in results if r.sample.category == c]) for c in ests
    }
    payload.update(
        run=str(run), data=str(data), student=_field_name(ests, student), splits=split_list,
        fields={c: e.field_name for c, e in ests.items()},
        skipped_categories=skipped, objects=[_record(r) for r in results],
        cov_scale={c: e.config.cov_scale for c, e in ests.items()},
        queries={c: e.config.queries for c, e in ests.items()},
    )  # fmt: skip
    if bounds:
        add_bounds(payload, results, split_list, list(ests))
    for c, e in ests.items():
        cal = e.calibration or {}
        same = sorted(set(cal.get("splits", [])) & set(split_list))
        if same and Path(cal.get("data", "")).resolve() == data.resolve():
            msg = f"{c}: the covariance was calibrated on {same}, which is evaluated here"
            log.warning(msg)
            payload.setdefault("calibration_warnings", []).append(msg)
    return payload


def estimator_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The :class:`EstimatorConfig` fields the common options set (``--ransac-iters``,
    ``--queries``, then every ``--set KEY=VALUE``); an option left at its default sets
    nothing. ``object_scale`` and the instance-level fields come from the run."""
    out: dict[str, Any] = {}
    if getattr(args, "ransac_iters", 0):
        out["ransac_iters"] = int(args.ransac_iters)
    if getattr(args, "queries", None):
        out["queries"] = str(args.queries)
    items = list(getattr(args, "settings", None) or [])
    sets = parse_settings(EstimatorConfig, items, "EstimatorConfig's fields")
    fixed = sorted(set(sets) & {"object_scale", "mode", "model_extents"})
    if fixed:
        raise InputError(f"--set {fixed[0]}: set by the run folder, not on the command line")
    out.update(sets)
    return out
