"""``RUN/train_summary.json``: one entry per ``pipspose train`` call (its ``"call"`` id),
rewritten as the call's stages finish, under a file lock so that concurrent calls on one
run folder keep every entry. Each entry records its ``"env"`` (:func:`training_env`):
training is bit-reproducible for a config and seed only with the same torch version
and thread count (measured: the `cpu` teacher's loss after 20 steps is -0.3778 with one
thread and -0.3212 with two)."""

from __future__ import annotations

import json
import logging
import platform
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch

from pipspose.utils.atomic import atomic_write_json, file_lock

__all__ = ["append_summary", "stage_totals", "training_env", "training_threads"]

log = logging.getLogger(__name__)


def append_summary(path: Path, entry: dict[str, Any]) -> None:
    """Append ``entry`` to the JSON list at ``path``, or replace the entry of the same
    ``"call"`` id (one ``run_training`` call updates its own entry as stages finish); an
    unreadable file is kept beside it (``.unreadable``) and a new list started. The read
    and the write hold ``<path>.lock``, so concurrent ``run_training`` calls on one
    folder (different student stages) keep every entry."""
    with file_lock(path.with_name(path.name + ".lock")):
        _append_unlocked(path, entry)


def _read_entries(path: Path) -> list[Any]:
    """The JSON list at ``path``; OSError or ValueError when it is unreadable."""
    entries = json.loads(path.read_text())
    if not isinstance(entries, list):
        raise ValueError("not a JSON list")
    return entries


def _append_unlocked(path: Path, entry: dict[str, Any]) -> None:
    old: list[Any] = []
    if path.is_file():
        try:
            old = _read_entries(path)
        except (OSError, ValueError) as err:
            keep = path.with_name(path.name + ".unreadable")
            path.replace(keep)
            log.warning("%s was unreadable (%s); kept it as %s", path, err, keep)
            old = []
    call = entry.get("call")
    at = next(
        (
            i
            for i, e in enumerate(old)
            if call is not None and isinstance(e, dict) and e.get("call") == call
        ),
        None,
    )
    if at is None:
        old.append(entry)
    else:  # this call's entry: updated where it stands
        old[at] = entry
    atomic_write_json(path, old)


def training_env(world_size: int, device: str | torch.device) -> dict[str, Any]:
    """What a training call's numbers depend on besides its config and seed: the torch
    version, torch's intra-op thread count (``OMP_NUM_THREADS``), the process count and
    device, and the platform."""
    return {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "world_size": int(world_size),
        "device": str(device),
        "platform": platform.platform(),
    }


def training_threads(run_dirs: Iterable[Path]) -> tuple[list[int], int]:
    """``(sorted thread counts, calls without a record)`` over the training calls of
    ``RUN/train_summary.json`` in ``run_dirs`` that trained a stage (calls that only
    skipped finished stages are not counted). Calls made before the record existed
    count as unrecorded; an unreadable file counts as one unrecorded call."""
    threads: set[int] = set()
    unrecorded = 0
    for run in {Path(r) for r in run_dirs}:
        path = run / "train_summary.json"
        if not path.is_file():
            continue
        try:
            entries = _read_entries(path)
        except (OSError, ValueError):
            unrecorded += 1
            continue
        for e in entries:
            rows = e.get("rows", []) if isinstance(e, dict) else []
            if not any("steps" in r and not r.get("skipped") for r in rows):
                continue
            env = e.get("env")
            if isinstance(env, dict) and isinstance(env.get("threads"), int):
                threads.add(env["threads"])
            else:
                unrecorded += 1
    return sorted(threads), unrecorded


def stage_totals(entries: list[Any]) -> list[dict[str, Any]]:
    """One row per ``(category, stage)`` over every call of a run folder, so that a run
    that was interrupted and resumed reports the whole of its work: ``wall_s`` summed
    over the calls that trained the stage (interrupted ones included, skipped ones add
    nothing), ``calls`` how many did, ``steps`` and ``last_losses`` from the latest row,
    ``interrupted`` whether the latest row was an interrupt. First-seen order.

    >>> rows = [{"rows": [{"category": "mug", "stage": "teacher", "steps": 89,
    ...                    "wall_s": 30.0, "interrupted": True}]},
    ...         {"rows": [{"category": "mug", "stage": "teacher", "steps": 200,
    ...                    "wall_s": 40.0, "last_losses": {"loss": -1.0}}]}]
    >>> t = stage_totals(rows)[0]
    >>> t["wall_s"], t["calls"], t["steps"], t["interrupted"]
    (70.0, 2, 200, False)
    """
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for entry in entries:
        rows = entry.get("rows", []) if isinstance(entry, dict) else []
        for r in rows:
            if not isinstance(r, dict):
                continue
            key = (str(r.get("category")), str(r.get("stage")))
            tot = out.setdefault(
                key,
                {"category": key[0], "stage": key[1], "wall_s": 0.0, "calls": 0, "steps": None},
            )
            if not r.get("skipped"):
                tot["wall_s"] += float(r.get("wall_s") or 0.0)
                tot["calls"] += 1
            if r.get("steps") is not None:
                tot["steps"] = r["steps"]
            if r.get("last_losses"):
                tot["last_losses"] = r["last_losses"]
            tot["interrupted"] = bool(r.get("interrupted"))
    return list(out.values())
