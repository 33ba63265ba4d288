"""``pipspose train teacher|sampler|student|all``: the argument shell over
:func:`pipspose.runs.train.run_training` (which imports torch, so it is imported only
when the command runs)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from pipspose.configs.rgb_inputs import RGB_INPUTS
from pipspose.configs.run_presets import RUN_PRESETS, STRATEGIES, TRAIN_WHAT
from pipspose.errors import InputError
from pipspose.utils.device import device_arg

__all__ = ["add_parser"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``pipspose train``."""
    p = sub.add_parser(
        "train",
        help="train the teacher, the PIPS sampler and the student (per category)",
        description="Train the PIPS stages into RUN. Rerunning resumes: finished stages "
        "are skipped, interrupted ones continue from their last checkpoint.",
    )
    p.add_argument(
        "what",
        choices=(*TRAIN_WHAT, "settings"),
        help="which stage(s) to run; 'settings' lists every --set key of the preset with "
        "its type, value and meaning",
    )
    p.add_argument("--preset", choices=sorted(RUN_PRESETS), default="tiny", help="run size")
    p.add_argument("--data", type=Path, default=None, help="dataset root (required)")
    p.add_argument("--out", type=Path, default=None, help="run folder (required)")
    p.add_argument("--category", action="append", default=None, help="category (repeatable)")
    p.add_argument("--device", default="cpu", type=device_arg, help="cpu | cuda | cuda:N")
    p.add_argument("--max-steps", type=int, default=None, help="cap every stage's steps")
    p.add_argument(
        "--strategy", choices=STRATEGIES, default=None, help="student query strategy (ablation)"
    )
    p.add_argument(
        "--uncertainty",
        choices=("anisotropic", "scalar", "none"),
        default=None,
        help="student uncertainty head and loss (ablation)",
    )
    p.add_argument(
        "--backbone", choices=("so3", "gcn3d", "vn"), default=None, help="student encoder"
    )
    p.add_argument(
        "--val-data",
        type=Path,
        default=None,
        help="dataset root whose test_* splits validate every field stage while it trains "
        "(coord_rms and a quick 5deg5cm in the stage's log and TensorBoard); use data "
        "generated with another --seed than the data you test on",
    )
    p.add_argument(
        "--rgb", choices=RGB_INPUTS, default=None, help="RGB input of the fields (default: none)"
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="change any setting of the preset, nested ones by a dotted path "
        "(field.group=O, student.max_steps=4000, sampler.rho=0.2, occlusion_prob=0.4; "
        "tuples as 16,32,32); repeatable, applied after the other flags; "
        "`pipspose train settings --preset P` lists the keys",
    )
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from pipspose.configs.overrides import apply_overrides, setting_rows

    if args.what == "settings":
        from pipspose.configs.run_presets import run_preset

        cfg = apply_overrides(run_preset(args.preset), args.overrides)
        for key, kind, value, doc in setting_rows(cfg):
            print(f"{key:<28} {kind:<18} {value:<22} {doc}")
        return 0
    missing = [f for f, v in (("--data", args.data), ("--out", args.out)) if v is None]
    if missing:
        raise InputError(f"pipspose train {args.what} needs {' and '.join(missing)}")
    from pipspose.runs.train import resolve_config, run_training

    cfg = resolve_config(args.preset, args.data, args.category, args.max_steps)
    changes = {
        k: v
        for k, v in (
            ("student_strategy", args.strategy),
            ("student_uncertainty", args.uncertainty),
            ("student_backbone", args.backbone),
            ("val_data", None if args.val_data is None else str(args.val_data.resolve())),
        )
        if v is not None
    }
    if changes:
        cfg = cfg.replace(**changes)
    if args.rgb is not None:
        cfg = cfg.with_rgb(args.rgb)
    cfg = apply_overrides(cfg, args.overrides)
    rows = run_training(cfg, args.what, args.out, args.device, progress=not args.no_progress)
    if os.environ.get("RANK", "0") != "0":  # under torchrun rank 0 alone reports
        return 0
    for r in rows:
        extra = ""
        if "last_losses" in r and "loss" in r["last_losses"]:
            extra = f"  loss {r['last_losses']['loss']:.4g}  {r['steps_per_s']:.2f} steps/s"
        if r.get("query_positive_fraction") is not None:
            extra = f"  positive fraction {r['query_positive_fraction']:.3f} of queries"
        if "points_per_object" in r:
            extra = f"  {r['points_per_object']:.1f} points/object"
        if r.get("skipped") and "steps" in r:
            extra = f"  finished earlier (step {r['steps']}), skipped"
        elif r.get("skipped"):
            extra += "  (read from the run folder)"
        print(f"{r['category']:>12} {r['stage']:<22} {r['wall_s']:8.1f} s{extra}")
    print(f"run folder: {args.out}")
    return 0
