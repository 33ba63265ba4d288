"""The bound rows of ``pipspose eval synth``: every learned number is read between an
oracle and a trivial baseline, on exactly the same objects and subsets.

* **oracle**: the ground-truth canonical coordinates ``x = R^T (q - t) / s``
  (:func:`pipspose.data.queries.canonical_coordinates`) at the very points the learned
  estimator fitted (its :attr:`~pipspose.pose.estimator.PoseEstimate.selection`: ``P_S``,
  a fallback, the dense cube or the observed points), with the field's covariances
  there, through the estimator's own fit (:meth:`PoseEstimator.fit_pose`: the same
  RANSAC, refinement and settings), scored by the same pose-error code. Only the
  coordinates differ from the learned row, so it should read ~0 deg, ~0 cm, 5deg5cm ~1;
  anything else is a fault of the fit, not of the field.
* **centroid**: translation = the mean of the observed points; it has no rotation, so
  its rotation keys are ``null`` (:func:`pipspose.evaluation.bounds.centroid_summary`).
* **coord_rms**: the symmetry-aware RMS error of the field's canonical coordinates at
  the *observed* points (canonical units, :func:`pipspose.evaluation.bounds.coord_rms`):
  one extra field pass per batch, none when the field is queried at the observed points.

A learned row (overall, a subset or a category) whose median translation error is not
below the centroid's is flagged ``broken`` (:func:`pipspose.evaluation.bounds.broken_verdict`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch

from pipspose.data.queries import canonical_coordinates
from pipspose.errors import DegenerateInputError, InputError
from pipspose.evaluation.bounds import (
    COORD_SYM_STEPS,
    broken_verdict,
    centroid_summary,
    coord_rms,
    pooled_rms,
)
from pipspose.evaluation.pose_errors import rotation_errors_deg, translation_errors_cm
from pipspose.evaluation.summary import summarize_errors

if TYPE_CHECKING:
    from pipspose.data.types import Sample
    from pipspose.pose.estimator import PoseEstimate, PoseEstimator
    from pipspose.runs.object_result import ObjectResult

__all__ = ["ObjectBounds", "add_bounds", "batch_bounds", "bound_rows", "summary_lines"]

log = logging.getLogger(__name__)

#: What the oracle row fits (written into its summary).
ORACLE_COORDS = "ground-truth canonical coordinates at the estimator's own fit points"


class ObjectBounds(NamedTuple):
    """The bound values of one object."""

    M_oracle: np.ndarray
    """``(4, 4)`` the oracle's ``[s R | t]`` (the null pose when its fit failed)."""
    oracle_failed: str | None
    coord_rms: float | None
    """Canonical units; ``None`` when the field could not run on the object."""


def _gt_coords(samples: Sequence[Sample], q: torch.Tensor) -> torch.Tensor:
    """``(B, Q, 3)`` float64 ground-truth canonical coordinates at ``q (B, Q, 3)``."""
    R = torch.as_tensor(np.stack([s.R for s in samples]), dtype=torch.float64)
    t = torch.as_tensor(np.stack([s.t for s in samples]), dtype=torch.float64)
    sc = torch.tensor([float(s.scale) for s in samples], dtype=torch.float64)
    return canonical_coordinates(q.detach().cpu().to(torch.float64), R, t, sc)


def _null_matrix(est: PoseEstimator, points: np.ndarray) -> np.ndarray:
    M = np.eye(4)  # the null pose of eval_run._null
    M[:3, :3] *= est.config.object_scale
    M[:3, 3] = points.mean(0)
    return M


def _oracle(
    est: PoseEstimator, samples: Sequence[Sample], pts: torch.Tensor, sel: Any, cov: Any
) -> list[tuple[np.ndarray, str | None]]:
    x = _gt_coords(samples, sel.queries).to(sel.queries.device)
    try:
        M = est.fit_pose(pts, sel, x, cov).matrix().cpu().numpy()
        return [(M[b], None) for b in range(len(samples))]
    except DegenerateInputError:
        if len(samples) == 1:
            raise
    out = []
    for b in range(len(samples)):  # as eval_run does: one failure does not take its batch
        one = sel._replace(**{k: getattr(sel, k)[b : b + 1] for k in sel._fields[:4]},
                           source=sel.source[b : b + 1])  # fmt: skip
        try:
            out.extend(_oracle(est, samples[b : b + 1], pts[b : b + 1], one,
                               None if cov is None else cov[b : b + 1]))  # fmt: skip
        except DegenerateInputError as err:
            log.warning("%s: oracle fit failed, null pose recorded: %s", samples[b].source, err)
            out.append((_null_matrix(est, samples[b].points), str(err)))
    return out


