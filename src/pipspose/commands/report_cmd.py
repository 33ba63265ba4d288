"""``pipspose report RUN``: the self-contained HTML report of a trained run
(:func:`pipspose.viz.report.write_report`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from pipspose.pretrained import run_arg
from pipspose.utils.device import device_arg


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``pipspose report``."""
    p = sub.add_parser(
        "report",
        help="write a self-contained HTML report of a run (curves, metrics, overlays, 3-D)",
        description=(
            "One HTML file that opens offline: training curves of every stage, the metric "
            "tables of every `pipspose eval synth --json-out RUN/eval/NAME.json` summary "
            "side by side with per-subset bars, overlays of the first test frames (estimate "
            "green, ground truth blue) and an interactive 3-D view of the PIPS-C / PIPS-S "
            "points with the student's 2-sigma ellipsoids. The figures are also written as "
            "PNG beside the page. Missing parts are notes in the page."
        ),
    )
    p.add_argument("run", type=run_arg, metavar="RUN", help="run folder (pipspose train all --out)")
    p.add_argument(
        "--data",
        type=Path,
        default=None,
        metavar="DIR",
        help="NOCS-layout test data for the gallery (default: the run's run_config.json data)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="F",
        help="HTML file, or a folder for index.html (default: RUN/report/index.html)",
    )
    p.add_argument("--frames", type=int, default=6, metavar="N", help="test frames in the gallery")
    p.add_argument(
        "--device", default="cpu", type=device_arg, help="torch device of the estimator (cpu, cuda)"
    )
    p.set_defaults(func=_report)


def _report(args: argparse.Namespace) -> int:
    from pipspose.errors import InputError
    from pipspose.viz.report import write_report

    if args.frames < 0:
        raise InputError(f"--frames must be >= 0, got {args.frames}")
    out = write_report(
        args.run, out=args.out, data=args.data, frames=args.frames, device=args.device
    )
    print(f"report: {out}")
    return 0
