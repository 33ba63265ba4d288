"""Wall time of a resumable job, over every call that worked on it.

A resumable command (``pipspose demo``) that is interrupted and run again does part of
its work in each call; timing only the last call under-reports it. :class:`TimeLedger`
times named steps, and on :meth:`TimeLedger.close` appends this call's times to a JSON
file (atomically; interrupted calls too) and returns the totals over all calls.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pipspose.utils.atomic import atomic_write_json

__all__ = ["TimeLedger"]


class TimeLedger:
    """Step times of one call, accumulated in ``path`` across calls.

    >>> import tempfile
    >>> p = Path(tempfile.mkdtemp()) / "times.json"
    >>> a = TimeLedger(p)
    >>> with a.step("train"):
    ...     pass
    >>> _ = a.close(interrupted=True)
    >>> b = TimeLedger(p)
    >>> totals = b.close(interrupted=False)
    >>> sorted(totals), b.calls
    (['total', 'train'], 2)
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.times: dict[str, float] = {}
        self.calls = 0
        self._t0 = time.perf_counter()

    @contextmanager
    def step(self, name: str) -> Iterator[None]:
        """Time the block as step ``name`` (added to what the step took before in this
        call; an exception still counts the time spent)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0

    def _previous(self) -> list[dict[str, Any]]:
        if not self.path.is_file():
            return []
        try:
            calls = json.loads(self.path.read_text())["calls"]
            return [c for c in calls if isinstance(c, dict)] if isinstance(calls, list) else []
        except (OSError, ValueError, KeyError, TypeError):
            return []  # an unreadable ledger restarts the count; the job itself is fine

    def close(self, interrupted: bool) -> dict[str, float]:
        """Append this call (its step times and ``total``) to the ledger; returns the
        totals over every recorded call, ``total`` included."""
        mine = dict(self.times, total=time.perf_counter() - self._t0)
        calls = [*self._previous(), {"wall_s": mine, "interrupted": bool(interrupted)}]
        atomic_write_json(self.path, {"calls": calls})
        self.calls = len(calls)
        totals: dict[str, float] = {}
        for c in calls:
            for k, v in (c.get("wall_s") or {}).items():
                if isinstance(v, int | float):
                    totals[k] = totals.get(k, 0.0) + float(v)
        return totals
