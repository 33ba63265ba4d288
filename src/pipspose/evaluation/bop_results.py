"""BOP19 results files: CSV with header ``scene_id,im_id,obj_id,score,R,t,time``.

``R`` holds 9 numbers row-major, ``t`` 3 numbers in millimetres, both space-separated;
``time`` is the per-image run time in seconds, negative when unknown (BOP challenge
``docs/bop_challenge_2019.md``). As in the toolkit, the header line is optional, and every
estimate of one image must report the same time (within 1 ms).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipspose.data.bop_io import ROTATION_TOL, atomic_write_bytes
from pipspose.errors import DataFormatError

__all__ = [
    "BOP_RESULTS_HEADER",
    "BopEstimate",
    "read_bop_results",
    "write_bop_results",
    "format_bop_results",
    "average_time_per_image",
]

BOP_RESULTS_HEADER = "scene_id,im_id,obj_id,score,R,t,time"
_COLUMNS = BOP_RESULTS_HEADER.split(",")


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class BopEstimate:
    """One row of a BOP19 results file: ``x_cam = R @ x_model + t``, ``R`` (3, 3), ``t``
    (3,) mm (the estimator's batch output is :class:`pipspose.pose.estimator.PoseEstimate`;
    :meth:`pipspose.pose.api.Prediction.bop_estimate` makes one of these)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0


def _fmt(x: float) -> str:
    # repr round-trips a float64 exactly, so write -> read is lossless.
    return repr(float(x))


def format_bop_results(estimates: Iterable[BopEstimate]) -> str:
    """The CSV text of ``estimates`` (header included).

    >>> e = BopEstimate(1, 3, 5, 0.9, np.eye(3), np.array([0.0, 0.0, 500.0]), 0.25)
    >>> print(format_bop_results([e]))
    scene_id,im_id,obj_id,score,R,t,time
    1,3,5,0.9,1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0,0.0 0.0 500.0,0.25
    """
    lines = [BOP_RESULTS_HEADER]
    for e in estimates:
        R = " ".join(_fmt(v) for v in np.asarray(e.R, dtype=np.float64).reshape(9))
        t = " ".join(_fmt(v) for v in np.asarray(e.t, dtype=np.float64).reshape(3))
        lines.append(
            f"{int(e.scene_id)},{int(e.im_id)},{int(e.obj_id)},{_fmt(e.score)},{R},{t},"
            f"{_fmt(e.time)}"
        )
    return "\n".join(lines)


def write_bop_results(path: str | os.PathLike[str], estimates: Sequence[BopEstimate]) -> None:
    """Write ``estimates`` as a BOP19 results CSV (atomic: temporary file + rename)."""
    atomic_write_bytes(path, (format_bop_results(estimates) + "\n").encode("ascii"))


def _parse_int(path: Path, line_no: int, col: str, s: str) -> int:
    try:
        return int(s.strip())
    except ValueError:
        raise DataFormatError(
            path, f"line {line_no}, column {col}: expected an integer, got {s.strip()!r}"
        ) from None


def _parse_floats(path: Path, line_no: int, col: str, s: str, n: int) -> np.ndarray:
    parts = s.split()
    if len(parts) != n:
        raise DataFormatError(
            path,
            f"line {line_no}, column {col}: has {len(parts)} numbers, expected {n} space-separated",
        )
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise DataFormatError(
            path, f"line {line_no}, column {col}: expected numbers, got {s.strip()!r}"
        ) from None
    if not all(math.isfinite(v) for v in vals):
        raise DataFormatError(path, f"line {line_no}, column {col}: NaN or inf in {s.strip()!r}")
    return np.asarray(vals, dtype=np.float64)


def read_bop_results(path: str | os.PathLike[str]) -> list[BopEstimate]:
    """Read a BOP19 results CSV; malformed rows raise :class:`DataFormatError` naming
    the line number and the column. Blank lines are skipped."""
    p = Path(path)
    if not p.is_file():
        raise DataFormatError(p, "results file not found")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise DataFormatError(p, f"not UTF-8 text: {err}") from None
    out: list[BopEstimate] = []
    times: dict[tuple[int, int], float] = {}
    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or (line_no == 1 and line.replace(" ", "") == BOP_RESULTS_HEADER):
            continue
        cells = line.split(",")
        if len(cells) != len(_COLUMNS):
            raise DataFormatError(
                p,
                f"line {line_no}: has {len(cells)} comma-separated columns, expected "
                f"{len(_COLUMNS)} ({BOP_RESULTS_HEADER})",
            )
        scene_id, im_id, obj_id = (
            _parse_int(p, line_no, c, s) for c, s in zip(_COLUMNS[:3], cells[:3])
        )
        score = _parse_floats(p, line_no, "score", cells[3], 1)[0]
        R = _parse_floats(p, line_no, "R", cells[4], 9).reshape(3, 3)
        t = _parse_floats(p, line_no, "t", cells[5], 3)
        time = _parse_floats(p, line_no, "time", cells[6], 1)[0]
        ortho = float(np.abs(R.T @ R - np.eye(3)).max())
        if ortho > ROTATION_TOL or np.linalg.det(R) < 0:
            raise DataFormatError(
                p,
                f"line {line_no}, column R: not a rotation (|R^T R - I| = {ortho:.3g}, "
                f"det = {np.linalg.det(R):.3g}); expected 9 numbers of a rotation, row-major",
            )
        key = (scene_id, im_id)
        if key in times and abs(times[key] - time) > 1e-3:
            raise DataFormatError(
                p,
                f"line {line_no}, column time: {time} differs from {times[key]} given "
                f"earlier for scene {scene_id} image {im_id} (one run time per image)",
            )
        times.setdefault(key, float(time))
        out.append(BopEstimate(scene_id, im_id, obj_id, float(score), R, t, float(time)))
    return out


def average_time_per_image(estimates: Sequence[BopEstimate]) -> float:
    """Mean run time over images, or -1.0 when any estimate's time is negative (unknown).

    >>> average_time_per_image([BopEstimate(1, 0, 1, 1.0, np.eye(3), np.zeros(3), 0.5)])
    0.5
    """
    times: dict[tuple[int, int], float] = {}
    for e in estimates:
        if e.time < 0:
            return -1.0
        times.setdefault((e.scene_id, e.im_id), e.time)
    return float(np.mean(list(times.values()))) if times else -1.0
