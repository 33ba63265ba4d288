"""The pose covariance's calibration factor: fitted on held-out estimates, stored beside
the student checkpoint, applied by every estimator loaded from the run.

The fit's covariance (:func:`pipspose.geometry.similarity.anisotropic_refine`) treats
the per-point canonical errors as independent, so it shrinks like ``1 / #points``
while a learned field's errors are correlated over the object: out of the box it is
over-confident (the `cpu` students: 0 of 20 test errors inside the 1-sigma region).
One factor ``k`` (covariance -> ``k * covariance``,
:func:`pipspose.pose.uncertainty.fit_calibration`) makes the 1-sigma coverage nominal
on the data it was fitted on. ``pipspose calibrate`` fits it on a split the user names
and writes ``RUN/<category>/<student>/calibration.json``; :meth:`PoseEstimator.from_run`
reads it. The file records the SHA-256 of the checkpoint it was fitted for, and a
retrained student refuses a stale file instead of reporting its old factor.

:func:`crossfit_coverage` is the honest check of the idea on a test set: ``k`` fitted on
all folds but one, the coverage measured on the one left out.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from pipspose.errors import DataFormatError, InputError
from pipspose.pose.uncertainty import Calibration, coverage, fit_calibration
from pipspose.utils.atomic import atomic_write_json

CALIBRATION_FILE = "calibration.json"
SCHEMA = "pipspose.calibration/1"
#: Fewest squared distances ``pipspose calibrate`` fits a factor on.
MIN_CALIBRATION = 5


def checkpoint_digest(path: str | Path) -> str:
    """SHA-256 (hex) of a checkpoint file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def crossfit_coverage(d2: np.ndarray, folds: int = 2) -> dict[str, Any]:
    """Coverage of a calibrated covariance on data its factor did not see.

    Fold ``i`` holds the distances ``i, i + folds, ...``; each fold's coverage is taken
    with the factor fitted on the other folds, and the counts are pooled.

    Args:
        d2: ``(n,)`` squared Mahalanobis distances of the raw covariance,
            ``n >= 2 * folds``.
    Returns:
        ``{"folds", "count", "scales" (per fold), "coverage_1sigma", "coverage_2sigma"}``.

    >>> rng = np.random.default_rng(0)
    >>> c = crossfit_coverage(9 * (rng.standard_normal((4000, 6)) ** 2).sum(1))
    >>> round(c["coverage_1sigma"], 2), round(c["coverage_2sigma"], 2), round(c["scales"][0])
    (0.68, 0.95, 9)
    """
    d2 = np.asarray(d2, dtype=np.float64)
    if folds < 2 or d2.ndim != 1 or d2.size < 2 * folds:
        raise InputError(
            f"crossfit needs folds >= 2 and a 1-D array of >= 2 * folds distances, got "
            f"folds={folds}, shape {d2.shape}"
        )
    idx = np.arange(d2.size)
    scales, inside1, inside2 = [], 0.0, 0.0
    for i in range(folds):
        k = fit_calibration(d2[idx % folds != i])
        c = coverage(d2[idx % folds == i], k)
        scales.append(k)
        inside1 += c.coverage_1sigma * c.count
        inside2 += c.coverage_2sigma * c.count
    return {
        "folds": folds,
        "count": int(d2.size),
        "scales": scales,
        "coverage_1sigma": inside1 / d2.size,
        "coverage_2sigma": inside2 / d2.size,
    }


def _coverage_dict(c: Calibration) -> dict[str, float]:
    return {
        "coverage_1sigma": c.coverage_1sigma,
        "coverage_2sigma": c.coverage_2sigma,
        "median_d2": c.median_d2,
    }


def calibration_record(
    d2: np.ndarray, checkpoint: str | Path, splits: list[str], data: str | Path
) -> dict[str, Any]:
    """The ``calibration.json`` content for raw distances ``d2`` ``(n,)``, ``n >=``
    :data:`MIN_CALIBRATION`: the factor, the coverage before and after (on the same
    distances), a 2-fold cross-fit when ``n >= 4``, and what it was fitted on."""
    d2 = np.asarray(d2, dtype=np.float64)
    if d2.ndim != 1 or d2.size < MIN_CALIBRATION or not np.isfinite(d2).all():
        raise InputError(
            f"need >= {MIN_CALIBRATION} finite squared distances to calibrate, got "
            f"{d2.size if d2.ndim == 1 else d2.shape}"
        )
    k = fit_calibration(d2)
    return {
        "schema": SCHEMA,
        "cov_scale": k,
        "count": int(d2.size),
        "splits": list(splits),
        "data": str(data),
        "checkpoint": str(Path(checkpoint).name),
        "checkpoint_sha256": checkpoint_digest(checkpoint),
        "raw": _coverage_dict(coverage(d2)),
        "calibrated_in_sample": _coverage_dict(coverage(d2, k)),
        "crossfit_2fold": crossfit_coverage(d2, 2),
    }


def write_calibration(student_dir: str | Path, record: dict[str, Any]) -> Path:
    """Write ``record`` to ``STUDENT_DIR/calibration.json`` atomically; returns the path."""
    path = Path(student_dir) / CALIBRATION_FILE
    atomic_write_json(path, record)
    return path


def read_calibration(student_dir: str | Path) -> dict[str, Any] | None:
    """The checked ``calibration.json`` of a student folder, ``None`` when it has none.

    Raises:
        DataFormatError: unreadable file, wrong schema, a ``cov_scale`` that is not a
            finite positive number, or a file fitted for another checkpoint (the student
            was retrained: rerun ``pipspose calibrate`` or delete the file).
    """
    folder = Path(student_dir)
    path = folder / CALIBRATION_FILE
    if not path.is_file():
        return None
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DataFormatError(path, f"not a readable JSON file ({err})") from err
    if not isinstance(rec, dict) or rec.get("schema") != SCHEMA:
        got = rec.get("schema") if isinstance(rec, dict) else type(rec).__name__
        raise DataFormatError(path, f"field 'schema' must be {SCHEMA!r}, got {got!r}")
    k = rec.get("cov_scale")
    if isinstance(k, bool) or not isinstance(k, (int, float)) or not (math.isfinite(k) and k > 0):
        raise DataFormatError(path, f"field 'cov_scale' must be a finite number > 0, got {k!r}")
    ckpt = folder / str(rec.get("checkpoint", "checkpoint.pt"))
    if not ckpt.is_file():
        raise DataFormatError(path, f"names checkpoint {ckpt.name!r}, which is not in {folder}")
    digest = checkpoint_digest(ckpt)
    if rec.get("checkpoint_sha256") != digest:
        raise DataFormatError(
            path,
            f"was fitted for another {ckpt.name} (sha256 {str(rec.get('checkpoint_sha256'))[:12]}"
            f"..., the file now is {digest[:12]}...): the student changed since; rerun "
            "`pipspose calibrate` or delete the file",
        )
    return rec
