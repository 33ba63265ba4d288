"""``pipspose predict``: pose, size and uncertainty of one object in your own RGB-D frames.

``--rgb``, ``--depth`` and ``--mask`` are files, or directories of frames matched by
file stem (a role suffix such as ``_color``, ``_depth`` or ``_mask`` is ignored, so
``0001_color.png``, ``0001_depth.png`` and ``0001_mask.png`` are one frame ``0001``);
a file given beside directories (one mask, say) is used for every frame. Every frame is
validated (:mod:`pipspose.pose.inputs`) before the first one is estimated. Per frame
the command writes ``OUT/<name>.json`` (:meth:`pipspose.pose.api.Prediction.to_dict`)
and ``OUT/<name>_overlay.png``, prints a one-line summary, and optionally appends a
row to a BOP19 CSV.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from pipspose.errors import InputError
from pipspose.pose.frame_files import FrameFiles, match_frames
from pipspose.pretrained import PRETRAINED, default_field, field_choice, pretrained_dir, run_arg
from pipspose.utils.device import device_arg

log = logging.getLogger(__name__)

__all__ = ["add_parser", "run_predict"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``pipspose predict``."""
    p = sub.add_parser(
        "predict",
        help="pose, size and uncertainty of an object in your own RGB-D frame(s)",
        description=(
            "Estimate the 6D pose, metric box and pose covariance of one object from an "
            "RGB image, a registered depth image, an object mask and the camera "
            "intrinsics. Inputs are validated first; each problem is one line saying "
            "what is wrong and how to fix it (exit status 2)."
        ),
    )
    inputs = (
        ("--rgb", "colour image (8-bit) or a directory"),
        ("--depth", "depth: 16-bit PNG/TIFF in mm, float32 TIFF/.npy in metres, or a directory"),
        ("--mask", "object mask (non-zero = object; see --instance) or a directory"),
        ("--camera", 'intrinsics JSON: {"fx", "fy", "cx", "cy"} or {"K": 3x3}, pixels'),
    )
    for flag, text in inputs:
        p.add_argument(flag, type=Path, required=True, help=text)
    p.add_argument(
        "--run",
        type=run_arg,
        default=run_arg(PRETRAINED) if pretrained_dir().is_dir() else None,
        help="trained run folder, or 'pretrained' (the shipped cpu-preset model, the "
        "default: bottle, laptop, mug of the synthetic benchmark)",
    )
    p.add_argument(
        "--category", default=None, help="trained category (optional for one-category runs)"
    )
    p.add_argument("--out", type=Path, default=Path("pipspose_predict"), help="output folder")
    p.add_argument("--instance", type=int, default=None, help="object id in an id mask")
    p.add_argument(
        "--depth-scale",
        type=float,
        default=None,
        help="metres per stored depth unit (default: integer = mm, float = m)",
    )
    p.add_argument(
        "--depth-encoding",
        choices=("raw", "nocs_camera"),
        default="raw",
        help="raw: the stored values are the depth (default); nocs_camera: the NOCS "
        "CAMERA packing 256 G + R in mm (the synthetic benchmark's _depth.png)",
    )
    p.add_argument(
        "--device", default="cpu", type=device_arg, help="torch device (cpu, cuda, cuda:1)"
    )
    p.add_argument(
        "--threads",
        type=int,
        default=0,
        help="CPU threads for torch (0: keep the CLI's setting, i.e. `pipspose --threads N`, "
        "default 1, the fastest on a busy machine)",
    )
    p.add_argument(
        "--student",
        default=None,
        help="field folder (default: the category's field_choice.json, as the shipped "
        "run has; else student, or teacher in a run without students)",
    )
    p.add_argument("--seed", type=int, default=0, help="subsampling / RANSAC seed")
    p.add_argument("--bop-csv", type=Path, default=None, help="also write BOP19 CSV rows here")
    p.add_argument("--scene-id", type=int, default=None, help="BOP scene id (with --bop-csv)")
    p.add_argument("--im-id", type=int, default=None, help="BOP image id (default: the frame name)")
    p.add_argument("--obj-id", type=int, default=None, help="BOP object id (with --bop-csv)")
    p.set_defaults(func=run_predict)


def _check_args(args: argparse.Namespace, frames: list[FrameFiles]) -> None:
    if args.out.exists() and not args.out.is_dir():
        raise InputError(f"--out {args.out} is a file; give a folder for the outputs")
    if args.threads < 0:
        raise InputError(f"--threads must be >= 0 (0 = the CLI's setting), got {args.threads}")
    if args.instance is not None and not 0 <= args.instance < 2**16:
        raise InputError(f"--instance must be an id in 0..65535, got {args.instance}")
    if args.bop_csv is None:
        given = [f for f in ("scene_id", "im_id", "obj_id") if getattr(args, f) is not None]
        if given:
            raise InputError(f"--{given[0].replace('_', '-')} needs --bop-csv FILE")
        return
    for f in ("scene_id", "obj_id"):
        if getattr(args, f) is None:
            raise InputError(f"--bop-csv needs --{f.replace('_', '-')}")
    if args.im_id is not None and len(frames) > 1:
        raise InputError("--im-id is for one frame; with directories the frame names are ids")
    if args.im_id is None:
        bad = [f.name for f in frames if not f.name.isdigit()]
        if bad:
            raise InputError(
                f"--bop-csv needs an integer image id: pass --im-id, or name the frames by "
                f"id (frame names {bad[:3]} are not integers)"
            )


def run_predict(args: argparse.Namespace) -> int:
    """The command: validate everything, then estimate and write each frame.

    Subsampling and RANSAC are seeded per frame with ``--seed`` (the estimator's
    ``config.seed``, generators on the estimator's device), so a frame's result does not
    depend on the other frames."""
    from pipspose.pose.estimator import PoseEstimator
    from pipspose.pose.inputs import read_camera
    from pipspose.runs.predict import BopTarget, FrameInputs, predict_frames
    from pipspose.runs.run_folder import resolve_category

    frames = match_frames(args.rgb, args.depth, args.mask)
    _check_args(args, frames)
    read_camera(args.camera, cli=True)  # fail on a bad camera file before loading the networks
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if args.run is None:
        raise InputError("--run RUN is needed (this installation ships no pretrained run)")
    named = args.student
    category = resolve_category(args.run, args.category, named or default_field(args.run))
    args.student = named or default_field(args.run, category)
    choice = field_choice(args.run, category) if named is None else None
    if choice is not None:  # say which field the run's choice picked, and why
        print(f"{category}: using the {args.student} field: {choice.get('reason', '')}")
    est = PoseEstimator.from_run(
        args.run, category=category, device=args.device, student=args.student, seed=args.seed
    )
    if len(frames) > 1:
        log.info("%d frames; validating all before estimating", len(frames))
    bop = None
    if args.bop_csv is not None:
        bop = BopTarget(args.bop_csv, args.scene_id, args.obj_id, args.im_id)
    inputs = FrameInputs(args.camera, args.depth_scale, args.instance, args.depth_encoding)
    provenance = {"run": str(args.run), "student": args.student}
    predict_frames(
        est, frames, inputs, category, args.out, provenance, bop,
        report=lambda line: print(line, flush=True), cli=True,
    )  # fmt: skip
    return 0
