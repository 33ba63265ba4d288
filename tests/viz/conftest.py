"""A tiny trained run for the report tests: a mini synthetic dataset (laptop only,
4 train / 2 frames per test subset, 96x72), ``train all --preset tiny --max-steps 2``
with fewer queries, and its ``eval synth`` summary in ``RUN/eval/student.json``.
The numbers are meaningless; every file a real run leaves is there."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipspose.data.synthetic import generate as gen

MINI = gen.SynthPreset(
    "mini_report",
    ("laptop",),
    gen._frames(4, 2),
    width=96,
    height=72,
    instances=1,
    test_instances=1,
    chamfer_points=200,
)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """``(run, data)`` folders of a 2-step run."""
    from pipspose.cli import main
    from pipspose.runs.train import resolve_config, run_training

    root = tmp_path_factory.mktemp("report_run")
    data, run = root / "data", root / "run"
    gen.generate_dataset(data, MINI, "nocs", seed=0, workers=1, progress=False, figure=False)
    cfg = resolve_config("tiny", data, ["laptop"], 2)
    cfg = cfg.replace(
        sampler=cfg.sampler.replace(pgt_queries=512), teacher_queries=128, student_queries=64
    )
    run_training(cfg, "all", run, "cpu", False)
    rc = main(
        [
            "eval",
            "synth",
            "--run",
            str(run),
            "--data",
            str(data),
            "--json-out",
            str(run / "eval" / "student.json"),
        ]
    )
    assert rc == 0
    return run, data


@pytest.fixture(scope="session")
def tiny_report(tiny_run: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The HTML report of :func:`tiny_run` with 3 gallery frames (written outside the run
    folder so tests that change the run do not race it)."""
    from pipspose.viz.report import write_report

    run, _ = tiny_run
    return write_report(run, out=tmp_path_factory.mktemp("report_out") / "index.html", frames=3)
