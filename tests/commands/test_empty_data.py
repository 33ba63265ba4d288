"""``pipspose train`` and ``pipspose eval`` on a data folder that holds no frame for
them (the other layout, an empty split): one line, exit status 2, naming the layout the
command expected and what the folder holds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipspose.cli import main
from pipspose.testing import make_random_run
from tests.data.fixtures.builders import Ball, render_balls, write_occluded_bop, write_official_nocs


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("layouts")
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    ball = Ball(1, np.eye(3), np.array([0.0, 0.0, 0.5]), 0.1)
    nocs = root / "nocs"
    write_official_nocs(
        nocs / "CAMERA" / "test_holdout_pose" / "00000", 0, render_balls([ball], K, 240, 320),
        [ball], "camera",
    )  # fmt: skip
    (nocs / "CAMERA" / "train").mkdir(parents=True)  # a split with no frame
    (root / "empty").mkdir()
    return {
        "nocs": nocs,
        "bop": write_occluded_bop(root / "bop"),
        "empty": root / "empty",
        "run": make_random_run(root / "run", sampler_h=4),
    }


def _fails(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_train_on_no_frames(
    folders: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    def train(data: Path, out: str) -> str:
        args = ["train", "teacher", "--data", str(data), "--out", str(tmp_path / out)]
        return _fails([*args, "--max-steps", "1", "--no-progress"], capsys)

    # Pinned as they were: training reads NOCS layouts only (training/data.py).
    err = train(folders["bop"], "r1")
    assert "no split 'train' (expected CAMERA/train or Real/train" in err
    err = train(folders["nocs"], "r2")
    assert f"{folders['nocs'] / 'CAMERA' / 'train'}: no NOCS frames" in err
    assert "found an empty folder" in err


def test_eval_on_no_frames(folders: dict[str, Path], capsys: pytest.CaptureFixture) -> None:
    run = str(folders["run"])
    err = _fails(["eval", "synth", "--run", run, "--data", str(folders["bop"])], capsys)
    assert "no test subset" in err and "found models/, models_eval/, test/" in err
    assert err.endswith("a BOP layout? score it with `pipspose eval bop`")
    err = _fails(["eval", "nocs", "--run", run, "--data", str(folders["empty"])], capsys)
    assert "no test subset" in err and err.endswith("found an empty folder")
    err = _fails(["eval", "nocs", "--run", run, "--data", str(folders["nocs"]), "--split",
                  "train"], capsys)  # fmt: skip
    assert "CAMERA/train: no NOCS frames" in err and "found an empty folder" in err
    err = _fails(["eval", "bop", "--run", run, "--data", str(folders["nocs"])], capsys)
    assert f"{folders['nocs'] / 'test'}: no BOP scenes" in err and "found CAMERA/" in err
    assert "a NOCS layout? score it with `pipspose eval nocs --run`" in err
    err = _fails(["eval", "bop", "--dataset", str(folders["nocs"]), "--results", "r.csv"], capsys)
    assert "no BOP scenes" in err and err.endswith("a NOCS layout?")
