"""A tiny trained run for the report tests: a mini synthetic dataset (laptop only,
4 train / 2 frames per test subset, 96x72), ``train all --preset tiny --max-steps 2``
with fewer queries, and its ``eval synth`` summary in ``RUN/eval/student.json``.
The numbers are meaningless; every file a real run leaves is there."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipspose.testing import make_trained_run, mini_preset

MINI = mini_preset("mini_report", ("laptop",), train=4, test=2, width=96, height=72)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """``(run, data)`` folders of a 2-step run."""
    from pipspose.cli import main

    run, data = make_trained_run(
        tmp_path_factory.mktemp("report_run"),
        MINI,
        "all",
        teacher_queries=128,
        student_queries=64,
        pgt_queries=512,
        threads=None,  # torch's own thread count (OMP_NUM_THREADS), not the builder's 1
    )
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
