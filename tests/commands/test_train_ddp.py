"""``pipspose train`` under torchrun: two processes (gloo, CPU) train the same teacher
as one process with the combined batch, rank 0 alone writes the folder's records, and
the whole pipeline (teacher, pseudo ground truth made by rank 0 and read by rank 1,
sampler, student) runs."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

from pipspose.training.checkpoint import load_checkpoint
from tests.training.conftest import make_mini_dataset

ROOT = Path(__file__).resolve().parents[2]

_WORKER = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    import os, torch
    if os.environ.get("PIPSPOSE_TEST_NO_BN"):
        # On the CPU each rank's batch norms see only its share of the batch (no CPU
        # SyncBatchNorm), the one thing that keeps 2 ranks from equalling 1 process.
        torch.nn.BatchNorm1d = lambda c: torch.nn.Identity()
    if os.environ.get("PIPSPOSE_TEST_FAIL_PGT") == os.environ.get("RANK", "0"):
        import pipspose.training.pseudo_gt as pg
        def fail(*a, **k):
            raise RuntimeError("boom")
        pg.compute_pseudo_gt = fail
    from pipspose.runs.train import run_training
    from tests.training.conftest import small_run_config
    data, out, what, steps = sys.argv[1:5]
    cfg = small_run_config(Path(data), categories=("mug",), student_strategy="pips_s")
    cfg = cfg.with_max_steps(int(steps))
    run_training(cfg, what, out, progress=False)
    """
)


@pytest.fixture(scope="module")
def mini_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_mini_dataset(tmp_path_factory.mktemp("mini_ddp"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _launch(
    data: Path,
    out: Path,
    what: str,
    world: int,
    steps: int = 2,
    no_bn: bool = False,
    fail_pgt_rank: int | None = None,
) -> list[str]:
    """Run the worker as ``world`` processes with torchrun's environment variables;
    returns each rank's stderr (every rank must succeed unless ``fail_pgt_rank``)."""
    port = _free_port()
    procs = []
    for rank in range(world):
        env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE")}
        env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
        env["OMP_NUM_THREADS"] = "1"
        if no_bn:
            env["PIPSPOSE_TEST_NO_BN"] = "1"
        if fail_pgt_rank is not None:
            env["PIPSPOSE_TEST_FAIL_PGT"] = str(fail_pgt_rank)
        if world > 1:
            env.update(
                RANK=str(rank),
                WORLD_SIZE=str(world),
                LOCAL_RANK=str(rank),
                MASTER_ADDR="127.0.0.1",
                MASTER_PORT=str(port),
            )
        procs.append(
            subprocess.Popen(
                [sys.executable, "-c", _WORKER, str(data), str(out), what, str(steps)],
                env=env,
                cwd=ROOT,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
    errs = []
    for rank, p in enumerate(procs):
        _, err = p.communicate(timeout=300)
        assert fail_pgt_rank is not None or p.returncode == 0, f"rank {rank}: {err}"
        errs.append(err)
    return errs


def test_two_processes_train_the_one_process_teacher_without_batch_norm(
    mini_data: Path, tmp_path: Path
) -> None:
    _launch(mini_data, tmp_path / "one", "teacher", world=1, no_bn=True)
    _launch(mini_data, tmp_path / "two", "teacher", world=2, no_bn=True)
    _launch(mini_data, tmp_path / "one_step", "teacher", world=1, steps=1, no_bn=True)
    a = load_checkpoint(tmp_path / "one" / "mug" / "teacher" / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "two" / "mug" / "teacher" / "checkpoint.pt")
    c = load_checkpoint(tmp_path / "one_step" / "mug" / "teacher" / "checkpoint.pt")
    assert a.step == b.step == 2 and c.step == 1

    def dist(x: Any, y: Any) -> float:
        return sum(float(((x.model[k] - y.model[k]).double() ** 2).sum()) for k in x.model) ** 0.5

    # Two ranks equal one process up to the all-reduce's summation order. Adam turns that
    # rounding into ~1e-4 steps for the few weights whose gradient is ~0 (on one host an
    # elementwise rtol 1e-4 check failed for 0.2 % of the weights), so the check is on
    # the whole weight vector: within 1 % of what one more training step moves it
    # (measured: 0.1 %). A wrong batch split or a missing gradient average is ~100 %.
    assert dist(a, b) < 0.01 * dist(a, c)
    rows = json.loads((tmp_path / "two" / "train_summary.json").read_text())
    assert len(rows) == 1, "rank 1 must not append its own summary entry"
    assert [r["stage"] for r in rows[0]["rows"]] == ["load", "teacher"]


def test_two_processes_run_the_whole_pipeline(mini_data: Path, tmp_path: Path) -> None:
    _launch(mini_data, tmp_path, "all", world=2)
    for stage in ("teacher", "sampler", "student"):
        assert load_checkpoint(tmp_path / "mug" / stage / "checkpoint.pt").step == 2
    assert (tmp_path / "mug" / "pseudo_gt.pt").is_file()
    rows = json.loads((tmp_path / "train_summary.json").read_text())
    assert len(rows) == 1
    assert {r["stage"] for r in rows[0]["rows"]} >= {"teacher", "pseudo_gt", "sampler", "student"}


def test_a_rank_0_failure_in_the_pseudo_gt_stops_the_waiting_rank_at_once(
    mini_data: Path, tmp_path: Path
) -> None:
    _launch(mini_data, tmp_path, "teacher", world=1)
    errs = _launch(mini_data, tmp_path, "sampler", world=2, fail_pgt_rank=0)
    assert "RuntimeError: boom" in errs[0]
    # Rank 1 was waiting for the pseudo GT: it names rank 0's failure (at a plain
    # barrier it died with gloo's bare "connection closed" traceback).
    assert "rank 0 failed making the pseudo GT: RuntimeError: boom" in errs[1]
    assert not (tmp_path / "mug" / "pseudo_gt.pt").exists()
