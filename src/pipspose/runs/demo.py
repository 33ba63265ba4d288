"""The demo pipeline behind ``pipspose demo`` (the module docstring of
:mod:`pipspose.commands.demo_cmd` lists what it writes): the tiny synthetic benchmark,
the PIPS stages, the dense-random baseline, their evaluation and the report, each step
resuming and timed over every call."""

from __future__ import annotations

import json
import logging
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pipspose.configs.run_presets import RUN_PRESETS
from pipspose.data.synthetic import generate as synth_generate
from pipspose.errors import InputError, PipsposeError
from pipspose.runs import evaluate as run_eval
from pipspose.runs import train as run_train
from pipspose.utils.atomic import atomic_write_json
from pipspose.utils.time_ledger import TimeLedger

__all__ = ["BASELINE", "HEADLINE_KEYS", "SHIPPED", "TIMES_FILE", "DemoConfig", "run_demo"]

log = logging.getLogger(__name__)

#: ``write_report(run, html_path, data=..., frames=...) -> Path``.
ReportWriter = Callable[..., Path]

BASELINE = "dense"
"""Strategy of the baseline student the demo trains beside PIPS-S."""
TIMES_FILE = "demo_times.json"
"""Per-call step times of the demo folder (:class:`TimeLedger`)."""


class DemoConfig:
    """What one demo run does (all from the CLI flags).

    Args:
        out: the demo folder.
        preset: the run preset (``tiny``; ``cpu`` for a longer laptop demo).
        max_steps: cap every stage (the CI's reduced newcomer path).
        workers: data generation processes.
        device: torch device.
        report: write the HTML report.
        frames: overlays in the report's gallery.
    """

    def __init__(
        self,
        out: Path,
        preset: str = "tiny",
        max_steps: int | None = None,
        workers: int = 2,
        device: str = "cpu",
        report: bool = True,
        frames: int = 6,
        progress: bool = True,
    ) -> None:
        if preset not in RUN_PRESETS:
            raise InputError(f"--preset must be one of {sorted(RUN_PRESETS)}, got {preset!r}")
        if max_steps is not None and max_steps < 1:
            raise InputError(f"--max-steps must be >= 1, got {max_steps}")
        if workers < 1:
            raise InputError(f"--workers must be >= 1, got {workers}")
        self.out = Path(out)
        self.preset = preset
        self.max_steps = max_steps
        self.workers = workers
        self.device = device
        self.report = report
        self.frames = frames
        self.progress = progress


def _stale(json_path: Path, ckpt: Path) -> bool:
    return not json_path.is_file() or json_path.stat().st_mtime < ckpt.stat().st_mtime


def run_demo(cfg: DemoConfig, write_report: ReportWriter | None = None) -> dict[str, Any]:
    """Run (or finish) the demo; returns the summary written to ``demo_summary.json``
    (its ``wall_s`` summed over every call on ``cfg.out``, interrupted ones included:
    ``calls`` counts them; the per-call times are in ``demo_times.json``).

    ``write_report(run, html_path, data=, frames=)`` writes the report when
    ``cfg.report`` (the command passes :func:`pipspose.viz.report.write_report`, which
    needs the optional plotting stack; ``None`` skips the step)."""
    out = cfg.out
    out.mkdir(parents=True, exist_ok=True)
    data, run = out / "data", out / "run"
    clock = TimeLedger(out / TIMES_FILE)
    try:
        rcfg, summaries, report_path = _demo_steps(cfg, data, run, clock, write_report)
    except BaseException:
        clock.close(interrupted=True)  # an interrupted call's time counts too
        raise
    totals = clock.close(interrupted=False)

    summary = {
        "preset": cfg.preset,
        "max_steps": cfg.max_steps,
        "categories": list(rcfg.categories),
        "machine": f"{platform.machine()} {platform.system()}",
        "wall_s": {k: round(v, 2) for k, v in totals.items()},
        "calls": clock.calls,
        "headline": {name: _headline(s) for name, s in summaries.items()},
        "report": str(report_path) if report_path else None,
        "run": str(run),
        "data": str(data),
    }
    atomic_write_json(out / "demo_summary.json", summary)
    return summary


