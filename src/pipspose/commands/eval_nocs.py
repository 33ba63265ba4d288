"""``pipspose eval nocs``: NOCS category-level mAP of a result file or folder."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from pipspose.errors import InputError
from pipspose.utils.atomic import atomic_write_text

log = logging.getLogger(__name__)


def add_parser(evsub: argparse._SubParsersAction) -> None:
    """Register ``nocs`` under ``pipspose eval``."""
    p = evsub.add_parser(
        "nocs",
        help="NOCS mAP (3D IoU, degree/cm) of category-level pose results",
        description=(
            "Score NOCS-format results (a .json list of per-image records, a .pkl of the same, "
            "or a folder of results_*.pkl) with the NOCS / SPD protocol: per-class VOC AP at "
            "3D IoU 25/50/75 and 5deg2cm, 5deg5cm, 10deg2cm, 10deg5cm, 10deg10cm, and their "
            "mean over bottle, bowl, camera, can, laptop, mug. Values are fractions in [0, 1]."
        ),
    )
    p.add_argument(
        "results",
        nargs="?",
        default=None,
        metavar="RESULTS",
        help="result file (.json, .pkl) or folder of results_*.pkl",
    )
    p.add_argument(
        "--iou",
        choices=("legacy", "corrected"),
        default="legacy",
        help="3D IoU variant: legacy reproduces published numbers (default), corrected "
        "uses true axis-aligned boxes",
    )
    p.add_argument(
        "--no-matches-for-pose",
        action="store_true",
        help="pose AP over every prediction and ground truth, instead of only those "
        "matched at IoU 0.1 (the standard setting)",
    )
    p.add_argument(
        "--grid",
        choices=("spd", "nocs"),
        default="spd",
        help="threshold grid: spd (deg 0..60, cm 0..10 step 0.5; default) or nocs "
        "(deg and cm 5/10/15; no 2 cm column)",
    )
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="allow reading .pkl results (pickles can execute code when loaded)",
    )
    p.add_argument("--json-out", default=None, metavar="F", help="also write every AP here")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    from pipspose.commands import eval_run

    # Instead of RESULTS: estimate a trained run on NOCS-layout data, write, then score.
    eval_run.add_common(p, required=False)
    p.add_argument("--split", nargs="+", default=None, help="subsets of --data (with --run)")
    p.add_argument(
        "--results-out", default=None, metavar="F",
        help="with --run: where to write the results JSON (RUN/eval/nocs_results.json)",
    )  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Read (or, with ``--run``, estimate and write), score, print; optionally write JSON."""
    from pipspose.evaluation.nocs_map import compute_nocs_map
    from pipspose.evaluation.nocs_map_report import format_table, result_to_json
    from pipspose.evaluation.nocs_results import read_results

    if getattr(args, "run", None) is not None or getattr(args, "data", None) is not None:
        if args.results is not None:
            raise InputError("give either RESULTS or --run RUN --data DIR, not both")
        from pipspose.runs.eval_export import predict_nocs

        args.results = str(predict_nocs(args))
    if args.results is None:
        raise InputError(
            "missing RESULTS: usage: pipspose eval nocs RESULTS [--iou legacy|corrected] "
            "[--grid spd|nocs] [--no-matches-for-pose] [--trust-pickle] [--json-out F], "
            "or pipspose eval nocs --run RUN --data DIR"
        )
    results = read_results(args.results, trust_pickle=args.trust_pickle)
    log.info("read %d images from %s", len(results), args.results)
    r = compute_nocs_map(
        results,
        iou_variant=args.iou,
        grid=args.grid,
        use_matches_for_pose=not args.no_matches_for_pose,
        progress=args.progress,
    )
    print(format_table(r))
    if args.json_out:
        text = json.dumps(result_to_json(r, str(args.results)), indent=1, allow_nan=False)
        atomic_write_text(Path(args.json_out), text + "\n")
        log.info("wrote %s", args.json_out)
    return 0
