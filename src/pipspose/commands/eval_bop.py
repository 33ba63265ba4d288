"""``pipspose eval bop``: BOP19 average recall (VSD, MSSD, MSPD) of a results CSV."""

from __future__ import annotations

import argparse
import json
import logging
import math
from typing import TYPE_CHECKING, Any

from pipspose.errors import InputError
from pipspose.utils.atomic import atomic_write_bytes

if TYPE_CHECKING:  # the metric code imports torch: only when a command runs
    from pipspose.evaluation.bop_ar import BopScores

log = logging.getLogger(__name__)


def add_parser(evsub: argparse._SubParsersAction) -> None:
    """Register ``bop`` under ``pipspose eval``."""
    p = evsub.add_parser(
        "bop",
        help="BOP19 average recall (AR_VSD, AR_MSSD, AR_MSPD) of a results CSV",
        description=(
            "Score a BOP19 results CSV (scene_id,im_id,obj_id,score,R,t,time; mm) on a BOP "
            "dataset folder with the BOP Challenge 2019 protocol: VSD (delta 15 mm), MSSD, "
            "MSPD, AR = mean of the three average recalls. Recalls are fractions in [0, 1]."
        ),
    )
    p.add_argument(
        "--dataset",
        default=None,
        metavar="DIR",
        help="BOP dataset folder (models_eval/, <split>/<scene_id>/, test_targets_bop19.json)",
    )
    p.add_argument("--results", default=None, metavar="CSV", help="BOP19 results CSV")
    p.add_argument(
        "--targets",
        default=None,
        metavar="JSON",
        help="targets file (default: <dataset>/test_targets_bop19.json; if absent, every "
        "GT instance with visib_fract >= 0.1)",
    )
    p.add_argument("--split", default="test", help="split folder inside the dataset (test)")
    p.add_argument("--json-out", default=None, metavar="F", help="also write the scores here")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    from pipspose.commands import eval_run

    # Instead of --dataset/--results: estimate an instance-level run on --data, then score.
    eval_run.add_common(p, required=False)
    p.add_argument(
        "--results-out", default=None, metavar="F",
        help="with --run: where to write the CSV (RUN/eval/bop_results.csv)",
    )  # fmt: skip
    p.set_defaults(func=run)


def _fmt(x: float) -> str:
    return "nan" if math.isnan(x) else f"{x:.4f}"


def format_scores(s: BopScores) -> str:
    """A human-readable table of the headline numbers and per-threshold recalls."""
    from pipspose.evaluation.bop_ar import MSPD_THRESHOLDS, MSSD_THRESHOLDS, VSD_THRESHOLDS

    lines = [
        f"AR      {_fmt(s.ar)}",
        f"AR_VSD  {_fmt(s.ar_vsd)}",
        f"AR_MSSD {_fmt(s.ar_mssd)}",
        f"AR_MSPD {_fmt(s.ar_mspd)}",
        f"targets {s.n_targets}  estimates evaluated {s.n_estimates}  ignored {s.n_ignored}",
        "MSSD recall @ "
        + " ".join(f"{t:.2f}d:{_fmt(r)}" for t, r in zip(MSSD_THRESHOLDS, s.recalls_mssd)),
        "MSPD recall @ "
        + " ".join(f"{t:g}px:{_fmt(r)}" for t, r in zip(MSPD_THRESHOLDS, s.recalls_mspd)),
        "VSD recall (rows tau, columns theta " + " ".join(f"{t:.2f}" for t in VSD_THRESHOLDS) + ")",
    ]
    lines += [" ".join(_fmt(r) for r in row) for row in s.recalls_vsd]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Score (with ``--run``: estimate and write the CSV first), print, and optionally
    write JSON (atomically)."""
    from pipspose.evaluation.bop_ar import evaluate_bop19

    if args.run is not None or args.data is not None:
        if args.dataset is not None or args.results is not None:
            raise InputError("give either --dataset/--results or --run/--data, not both")
        from pipspose.runs.eval_export import predict_bop

        args.results = str(predict_bop(args))
        args.dataset = args.data
    if args.dataset is None or args.results is None:
        raise InputError(
            "usage: pipspose eval bop --dataset DIR --results CSV, or "
            "pipspose eval bop --run RUN --data DIR"
        )
    scores = evaluate_bop19(
        args.dataset, args.results, targets=args.targets, split=args.split, progress=args.progress
    )
    print(format_scores(scores))
    if args.json_out:
        payload: dict[str, Any] = scores.to_dict()
        payload.update(dataset=str(args.dataset), results=str(args.results), split=args.split)
        text = json.dumps(payload, indent=1, allow_nan=True) + "\n"
        atomic_write_bytes(args.json_out, text.encode("utf-8"))
        log.info("wrote %s", args.json_out)
    return 0
