"""How many frames the test splits of a generated dataset folder hold (its
``synth_info.json``), and whether ``--test-frames`` grew them past the preset's."""

from __future__ import annotations

import json
from pathlib import Path

from pipspose.configs.synth_presets import PRESETS

__all__ = ["grown_split_frames", "split_frames", "split_frames_and_preset"]


def split_frames_and_preset(data: Path) -> tuple[dict[str, int], str] | None:
    """``({test split: frames}, preset name)`` of a generated folder's
    ``synth_info.json``; None when it has none (or an unreadable one)."""
    try:
        info = json.loads((Path(data) / "synth_info.json").read_text())
        frames = {s: int(n) for s, n in info["splits"].items() if s != "train"}
        return frames, str(info["preset"]["name"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def split_frames(data: Path) -> dict[str, int] | None:
    """``{test split: frames}`` of a generated folder (None: not generated)."""
    got = split_frames_and_preset(data)
    return None if got is None else got[0]


def grown_split_frames(data: Path) -> dict[str, int] | None:
    """The test frame counts of ``data`` when they differ from its preset's (a folder
    grown by ``--test-frames``), else None."""

    got = split_frames_and_preset(data)
    if got is None or got[1] not in PRESETS or got[0] == PRESETS[got[1]].test_frames():
        return None
    return got[0]
