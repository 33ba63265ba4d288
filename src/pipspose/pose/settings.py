"""Estimator settings chosen on validation data and stored with a field:
``RUN/<category>/<field>/estimator.json``.

Some inference settings of :class:`~pipspose.pose.estimator.EstimatorConfig` are
chosen per trained field on a validation split (never a test split): where the field
is queried and the RANSAC inlier threshold. The file records the chosen values and
where they were measured; :meth:`PoseEstimator.from_run` applies them over the defaults
its checkpoint implies, and explicit overrides still win. The file::

    {"settings": {"queries": "observed", "ransac_threshold": 0.1},
     "chosen_on": "DIR (seed 1) test_* splits", "metric": "5deg5cm", "candidates": {...}}
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipspose.errors import DataFormatError
from pipspose.utils.atomic import atomic_write_text

#: Query modes that ask the PIPS sampler for points (the others need no sampler).
PIPS_QUERIES = ("pips", "pips_c")
#: Every value of :attr:`pipspose.pose.estimator.EstimatorConfig.queries`.
QUERY_CHOICES = (*PIPS_QUERIES, "dense", "observed")

__all__ = ["SETTINGS_FILE", "TUNABLE", "read_settings", "write_settings"]

SETTINGS_FILE = "estimator.json"

#: The EstimatorConfig fields the file may set, with their types.
TUNABLE: dict[str, type] = {
    "queries": str,
    "ransac_threshold": float,
    "ransac_iters": int,
    "num_dense_queries": int,
    "refine_iters": int,
}


def read_settings(field_dir: str | Path) -> dict[str, Any]:
    """The validated settings of ``field_dir/estimator.json`` (``{}`` without the file).

    Raises:
        DataFormatError: unreadable JSON, an unknown key or a value of the wrong type.
    """
    path = Path(field_dir) / SETTINGS_FILE
    if not path.is_file():
        return {}
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise DataFormatError(path, f"unreadable estimator settings: {err}") from None
    settings = rec.get("settings") if isinstance(rec, dict) else None
    if not isinstance(settings, dict):
        raise DataFormatError(path, 'expected {"settings": {...}, ...}')
    out: dict[str, Any] = {}
    for key, value in settings.items():
        kind = TUNABLE.get(key)
        if kind is None:
            raise DataFormatError(
                path, f"unknown estimator setting {key!r}; expected one of {sorted(TUNABLE)}"
            )
        ok = isinstance(value, kind) or (kind is float and isinstance(value, int))
        if not ok or isinstance(value, bool):
            raise DataFormatError(
                path, f"{key} must be a {kind.__name__}, got {type(value).__name__} {value!r}"
            )
        out[key] = kind(value)
    return out


def write_settings(field_dir: str | Path, settings: dict[str, Any], **record: Any) -> Path:
    """Write ``field_dir/estimator.json`` atomically with ``settings`` and the provenance
    ``record`` (e.g. ``chosen_on``, ``metric``, ``candidates``); returns the path."""

    unknown = sorted(set(settings) - set(TUNABLE))
    if unknown:
        raise DataFormatError(Path(field_dir), f"unknown estimator settings {unknown}")
    path = Path(field_dir) / SETTINGS_FILE
    atomic_write_text(path, json.dumps({"settings": settings, **record}, indent=1) + "\n")
    return path