def _observed_coords(
    est: PoseEstimator, pts: torch.Tensor, feats: torch.Tensor | None, out: PoseEstimate | None
) -> torch.Tensor:
    """The field's coordinates at the observed points: the estimate's own when it queried
    exactly them, else one more field pass."""
    sel = None if out is None else out.selection
    if (
        out is not None and sel is not None and out.coords is not None
        and sel.queries.shape == pts.shape and bool(sel.valid.all())
        and torch.equal(sel.queries, pts)
    ):  # fmt: skip
        return out.coords
    with torch.no_grad():
        return est.field(pts, pts, feats).coords


def batch_bounds(
    est: PoseEstimator,
    samples: Sequence[Sample],
    pts: torch.Tensor,
    feats: torch.Tensor | None,
    out: PoseEstimate | None,
) -> list[ObjectBounds]:
    """The oracle pose and ``coord_rms`` of every object of one estimated batch.

    Args:
        samples: the batch's ``B`` samples (ground truth ``R``, ``t``, ``scale``,
            ``symmetry``).
        pts: ``(B, N, 3)`` the observed points the estimator was given.
        feats: the RGB features it was given (or ``None``).
        out: its :class:`PoseEstimate`, or ``None`` when it failed (the fit points are
            then drawn again with :meth:`PoseEstimator.query_points`: the same points).
    """
    sel: Any
    try:
        if out is not None and out.selection is not None:
            sel, cov = out.selection, out.coord_cov
        else:
            sel = est.query_points(pts)
            with torch.no_grad():
                cov = est.field(pts, sel.queries, feats).cov
        oracle = _oracle(est, samples, pts, sel, cov)
    except DegenerateInputError as err:
        oracle = [(_null_matrix(est, s.points), str(err)) for s in samples]
    try:
        pred = _observed_coords(est, pts, feats, out).detach().cpu()
    except DegenerateInputError as err:
        log.warning("coord_rms not computed (the field cannot run here): %s", err)
        return [ObjectBounds(M, f, None) for M, f in oracle]
    gt = _gt_coords(samples, pts)
    res = []
    for b, s in enumerate(samples):
        sym = torch.as_tensor(s.symmetry.discretised(COORD_SYM_STEPS), dtype=torch.float64)
        rms = float(coord_rms(pred[b : b + 1], gt[b : b + 1], sym[None])[0])
        res.append(ObjectBounds(oracle[b][0], oracle[b][1], rms))
    return res


def _oracle_summary(results: Sequence[ObjectResult]) -> dict[str, Any]:
    sym = np.array([r.sample.symmetry.axis is not None for r in results])
    Mp = np.stack([np.asarray(r.M_oracle, np.float64) for r in results])
    Mg = np.stack([r.M_gt for r in results])
    rot, cm = rotation_errors_deg(Mp, Mg, sym), translation_errors_cm(Mp, Mg)
    out: dict[str, Any] = summarize_errors(rot, cm)
    out["acc_10deg10cm"] = float(np.mean((rot < 10) & (cm < 10)))
    out["failed"] = sum(r.oracle_failed is not None for r in results)
    out["coords"] = ORACLE_COORDS
    return out


def _centroid_summary(results: Sequence[ObjectResult]) -> dict[str, Any]:
    c = np.stack([r.sample.points.astype(np.float64).mean(0) for r in results])
    return centroid_summary(c, np.stack([r.sample.t for r in results]))


