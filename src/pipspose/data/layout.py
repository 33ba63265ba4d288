"""Which dataset layout a folder holds, and the one-line error when it is not the one
a command expected.

A loader that finds no frame must not go on with an empty dataset (zero images read
silently, a training set of nothing). :func:`no_bop_scenes` and :func:`no_nocs_frames`
build the :class:`~pipspose.errors.DataFormatError` such a loader raises: the layout it
expected, what the folder holds instead, and, when that is the other layout, how to read
it (``hint``, in the caller's terms: a CLI flag or a keyword argument).
"""

from __future__ import annotations

from pathlib import Path

from pipspose.errors import DataFormatError

__all__ = [
    "BOP_SCENE_GLOB",
    "folder_contents",
    "guess_layout",
    "has_bop_scenes",
    "has_nocs_frames",
    "no_bop_scenes",
    "no_nocs_frames",
]

#: ``<split>/<scene_id:06d>/scene_gt.json`` below a BOP dataset root.
BOP_SCENE_GLOB = "*/[0-9][0-9][0-9][0-9][0-9][0-9]/scene_gt.json"
_NOCS_META_GLOB = "[0-9][0-9][0-9][0-9]_meta.txt"


def folder_contents(path: Path | str, limit: int = 6) -> str:
    """The first ``limit`` entries of a folder, folders with a trailing ``/``.

    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> (d / "CAMERA").mkdir(); _ = (d / "synth_info.json").write_text("{}")
    >>> folder_contents(d), folder_contents(d / "CAMERA"), folder_contents(d / "none")
    ('CAMERA/, synth_info.json', 'an empty folder', 'no such folder')
    """
    p = Path(path)
    if not p.is_dir():
        return "no such folder"
    entries = sorted(p.iterdir(), key=lambda e: (not e.is_dir(), e.name))
    if not entries:
        return "an empty folder"
    names = [e.name + ("/" if e.is_dir() else "") for e in entries[:limit]]
    more = len(entries) - limit
    return ", ".join(names) + (f" and {more} more" if more > 0 else "")


def has_bop_scenes(path: Path | str) -> bool:
    """Whether ``path`` holds ``<split>/<scene_id:06d>/scene_gt.json``."""
    return Path(path).is_dir() and any(Path(path).glob(BOP_SCENE_GLOB))


def has_nocs_frames(path: Path | str) -> bool:
    """Whether ``path`` holds a ``<4-digit>_meta.txt`` frame anywhere below."""
    return Path(path).is_dir() and next(Path(path).rglob(_NOCS_META_GLOB), None) is not None


def guess_layout(path: Path | str) -> str | None:
    """``"bop"`` if the folder holds ``<split>/<scene>/scene_gt.json``, ``"nocs"`` if
    it holds ``<4-digit>_meta.txt`` frames anywhere below, else ``None``."""
    if has_bop_scenes(path):
        return "bop"
    if has_nocs_frames(path):
        return "nocs"
    return None


def _found(path: Path, other: str, hint: str | None) -> str:
    text = f"found {folder_contents(path)}"
    if guess_layout(path) == other:
        text += f" \N{EM DASH} a {other.upper()} layout?"
        if hint:
            text += f" {hint}"
    return text


def no_bop_scenes(
    root: Path | str, split: str | None = None, hint: str | None = None
) -> DataFormatError:
    """The error of a BOP loader that found no scene (no ``scene_gt.json``).

    Args:
        root: the dataset root. split: the split folder it looked in (``None``: any).
        hint: how to read a NOCS folder instead, e.g. ``"use --format nocs"``.

    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> (d / "CAMERA" / "val" / "00000").mkdir(parents=True)
    >>> _ = (d / "CAMERA" / "val" / "00000" / "0000_meta.txt").write_text("1 1 a b")
    >>> str(no_bop_scenes(d, hint="use --format nocs")).split(": ", 1)[1]
    'no BOP scenes (expected <root>/<split>/<scene_id:06d>/scene_gt.json); found CAMERA/ — a NOCS layout? use --format nocs'
    """
    root = Path(root)
    where = root if split is None else root / split
    expect = "<root>/<split>" if split is None else f"<root>/{split}"
    return DataFormatError(
        where,
        f"no BOP scenes (expected {expect}/<scene_id:06d>/scene_gt.json); "
        + _found(root, "nocs", hint),
    )


def no_nocs_frames(folder: Path | str, hint: str | None = None) -> DataFormatError:
    """The error of a NOCS loader that found no frame (no ``<4-digit>_meta.txt``).

    Args:
        folder: where it looked. hint: how to read a BOP folder instead.
    """
    folder = Path(folder)
    return DataFormatError(
        folder,
        "no NOCS frames (expected <4-digit>_meta.txt files, e.g. CAMERA/<split>/<folder>/"
        "0000_meta.txt); " + _found(folder, "bop", hint),
    )
