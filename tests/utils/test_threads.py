"""The CLI's thread default: one thread unless ``--threads`` or the user's
``OMP_NUM_THREADS`` says otherwise, applied before torch starts its thread pool."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from pipspose.errors import InputError
from pipspose.utils.threads import THREAD_VARIABLES, apply_threads, command_threads


def _threads_in_fresh_process(code: str, env_omp: str | None) -> int:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    if env_omp is not None:
        env["OMP_NUM_THREADS"] = env_omp
    full = f"{code}; import torch; print(torch.get_num_threads())"
    out = subprocess.run([sys.executable, "-c", full], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    return int(out.stdout.split()[-1])


@pytest.mark.parametrize(
    ("threads", "env_omp", "expected"), [(None, None, 1), (2, None, 2), (None, "2", 2), (1, "2", 1)]
)
def test_threads_reach_torch_started_afterwards(
    threads: int | None, env_omp: str | None, expected: int
) -> None:
    code = f"from pipspose.utils.threads import apply_threads; apply_threads({threads})"
    assert _threads_in_fresh_process(code, env_omp) == expected


def test_cli_main_runs_single_threaded_by_default() -> None:
    code = (
        "import sys; from pipspose import cli; import pipspose.commands.data_cmd as d; "
        "seen = []; d._stats = lambda a: seen.append(__import__('torch').get_num_threads()); "
        "cli.main(['data', 'stats', '.']); print(seen[0])"
    )
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-1] == "1"


def test_command_threads_restores_the_caller() -> None:
    before = torch.get_num_threads()
    saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    with command_threads(3) as n:
        assert n == 3 and torch.get_num_threads() == 3
        assert os.environ["OMP_NUM_THREADS"] == "3"
    assert torch.get_num_threads() == before
    assert {k: os.environ.get(k) for k in THREAD_VARIABLES} == saved


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_bad_thread_counts_are_refused(bad: object) -> None:
    with pytest.raises(InputError, match="--threads must be an int >= 1"):
        apply_threads(bad, {})  # type: ignore[arg-type]
