"""The files of the frames ``pipspose predict`` reads: ``--rgb``, ``--depth`` and
``--mask`` are files, or directories of frames matched by file stem (a role suffix such
as ``_color``, ``_depth`` or ``_mask`` is ignored); a file given beside directories is
used for every frame."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from pipspose.errors import DataFormatError

__all__ = ["ROLE_SUFFIXES", "FrameFiles", "frame_key", "match_frames"]

#: Role suffixes ignored when matching the files of one frame by stem.
ROLE_SUFFIXES = {
    "rgb": ("_color", "_colour", "_rgb", "_image", "_img"),
    "depth": ("_depth",),
    "mask": ("_mask", "_label", "_seg"),
}
_EXTS = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".npy", ".webp", ".exr"}


class FrameFiles(NamedTuple):
    """The files of one frame; ``name`` names its outputs."""

    name: str
    rgb: Path
    depth: Path
    mask: Path


def frame_key(path: Path, role: str) -> str:
    """The matching key of a frame file: its stem without a role suffix.

    >>> frame_key(Path("a/0001_color.png"), "rgb"), frame_key(Path("b/0001.png"), "depth")
    ('0001', '0001')
    """
    stem = path.stem
    for suf in ROLE_SUFFIXES[role]:
        if stem.lower().endswith(suf) and len(stem) > len(suf):
            return stem[: -len(suf)]
    return stem


def _has_suffix(path: Path, role: str) -> bool:
    return frame_key(path, role) != path.stem


def _listing(folder: Path, role: str, shared: bool) -> dict[str, Path]:
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in _EXTS)
    if shared:  # one folder for several roles (the NOCS layout): the suffix says which
        files = [p for p in files if _has_suffix(p, role)]
    if not files:
        need = f" named *{'/'.join(ROLE_SUFFIXES[role])}" if shared else ""
        raise DataFormatError(
            folder, f"--{role} directory has no image files{need} ({', '.join(sorted(_EXTS))})"
        )
    out: dict[str, Path] = {}
    for p in files:
        k = frame_key(p, role)
        if k in out:
            raise DataFormatError(
                folder, f"two {role} files for frame {k!r}: {out[k].name} and {p.name}"
            )
        out[k] = p
    return out


def match_frames(rgb: Path, depth: Path, mask: Path) -> list[FrameFiles]:
    """Pair up the files of each frame (see the module docstring).

    Raises:
        DataFormatError: a path is missing, or the directories' frames differ.
    """
    paths = {"rgb": Path(rgb), "depth": Path(depth), "mask": Path(mask)}
    for role, p in paths.items():
        if not p.exists():
            raise DataFormatError(p, f"--{role}: no such file or directory")
    resolved = [p.resolve() for p in paths.values()]
    dirs = {
        r: _listing(p, r, shared=resolved.count(p.resolve()) > 1)
        for r, p in paths.items()
        if p.is_dir()
    }
    if not dirs:
        return [FrameFiles(frame_key(paths["depth"], "depth"), *paths.values())]
    roles = list(dirs)
    keys = set(dirs[roles[0]])
    for r in roles[1:]:
        other = set(dirs[r])
        for a, b in ((roles[0], r), (r, roles[0])):
            missing = sorted(set(dirs[a]) - set(dirs[b]))
            if missing:
                raise DataFormatError(
                    paths[b],
                    f"no {b} file for frame(s) {missing[:5]} of {paths[a]} (frames are "
                    f"matched by file stem, ignoring suffixes {', '.join(ROLE_SUFFIXES[b])})",
                )
        keys &= other
    return [
        FrameFiles(k, *(dirs[r][k] if r in dirs else paths[r] for r in ("rgb", "depth", "mask")))
        for k in sorted(keys)
    ]
