"""``pipspose inspect RUN``: the PIPS mechanics of a trained run (pseudo-GT positive
fraction, #P_C / #P_S per object and the sparsity target, stability of P_S against
random subsets), as a table and optionally JSON (:mod:`pipspose.analysis.mechanics`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from pipspose.pretrained import run_arg

__all__ = ["add_parser"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``pipspose inspect``."""
    p = sub.add_parser(
        "inspect",
        help="PIPS mechanics of a trained run (positive fraction, #P_C/#P_S, stability)",
        description="Measure what PIPS does on the training and test objects of a run: "
        "pseudo-GT positive fraction, points per object, the sparsity target and the "
        "stability of the selected points against random subsets of the same size.",
    )
    p.add_argument("run", type=run_arg, help="run folder (pipspose train --out), or 'pretrained'")
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: the run's)")
    p.add_argument("--category", action="append", default=None, help="category (repeatable)")
    p.add_argument("--split", action="append", default=None, help="test split (repeatable)")
    p.add_argument("--num-random", type=int, default=20, help="random subsets per object")
    p.add_argument(
        "--ratio-tolerance",
        type=float,
        default=0.5,
        help="relative tolerance of the mean #P_S/#P_C around rho",
    )
    p.add_argument("--json-out", type=Path, default=None, help="write the results as JSON")
    p.set_defaults(func=_main)


def _jsonable(x: object) -> object:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and x != x:
        return None
    return x


def _main(args: argparse.Namespace) -> int:
    from pipspose.analysis.mechanics import MechanicsConfig, format_mechanics, run_mechanics
    from pipspose.utils.atomic import atomic_write_json

    cfg = MechanicsConfig(
        num_random=args.num_random,
        ratio_tolerance=args.ratio_tolerance,
        splits=tuple(args.split) if args.split else None,
    )
    res = run_mechanics(args.run, args.data, args.category, cfg)
    print(format_mechanics(res))
    if args.json_out is not None:
        atomic_write_json(args.json_out, _jsonable(res))
        print(f"wrote {args.json_out}")
    return 0
