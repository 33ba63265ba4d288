"""``pipspose eval synth``: the argument shell over
:func:`pipspose.runs.evaluate.evaluate_synth`, and the options every ``--run``
evaluation shares (``eval nocs|bop --run`` too). The pipeline imports torch, so it is
imported only when a command runs."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from pipspose.configs.synth_presets import TEST_SPLITS
from pipspose.pose.settings import QUERY_CHOICES
from pipspose.pretrained import run_arg
from pipspose.utils.device import device_arg

__all__ = ["add_common", "add_parser", "run_synth"]

log = logging.getLogger(__name__)


def run_synth(args: argparse.Namespace) -> int:
    """``pipspose eval synth``."""
    from pipspose.runs.eval_bounds import summary_lines
    from pipspose.runs.evaluate import estimator_overrides, evaluate_synth

    overrides = estimator_overrides(args)
    # no --student: each category's default field (its field_choice.json, else student)
    payload = evaluate_synth(
        Path(args.run),
        Path(args.data),
        args.student,
        args.category,
        args.split,
        args.device,
        args.batch_size,
        args.seed,
        args.progress,
        **overrides,
    )
    for line in summary_lines(payload):
        print(line)
    if args.json_out:
        from pipspose.utils.atomic import atomic_write_text

        text = json.dumps(payload, indent=1, allow_nan=False)
        atomic_write_text(Path(args.json_out), text + "\n")
        log.info("wrote %s", args.json_out)
    return 0


def add_common(p: argparse.ArgumentParser, required: bool) -> None:
    """The options every ``--run`` evaluation shares."""
    p.add_argument(
        "--run",
        required=required,
        default=None,
        type=run_arg,
        metavar="RUN",
        help="trained run folder, or 'pretrained' (the shipped model)",
    )
    p.add_argument("--data", required=required, default=None, metavar="DIR", help="dataset folder")
    p.add_argument("--category", nargs="+", default=None, help="categories (default: all trained)")
    p.add_argument(
        "--device", default="cpu", type=device_arg, help="torch device (cpu, cuda, cuda:1)"
    )
    p.add_argument("--batch-size", type=int, default=8, help="objects per estimator call")
    p.add_argument("--seed", type=int, default=0, help="point subsampling seed")
    p.add_argument("--ransac-iters", type=int, default=0, help="override RANSAC hypotheses")
    p.add_argument(
        "--student",
        default=None,
        metavar="NAME",
        help="field folder to evaluate: student (default; teacher in a run without "
        "students, such as pretrained) or a baseline such as field_dense",
    )
    p.add_argument(
        "--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
        help="any estimator setting (pipspose.pose.estimator.EstimatorConfig, e.g. "
        "ransac_threshold=0.05, num_dense_queries=2048, refine_iters=10); repeatable, "
        "applied over the run's estimator.json and the flags above",
    )  # fmt: skip
    p.add_argument(
        "--queries", choices=QUERY_CHOICES, default=None,
        help="where the field is queried at test time (default: what its training "
        "strategy implies: pips for PIPS students, dense for field_dense, observed for "
        "field_observed / field_near_surface); another value cross-evaluates a field",
    )  # fmt: skip


def add_parser(evsub: argparse._SubParsersAction) -> None:
    """Register ``synth`` under ``pipspose eval``."""
    p = evsub.add_parser(
        "synth",
        help="ShapeNet-C metrics of a trained run on the synthetic benchmark",
        description=(
            "Estimate every object of the synthetic benchmark's test subsets with the run's "
            "PIPS estimator and report mean/median rotation (deg) and translation (cm) "
            "errors, 5deg and 5deg5cm accuracy, PIPS point counts and latency, beside an "
            "oracle row (ground-truth coordinates through the same fit) and a centroid row "
            "(translation only), the field's coordinate RMS at the observed points "
            "(coord_rms) and a 'broken' verdict when the learned translation median is not "
            "below the centroid's."
        ),
    )
    add_common(p, required=True)
    p.add_argument("--split", nargs="+", default=None, help=f"subsets (default: {TEST_SPLITS})")
    p.add_argument("--json-out", default=None, metavar="F", help="write the summary JSON here")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    p.set_defaults(func=run_synth)