def _demo_steps(
    cfg: DemoConfig, data: Path, run: Path, clock: TimeLedger, write_report: ReportWriter | None
) -> tuple[Any, dict[str, dict[str, Any]], Path | None]:
    """The five steps of the demo, each timed by ``clock``."""
    _say("1/5 synthetic data (tiny, NOCS layout)")
    with clock.step("data"):
        synth_generate.generate_dataset(
            data, "tiny", "nocs", seed=0, workers=cfg.workers, progress=cfg.progress
        )

    rcfg = run_train.resolve_config(cfg.preset, data, None, cfg.max_steps)
    _say(f"2/5 PIPS training at the {cfg.preset} preset: teacher, pseudo-GT, sampler, student")
    with clock.step("train_pips"):
        run_train.run_training(rcfg, "all", run, cfg.device, progress=cfg.progress)

    _say(f"3/5 baseline: the same field trained on {BASELINE} random queries")
    with clock.step("train_baseline"):
        base_cfg = rcfg.replace(student_strategy=BASELINE)
        run_train.run_training(base_cfg, "student", run, cfg.device, progress=cfg.progress)

    _say("4/5 evaluation on the test subsets (holdout pose, novel shape, occlusion, noise)")
    summaries: dict[str, dict[str, Any]] = {}
    with clock.step("eval"):
        for name in ("student", f"field_{BASELINE}"):
            js = run / "eval" / f"{name}.json"
            ckpt = run / rcfg.categories[0] / name / "checkpoint.pt"
            if _stale(js, ckpt):
                payload = run_eval.evaluate_synth(
                    run, data, name, device=cfg.device, progress=cfg.progress
                )
                atomic_write_json(js, payload)
            summaries[name] = json.loads(js.read_text())
        # the shipped reference model (the cpu preset's teachers) on the same test
        # objects: what a working estimator reads like, beside the tiny training's
        shipped = _shipped_summary(run, data, cfg, list(rcfg.categories))
        if shipped is not None:
            summaries[SHIPPED] = shipped

    report_path = None
    if cfg.report and write_report is not None:
        _say("5/5 report")
        with clock.step("report"):
            report_path = write_report(
                run, cfg.out / "report" / "index.html", data=data, frames=cfg.frames
            )
    return rcfg, summaries, report_path


SHIPPED = "pretrained"
"""Name of the shipped model's summary (``RUN/eval/pretrained.json``, the report's row)."""


def _shipped_summary(
    run: Path, data: Path, cfg: DemoConfig, categories: list[str]
) -> dict[str, Any] | None:
    """``eval synth --run pretrained`` on the demo data's ``categories`` (those the
    shipped model has), cached in ``RUN/eval/`` until the shipped weights change; None
    (with a warning) when the package carries none or none of the categories."""
    from pipspose.pretrained import PRETRAINED, resolve_run

    try:
        shipped = resolve_run(PRETRAINED)
    except PipsposeError as err:
        log.warning("shipped model not evaluated: %s", err)
        return None
    cats = [c for c in categories if (shipped / c / "teacher").is_dir()]
    if not cats:
        log.warning("shipped model not evaluated: it has none of %s", categories)
        return None
    js = run / "eval" / f"{SHIPPED}.json"
    newest = max(p.stat().st_mtime for p in shipped.rglob("*.pt"))
    if not js.is_file() or js.stat().st_mtime < newest:
        payload = run_eval.evaluate_synth(
            shipped, data, None, cats, device=cfg.device, progress=cfg.progress
        )
        atomic_write_json(js, payload)
    return dict(json.loads(js.read_text()))


HEADLINE_KEYS = (
    ("rot_err_median_deg", "rot med (deg)"),
    ("trans_err_median_cm", "trans med (cm)"),
    ("acc_5deg", "5deg"),
    ("acc_5deg5cm", "5deg5cm"),
    ("acc_10deg10cm", "10deg10cm"),
    ("num_queries", "queries/obj"),
)


def _headline(summary: dict[str, Any]) -> dict[str, Any]:
    return {k: summary.get(k) for k, _ in HEADLINE_KEYS} | {"count": summary.get("count")}


def _say(msg: str) -> None:
    print(f"[pipspose demo] {msg}", flush=True)
