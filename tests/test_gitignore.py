"""``.gitignore`` keeps what the commands write into a clone by default out of git:
the default ``--out`` of ``pipspose demo`` and ``pipspose predict`` (read from their
argparse parsers) and the output folders the README's commands name."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from pipspose.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


def _default_outs() -> dict[str, Path]:
    parser = build_parser()
    demo = parser.parse_args(["demo"])
    predict = parser.parse_args(["predict", "--rgb", "r", "--depth", "d", "--mask", "m",
                                 "--camera", "c"])  # fmt: skip
    return {"demo": Path(demo.out), "predict": Path(predict.out)}


def _readme_outs() -> list[Path]:
    """Relative ``--out`` folders of the README's commands (placeholders such as DIR
    skipped)."""
    text = (ROOT / "README.md").read_text()
    outs = {m.rstrip("/") for m in re.findall(r"--out\s+([^\s`|\]]+)", text)}
    return sorted(Path(o) for o in outs if not o.isupper() and not Path(o).is_absolute())


def _ignored(rel: Path) -> bool:
    # A file inside the folder: what the command writes there must be ignored.
    res = subprocess.run(
        ["git", "check-ignore", "-q", "--no-index", str(rel / "some_output.json")],
        cwd=ROOT,
        capture_output=True,
    )
    assert res.returncode in (0, 1), res.stderr
    return res.returncode == 0


@pytest.mark.skipif(
    shutil.which("git") is None or not (ROOT / ".git").exists(), reason="not a git clone"
)
def test_default_output_folders_are_ignored() -> None:
    outs = _default_outs()
    assert outs["demo"] == Path("pipspose_demo") and not outs["predict"].is_absolute()
    readme = _readme_outs()
    assert Path("preds") in readme  # the README's own predict example
    for rel in [*outs.values(), *readme]:
        assert _ignored(rel), f"{rel}/ is written into the clone but not in .gitignore"
    assert not _ignored(Path("src") / "pipspose")  # the check itself can say no