def bound_rows(
    results: Sequence[ObjectResult], splits: Sequence[str], categories: Sequence[str]
) -> dict[str, Any]:
    """``{"oracle": row, "centroid": row}``, each row the summary over ``results``
    with ``per_split`` and ``per_category`` (the learned row's subsets: only those with
    objects)."""
    out: dict[str, Any] = {}
    for name, fn in (("oracle", _oracle_summary), ("centroid", _centroid_summary)):
        row = fn(results)
        row["per_split"] = {
            sp: fn(sub) for sp in splits if (sub := [r for r in results if r.split == sp])
        }
        row["per_category"] = {
            c: fn(sub)
            for c in categories
            if (sub := [r for r in results if r.sample.category == c])
        }
        out[name] = row
    return out


def _rms(results: Sequence[ObjectResult]) -> float | None:
    vals = [r.coord_rms for r in results if r.coord_rms is not None]
    return pooled_rms(vals) if vals else None


def add_bounds(
    payload: dict[str, Any],
    results: Sequence[ObjectResult],
    splits: Sequence[str],
    categories: Sequence[str],
) -> None:
    """Add ``bounds``, ``coord_rms`` and the ``broken`` / ``broken_reason`` verdict to an
    ``eval synth`` payload (overall, in each ``per_split`` and ``per_category`` entry)
    in place. ``results`` carry their bound values (``estimate_samples(bounds=True)``)."""
    if any(r.M_oracle is None for r in results):
        raise InputError("the results carry no bound values: estimate with bounds=True")
    bounds = bound_rows(results, splits, categories)
    payload["bounds"] = bounds
    cent = bounds["centroid"]
    groups: list[tuple[dict[str, Any], Sequence[ObjectResult], dict[str, Any]]] = []
    groups.append((payload, results, cent))
    for name, summ in payload["per_split"].items():
        if name in cent["per_split"]:
            sub = [r for r in results if r.split == name]
            groups.append((summ, sub, cent["per_split"][name]))
    for name, summ in payload["per_category"].items():
        if name in cent["per_category"]:
            sub = [r for r in results if r.sample.category == name]
            groups.append((summ, sub, cent["per_category"][name]))
    for row, objs, base in groups:
        row["coord_rms"] = _rms(objs)
        reason = broken_verdict(row, base)
        row["broken"], row["broken_reason"] = reason is not None, reason


_LEARNED_KEYS = ("rot_err_mean_deg", "rot_err_median_deg", "trans_err_mean_cm",
                 "trans_err_median_cm", "acc_5deg", "acc_5deg5cm", "num_pips_c", "num_pips_s",
                 "count", "failed", "coord_rms")  # fmt: skip
_BOUND_KEYS = ("rot_err_mean_deg", "rot_err_median_deg", "trans_err_mean_cm",
               "trans_err_median_cm", "acc_5deg", "acc_5deg5cm", "count")  # fmt: skip


def _num(x: Any) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool | int):
        return str(x)
    return "nan" if np.isnan(x) else f"{x:.4g}"


def summary_lines(payload: dict[str, Any]) -> list[str]:
    """The printed table of ``eval synth``: per row (all, then each subset) the learned
    estimator, the oracle and the centroid, then one ``BROKEN`` line per broken row."""
    bounds = payload.get("bounds")
    lines = []
    for name, summ in [("all", payload), *payload["per_split"].items()]:
        lines.append(f"{name:<18}{'learned':<10}" + "  ".join(
            f"{k}={_num(summ.get(k))}" for k in _LEARNED_KEYS))  # fmt: skip
        if bounds is None:
            continue
        for row in ("oracle", "centroid"):
            b = bounds[row] if name == "all" else bounds[row]["per_split"].get(name)
            if b is not None:
                keys = _BOUND_KEYS + (("failed",) if row == "oracle" else ())
                lines.append(
                    f"{'':<18}{row:<10}" + "  ".join(f"{k}={_num(b.get(k))}" for k in keys)
                )
    if bounds is not None:
        lines.append(f"{'':<18}centroid: rotation {bounds['centroid']['rotation']}")
    rows = [("all", payload), *payload["per_split"].items(),
            *((f"category {c}", s) for c, s in payload["per_category"].items())]  # fmt: skip
    lines += [f"BROKEN {name}: {s['broken_reason']}" for name, s in rows if s.get("broken")]
    return lines
