"""The CPU thread count of a ``pipspose`` command, chosen before torch is imported.

On a CPU shared with other work, torch's default (one intra-op thread per core, OpenMP
threads that spin while they wait for each other) makes a small model many times slower
as soon as another process takes a core: measured 4.5x for a ``cpu`` teacher step with
2 threads beside a busy process, against 1 thread (``benchmarks/busy_cpu.py``,
docs/performance.md). The small presets gain almost nothing from a second thread on an
idle machine, so every command runs single-threaded unless ``--threads N`` or the
user's own ``OMP_NUM_THREADS`` says otherwise.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from pipspose.errors import InputError

__all__ = ["THREAD_VARIABLES", "apply_threads", "command_threads"]

#: Environment variables the OpenMP / MKL / OpenBLAS runtimes read at start-up.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def apply_threads(threads: int | None, environ: dict[str, str] | None = None) -> int | None:
    """Set the thread count of this process and of the processes it starts.

    Args:
        threads: ``--threads``; ``None`` means the default: 1, unless the user set
            ``OMP_NUM_THREADS`` themselves (then nothing is changed).
        environ: the environment to edit (default ``os.environ``).
    Returns:
        The count applied, or ``None`` when the user's ``OMP_NUM_THREADS`` was kept.

    >>> env = {}
    >>> apply_threads(None, env), env["OMP_NUM_THREADS"]
    (1, '1')
    >>> apply_threads(None, {"OMP_NUM_THREADS": "4"}) is None
    True
    """
    env = os.environ if environ is None else environ
    if threads is None:
        if "OMP_NUM_THREADS" in env:
            return None
        threads = 1
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise InputError(f"--threads must be an int >= 1, got {threads!r}")
    for name in THREAD_VARIABLES:
        env[name] = str(threads)
    if "torch" in sys.modules and environ is None:  # already imported: env vars are late
        sys.modules["torch"].set_num_threads(threads)
    return threads


@contextmanager
def command_threads(threads: int | None) -> Iterator[int | None]:
    """:func:`apply_threads` for the length of one command: the environment and, when
    torch was imported before, its thread count are restored afterwards (so a command
    run in-process, as the tests do, leaves its caller as it was)."""
    saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    try:
        yield apply_threads(threads)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        if before is not None and torch is not None:
            torch.set_num_threads(before)
