"""``pipspose demo [--out DIR]``: the main job on the built-in synthetic default.

Generates the tiny synthetic benchmark (NOCS layout), trains the three PIPS stages at
the ``tiny`` preset, trains the dense-random baseline student on the same teacher's
data, evaluates both on the four test subsets and writes the report::

    DIR/data/                  the tiny benchmark (pipspose data synth --preset tiny)
    DIR/run/                   the trained run (pipspose train all --preset tiny)
    DIR/run/<cat>/field_dense/ the dense-random baseline student
    DIR/run/eval/<name>.json   pipspose eval synth summaries (student, field_dense, and
                               pretrained: the shipped model on the same test objects)
    DIR/report/index.html      pipspose report (with its PNGs beside it)
    DIR/demo_summary.json      wall time of every step (all calls) and the headline numbers
    DIR/demo_times.json        the step times of each call, interrupted ones included

Every step resumes: data generation and training skip what is finished, and an
evaluation is redone only when its checkpoint is newer than its JSON, so a rerun after
an interruption (or a second run) does only what is left.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from pipspose.configs.run_presets import RUN_PRESETS
from pipspose.utils.device import device_arg

__all__ = ["add_parser"]

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``pipspose demo``."""
    p = sub.add_parser(
        "demo",
        help="the main job: synthetic data, PIPS training, dense baseline, evaluation, report",
        description="Generate the tiny synthetic benchmark, train PIPS (teacher, sampler, "
        "student) and a dense-random baseline at the tiny preset, evaluate both and write "
        "an HTML report. A rerun reuses what is done.",
    )
    p.add_argument("--out", type=Path, default=Path("pipspose_demo"), help="demo folder")
    p.add_argument("--preset", default="tiny", choices=sorted(RUN_PRESETS), help="run preset")
    p.add_argument("--max-steps", type=int, default=None, help="cap every stage (smoke test)")
    p.add_argument("--workers", type=int, default=2, help="data generation processes")
    p.add_argument("--device", default="cpu", type=device_arg, help="cpu | cuda | cuda:N")
    p.add_argument("--no-report", action="store_true", help="skip the HTML report")
    p.add_argument("--frames", type=int, default=6, help="overlays in the report gallery")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    p.set_defaults(func=_main)


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


_LABELS = {"student": "PIPS-S", "pretrained": "shipped (cpu)"}


def _print_summary(summary: dict[str, Any]) -> None:
    from pipspose.runs.demo import HEADLINE_KEYS

    head = summary["headline"]
    print()
    print("method".ljust(14) + "".join(label.rjust(16) for _, label in HEADLINE_KEYS))
    for name, vals in head.items():
        label = _LABELS.get(name, name.replace("field_", "") + " random")
        print(label.ljust(14) + "".join(_fmt(vals.get(k)).rjust(16) for k, _ in HEADLINE_KEYS))
    w = summary["wall_s"]
    print(
        f"\nwall time {w['total']:.0f} s ("
        + ", ".join(f"{k} {v:.0f} s" for k, v in w.items() if k != "total")
        + ")"
        + (f", over {summary['calls']} calls" if summary.get("calls", 1) > 1 else "")
    )
    print(f"run: {summary['run']}   data: {summary['data']}")
    if "pretrained" in head:
        print(
            "shipped (cpu): the package's reference model (the cpu preset's teachers for "
            "bottle, laptop and mug, trained on other data) on the same test objects"
        )
    if summary["report"]:
        print(f"report: {summary['report']}")


def _main(args: argparse.Namespace) -> int:
    from pipspose.runs.demo import DemoConfig, ReportWriter, run_demo

    cfg = DemoConfig(
        args.out,
        args.preset,
        args.max_steps,
        args.workers,
        args.device,
        report=not args.no_report,
        frames=args.frames,
        progress=not args.no_progress,
    )
    writer: ReportWriter | None = None
    if cfg.report:
        try:
            from pipspose.viz.report import write_report
        except ImportError as err:  # the report needs the optional plotting stack
            log.warning("report skipped: %s", err)
        else:
            writer = write_report
    _print_summary(run_demo(cfg, writer))
    return 0
