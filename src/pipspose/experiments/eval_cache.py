"""The experiments' evaluation caches: what a cached summary is keyed by.

An experiment page evaluates each trained student on the test splits once and stores the
summary in ``RUN/eval/exp_*.json``. A stored summary is reused only when its key equals
the current one. The key names everything that can change the numbers:

- the data folder (and its test frame counts, when ``--test-frames`` grew it);
- the student checkpoints' (and calibration files') modification times, and the
  samplers' (``sampler/``, ``sampler_no_c/``) of the student's categories;
- the settings of the evaluation (splits, estimator overrides, perturbations);
- the **code** that estimates and scores a pose: a SHA-1 over the sources in
  :data:`ESTIMATION_SOURCES`, so a page made after an estimation or metric change is
  computed again instead of showing the numbers of the old code.
"""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path
from typing import Any

import pipspose
from pipspose.experiments.frame_counts import grown_split_frames
from pipspose.pose.calibration import CALIBRATION_FILE
from pipspose.training.stages import SAMPLER_FOLDERS

#: Package parts (folders or files, relative to the package root) whose code runs in an
#: evaluation: loading the test frames, the networks, pose fitting, the metrics.
#: Training code is not listed: a change there changes the checkpoints, hence their mtimes.
ESTIMATION_SOURCES: tuple[str, ...] = (
    "analysis", "data", "evaluation", "geometry", "models", "nn", "pose", "render",
    "utils", "runs/evaluate.py", "runs/eval_export.py", "runs/eval_bounds.py",
    "runs/object_result.py",
)  # fmt: skip


@functools.lru_cache(maxsize=4)
def code_fingerprint(root: str | None = None) -> str:
    """SHA-1 (12 hex digits) of the ``*.py`` sources of :data:`ESTIMATION_SOURCES` under
    ``root`` (default: the installed package), over their relative paths and bytes."""
    base = Path(root) if root is not None else Path(pipspose.__file__).parent
    files: list[Path] = []
    for part in ESTIMATION_SOURCES:
        p = base / part
        files.extend(sorted(p.rglob("*.py")) if p.is_dir() else [p] if p.is_file() else [])
    h = hashlib.sha1()
    for f in sorted(set(files)):
        h.update(f.relative_to(base).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def student_eval_key(
    run: Path, data: Path, student: str, categories: list[str], **settings: Any
) -> dict[str, Any]:
    """The cache key of evaluating the student ``student`` of ``run`` (its
    ``categories``) on ``data`` with ``settings`` (JSON-able values, e.g.
    ``splits=[...]``, ``overrides={...}``, ``noise_cm=0.5``)."""

    run, data = Path(run), Path(data)
    key: dict[str, Any] = {"data": str(data.resolve())}
    key.update(settings)
    key["mtimes"] = [(run / c / student / "checkpoint.pt").stat().st_mtime_ns for c in categories]
    # The sampler picks the P_S points a PIPS student is queried at (sampler_no_c/: the
    # w/o-PIPS-C student's); a retrained sampler changes the numbers of an unchanged field.
    samplers = [run / c / s / "checkpoint.pt" for c in categories for s in SAMPLER_FOLDERS]
    key["sampler_mtimes"] = [p.stat().st_mtime_ns if p.is_file() else None for p in samplers]
    cal = [run / c / student / CALIBRATION_FILE for c in categories]
    if any(p.is_file() for p in cal):
        key["calibration_mtimes"] = [p.stat().st_mtime_ns if p.is_file() else None for p in cal]
    grown = grown_split_frames(data)
    if grown is not None:  # a test set grown by --test-frames (its folder path is unchanged)
        key["test_frames"] = grown
    key["code"] = code_fingerprint()
    return key


def cached_summary(cache: Path, key: dict[str, Any]) -> Any:
    """The ``summary`` stored in ``cache`` when its ``key`` equals ``key`` (an
    unreadable or stale cache file counts as a miss), else ``None``."""
    if not cache.is_file():
        return None
    try:
        old = json.loads(cache.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(old, dict) or old.get("key") != json.loads(json.dumps(key)):
        return None
    return old.get("summary")
