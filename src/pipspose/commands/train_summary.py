"""``RUN/train_summary.json``: one entry per ``pipspose train`` call (its ``"call"`` id),
rewritten as the call's stages finish, under a file lock so that concurrent calls on one
run folder keep every entry."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from pipspose.utils.atomic import atomic_write_json, file_lock

__all__ = ["append_summary"]

log = logging.getLogger(__name__)


def append_summary(path: Path, entry: dict[str, Any]) -> None:
    """Append ``entry`` to the JSON list at ``path``, or replace the entry of the same
    ``"call"`` id (one ``run_training`` call updates its own entry as stages finish); an
    unreadable file is kept beside it (``.unreadable``) and a new list started. The read
    and the write hold ``<path>.lock``, so concurrent ``run_training`` calls on one
    folder (different student stages) keep every entry."""
    with file_lock(path.with_name(path.name + ".lock")):
        _append_unlocked(path, entry)


def _append_unlocked(path: Path, entry: dict[str, Any]) -> None:
    old: list[Any] = []
    if path.is_file():
        try:
            old = json.loads(path.read_text())
            if not isinstance(old, list):
                raise ValueError("not a JSON list")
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
