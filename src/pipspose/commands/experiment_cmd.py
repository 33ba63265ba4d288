"""``pipspose experiment NAME``: regenerate one of the paper's tables or figures on the
synthetic benchmark (Markdown + CSV + PNG into ``--out``)."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from pipspose.configs.run_presets import RUN_PRESETS
from pipspose.errors import InputError
from pipspose.experiments.registry import EXPERIMENTS, experiment_names
from pipspose.utils.device import device_arg

__all__ = ["add_parser"]

#: Experiments whose rows ``--skip`` can leave out.
_SKIPPABLE = ("ablation", "perturbation")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``pipspose experiment``."""
    lines = "\n".join(f"  {s.name:<13} {s.help}" for s in EXPERIMENTS.values())
    p = sub.add_parser(
        "experiment",
        help="regenerate a table or figure of the paper on the synthetic benchmark",
        description="Run one experiment end to end (data, training, evaluation, report). "
        "Data and runs live in --work and are reused: a rerun skips finished training.\n\n"
        f"experiments:\n{lines}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("name", choices=experiment_names(), metavar="NAME", help="experiment")
    p.add_argument("--preset", choices=sorted(RUN_PRESETS), default="tiny", help="run size")
    p.add_argument("--seeds", type=int, default=1, help="number of seeds (0, 1, ... N-1)")
    p.add_argument("--out", type=Path, default=Path("docs/results"), help="report folder")
    p.add_argument(
        "--work", type=Path, default=None,
        help="data and runs (default ~/.cache/pipspose/experiments/<preset>)",
    )  # fmt: skip
    p.add_argument("--device", default="cpu", type=device_arg, help="cpu | cuda | cuda:N")
    p.add_argument("--max-steps", type=int, default=None, help="cap every training stage")
    p.add_argument("--category", action="append", default=None, help="category (repeatable)")
    p.add_argument("--progress", action="store_true", help="show progress bars")
    p.add_argument(
        "--test-frames", type=int, default=None, metavar="N",
        help="frames in every test split instead of the data preset's (training data "
        "unchanged, so trained runs are reused and evaluated on the larger test set)",
    )  # fmt: skip
    p.add_argument(
        "--skip", action="append", default=None, metavar="ROW",
        help=f"leave a row out (repeatable; {', '.join(_SKIPPABLE)} only), e.g. a costly "
        "row not trained for every seed (perturbation: 'train', the retrained students); "
        "the page names it",
    )  # fmt: skip
    p.add_argument(
        "--teacher-seed", type=int, default=None, metavar="S",
        help="every seed uses seed S's teacher (trained once): the seeds then vary the "
        "pseudo ground truth, sampler and students only (the teacher is the costly stage "
        "of the cpu preset); default: a teacher per seed",
    )  # fmt: skip
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from pipspose.experiments.common import ExperimentContext, default_work_dir
    from pipspose.experiments.registry import get_experiment

    if args.seeds < 1:
        raise InputError(f"--seeds must be >= 1, got {args.seeds}")
    if args.teacher_seed is not None and args.teacher_seed < 0:
        raise InputError(f"--teacher-seed must be >= 0, got {args.teacher_seed}")
    if args.max_steps is not None and args.max_steps < 1:
        raise InputError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.skip and args.name not in _SKIPPABLE:
        raise InputError(f"--skip is supported by {', '.join(_SKIPPABLE)}, not {args.name!r}")
    fn = get_experiment(args.name)
    ctx = ExperimentContext(
        name=args.name,
        preset=args.preset,
        seeds=list(range(args.seeds)),
        out_dir=args.out,
        work_dir=args.work if args.work is not None else default_work_dir(args.preset),
        device=args.device,
        max_steps=args.max_steps,
        categories=tuple(args.category) if args.category else None,
        progress=args.progress,
        command=_command_line(args),
        skip=tuple(args.skip or ()),
        test_frames=args.test_frames,
        teacher_seed=args.teacher_seed,
    )
    res = fn(ctx)
    print(f"{res.name}: {res.verdict}")
    print(f"wrote {res.md_path} and {res.csv_path}" + "".join(f", {p}" for p in res.figures))
    print(f"wall time {res.wall_s:.0f} s")
    return 0


def _command_line(args: argparse.Namespace) -> str:
    """The command that reproduces this call (defaults left out)."""
    parts = ["pipspose", "experiment", args.name, "--preset", args.preset, "--seeds",
             str(args.seeds)]  # fmt: skip
    if args.max_steps is not None:
        parts += ["--max-steps", str(args.max_steps)]
    if args.device != "cpu":
        parts += ["--device", args.device]
    for c in args.category or []:
        parts += ["--category", c]
    for r in args.skip or []:
        parts += ["--skip", r]
    if args.test_frames is not None:
        parts += ["--test-frames", str(args.test_frames)]
    if args.teacher_seed is not None:
        parts += ["--teacher-seed", str(args.teacher_seed)]
    if args.work is not None:
        parts += ["--work", str(args.work)]
    if args.out != Path("docs/results"):
        parts += ["--out", str(args.out)]
    return " ".join(shlex.quote(p) for p in parts)
