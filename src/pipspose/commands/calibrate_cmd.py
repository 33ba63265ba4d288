"""``pipspose calibrate --run RUN --data DIR --split S``: fit the pose covariance's
calibration factor on a held-out split and store it beside the student checkpoint
(:mod:`pipspose.pose.calibration`).

Every asymmetric object of the split is estimated with the raw covariance (factor 1,
whatever file is there); the factor that puts 68.27 % of the true errors inside the
1-sigma region is written to ``RUN/<category>/<student>/calibration.json``. From then
on ``PoseEstimator.from_run``, ``pipspose predict``, ``eval`` and ``demo`` report
``k * covariance`` and say so (``cov_scale``, ``cov_calibrated``). Use a split that the
evaluation does not use (``eval synth`` flags an evaluated split the factor was fitted
on); the training split gives too small a factor, since the student has seen it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipspose.errors import InputError
from pipspose.utils.device import device_arg


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``pipspose calibrate``."""
    p = sub.add_parser(
        "calibrate",
        help="fit the pose covariance's calibration factor on a held-out split",
        description=(
            "Estimate every object of --split with the run's estimator, fit the one "
            "factor k that gives the pose covariance nominal 1-sigma coverage on their "
            "true errors, and write it to RUN/<category>/<student>/calibration.json, "
            "which every later predict / eval / demo of the run applies. Objects with a "
            "symmetry axis are left out (their rotation about it is undefined)."
        ),
    )
    p.add_argument("--run", required=True, type=Path, metavar="RUN", help="trained run folder")
    # not run_arg: calibrating writes into the run, and the shipped one is read-only
    p.add_argument("--data", required=True, type=Path, metavar="DIR", help="dataset folder")
    p.add_argument(
        "--split",
        required=True,
        nargs="+",
        metavar="S",
        help="held-out split(s) of DIR (CAMERA/<S>, or a folder such as Real/val)",
    )
    p.add_argument("--category", nargs="+", default=None, help="categories (default: all trained)")
    p.add_argument("--student", default="student", metavar="NAME", help="field folder")
    p.add_argument(
        "--device", default="cpu", type=device_arg, help="torch device (cpu, cuda, cuda:1)"
    )
    p.add_argument("--batch-size", type=int, default=8, help="objects per estimator call")
    p.add_argument("--seed", type=int, default=0, help="point subsampling seed")
    p.add_argument(
        "--dry-run", action="store_true", help="print the factors, write no calibration.json"
    )
    p.set_defaults(func=run_calibrate)


def run_calibrate(args: argparse.Namespace) -> int:
    """``pipspose calibrate``."""
    from pipspose.pose.calibration import (
        MIN_CALIBRATION,
        calibration_record,
        write_calibration,
    )
    from pipspose.runs.evaluate import asymmetric_d2, estimate_synth, estimator_key

    if args.batch_size < 1:
        raise InputError(f"--batch-size must be >= 1, got {args.batch_size}")
    # cov_scale=1: fit on the raw covariance, whatever calibration.json is there
    ests, results, _ = estimate_synth(
        args.run, args.data, args.split, args.student, args.category, args.device,
        args.batch_size, args.seed, cov_scale=1.0,
    )  # fmt: skip
    records, short, symmetric = {}, [], []
    for cat in ests:
        mine = [r for r in results if estimator_key(r.sample) == cat]
        if mine and all(r.sample.symmetry.axis is not None for r in mine):
            symmetric.append(cat)  # e.g. bottle, bowl, can: no rotation error to calibrate
            continue
        d2 = asymmetric_d2(mine)
        if d2.size < MIN_CALIBRATION:
            short.append(f"{cat} ({d2.size})")
            continue
        ckpt = args.run / cat / args.student / "checkpoint.pt"
        records[cat] = calibration_record(d2, ckpt, list(args.split), args.data)
    if short:
        raise InputError(
            f"too few asymmetric objects with an estimate in --split {args.split} for "
            f"{', '.join(short)}: need >= {MIN_CALIBRATION} each (objects with a symmetry "
            "axis do not count); nothing was written"
        )
    if symmetric:
        print(f"not calibrated (every object has a symmetry axis): {', '.join(symmetric)}")
    if not records:
        raise InputError(
            f"no category of {sorted(ests)} had an asymmetric object in --split {args.split}; "
            "nothing was written"
        )
    print(f"{'category':<12}{'n':>5}{'k':>10}   1sigma raw -> k   2sigma raw -> k   2-fold")
    for cat, rec in records.items():
        raw, cal, cf = rec["raw"], rec["calibrated_in_sample"], rec["crossfit_2fold"]
        print(
            f"{cat:<12}{rec['count']:>5}{rec['cov_scale']:>10.4g}   "
            f"{raw['coverage_1sigma']:.2f} -> {cal['coverage_1sigma']:.2f}      "
            f"{raw['coverage_2sigma']:.2f} -> {cal['coverage_2sigma']:.2f}      "
            f"{cf['coverage_1sigma']:.2f} / {cf['coverage_2sigma']:.2f}"
        )
        if not args.dry_run:
            print(f"  wrote {write_calibration(args.run / cat / args.student, rec)}")
    print("(nominal: 1sigma 0.68, 2sigma 0.95; 2-fold: coverage with k fitted on the other half)")
    return 0
