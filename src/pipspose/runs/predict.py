"""The ``pipspose predict`` pipeline below the CLI: validate every frame, then estimate
each one and write its record (``OUT/<name>.json``), overlay (``OUT/<name>_overlay.png``)
and, optionally, a BOP19 CSV row.

The command (:mod:`pipspose.commands.predict_cmd`) parses and checks its flags and
calls :func:`predict_frames`; frames are :class:`pipspose.pose.frame_files.FrameFiles`.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipspose.evaluation.bop_results import write_bop_results
from pipspose.pose.api import Prediction, predict_frame, run_min_points
from pipspose.pose.estimator import PoseEstimator
from pipspose.pose.frame_files import FrameFiles
from pipspose.pose.inputs import check_valid_points, load_frame
from pipspose.utils.atomic import atomic_write_bytes, atomic_write_json

__all__ = ["BopTarget", "FrameInputs", "predict_frames", "summary_line"]


@dataclass(frozen=True)
class FrameInputs:
    """How every frame's files are read (:func:`pipspose.pose.inputs.load_frame`)."""

    camera: Path
    """Intrinsics JSON."""
    depth_scale: float | None = None
    """Metres per stored depth unit (``None``: integer = mm, float = m)."""
    instance: int | None = None
    """Object id in an id mask (``None``: any non-zero pixel)."""
    depth_encoding: str = "raw"
    """``"raw"`` or ``"nocs_camera"``."""


@dataclass(frozen=True)
class BopTarget:
    """Where BOP19 CSV rows go and the ids they carry."""

    csv: Path
    scene_id: int
    obj_id: int
    im_id: int | None = None
    """The image id of a single frame (``None``: each frame's integer name)."""


def save_png(path: Path, image: np.ndarray) -> None:
    """Write an ``(H, W, 3)`` uint8 image as PNG, atomically."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())


def summary_line(pred: Prediction, json_path: Path) -> str:
    """The one-line report of one frame's estimate."""
    t = ", ".join(f"{v:+.3f}" for v in pred.t)
    size = " x ".join(f"{v:.3f}" for v in pred.size)
    rstd, tstd = float(np.max(pred.rot_std_deg)), float(np.max(pred.trans_std_m)) * 100
    cal = "calibrated" if pred.cov_calibrated else "raw"
    return (
        f"{pred.name}: {pred.category} t=({t}) m size {size} m, std <= {rstd:.1f} deg / "
        f"{tstd:.1f} cm ({cal}), PIPS-S {pred.num_pips_s}/{pred.num_pips_c} ({pred.query_source}), "
        f"{pred.timings['total'] * 1000:.0f} ms -> {json_path}"
    )


def predict_frames(
    est: PoseEstimator,
    frames: list[FrameFiles],
    inputs: FrameInputs,
    category: str,
    out: Path,
    provenance: dict,
    bop: BopTarget | None = None,
    report: Callable[[str], None] = print,
    cli: bool = False,
) -> list[Prediction]:
    """Validate all ``frames``, then estimate and write each one.

    Args:
        est: the estimator (its ``config.seed`` seeds every frame alike, so a frame's
            result does not depend on the other frames).
        frames: the matched files.
        inputs: how the files are read.
        category: the category name written into each record.
        out: output folder.
        provenance: extra ``inputs`` entries of each record (run, student, ...).
        bop: also write BOP19 rows there.
        report: called with each frame's :func:`summary_line` (and the CSV line).
        cli: errors name the command's flags instead of keyword arguments.
    Returns:
        One :class:`Prediction` per frame.
    """
    need = run_min_points(est)
    for f in frames:  # validate every frame before computing any
        frame = load_frame(
            f.rgb, f.depth, f.mask, inputs.camera, inputs.depth_scale, inputs.instance, f.name,
            depth_encoding=inputs.depth_encoding, cli=cli,
        )  # fmt: skip
        check_valid_points(frame, need)
    preds, rows = [], []
    for f in frames:
        pred = predict_frame(
            est, f.rgb, f.depth, f.mask, inputs.camera, inputs.depth_scale, inputs.instance,
            name=f.name, category=category, depth_encoding=inputs.depth_encoding, cli=cli,
        )  # fmt: skip
        record = pred.to_dict()
        record["inputs"] = {
            "rgb": str(f.rgb), "depth": str(f.depth), "mask": str(f.mask),
            "camera": str(inputs.camera), "instance": inputs.instance,
            "depth_scale": inputs.depth_scale, "depth_encoding": inputs.depth_encoding,
            **provenance,
        }  # fmt: skip
        json_path = out / f"{f.name}.json"
        atomic_write_json(json_path, record)
        save_png(out / f"{f.name}_overlay.png", pred.overlay())
        report(summary_line(pred, json_path))
        preds.append(pred)
        if bop is not None:
            im_id = bop.im_id if bop.im_id is not None else int(f.name)
            rows.append(pred.bop_estimate(bop.scene_id, im_id, bop.obj_id))
    if bop is not None:
        write_bop_results(bop.csv, rows)
        report(f"BOP19 rows ({len(rows)}, NOCS canonical frame, mm) -> {bop.csv}")
    return preds
