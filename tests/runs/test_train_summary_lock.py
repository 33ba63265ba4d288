"""``RUN/train_summary.json`` under concurrent writers: two experiment drivers training
different students into one run folder must not lose each other's records (the
efficiency table reads the student wall times from them)."""

from __future__ import annotations

import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import pytest

from pipspose.runs.train_summary import append_summary
from pipspose.utils.atomic import file_lock

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="flock is POSIX")


def _writer(path: str, who: int, n: int) -> None:
    for i in range(n):
        append_summary(Path(path), {"what": "student", "rows": [{"who": who, "i": i}]})


def test_concurrent_appends_keep_every_entry(tmp_path: Path) -> None:
    path = tmp_path / "train_summary.json"
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(str(path), w, 25)) for w in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    got = sorted((e["rows"][0]["who"], e["rows"][0]["i"]) for e in json.loads(path.read_text()))
    assert got == [(w, i) for w in range(4) for i in range(25)]


def _hold(lock: str, flag: str, seconds: float) -> None:
    with file_lock(lock):
        Path(flag).write_text("held")
        time.sleep(seconds)


def test_file_lock_excludes_another_process(tmp_path: Path) -> None:
    lock, flag = tmp_path / "x.lock", tmp_path / "held"
    p = mp.get_context("spawn").Process(target=_hold, args=(str(lock), str(flag), 1.5))
    p.start()
    try:
        deadline = time.monotonic() + 60
        while not flag.exists():
            assert time.monotonic() < deadline, "the holder never took the lock"
            time.sleep(0.02)
        t0 = time.monotonic()
        with file_lock(lock):
            waited = time.monotonic() - t0
    finally:
        p.join(60)
    assert p.exitcode == 0
    assert waited > 0.5  # we got the lock only after the holder let it go
