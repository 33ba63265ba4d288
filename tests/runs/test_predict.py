"""``runs.predict``: the predict pipeline through the Python API (no CLI): every frame is
validated before any is estimated (a bad second frame writes nothing), each frame gets
its record and overlay, the report callback receives one line per frame, BOP rows carry
the ids given."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipspose.errors import InputError
from pipspose.evaluation.bop_results import read_bop_results
from pipspose.pose.estimator import PoseEstimator
from pipspose.pose.frame_files import match_frames
from pipspose.runs.predict import BopTarget, FrameInputs, predict_frames
from pipspose.testing import make_random_run
from tests.commands.test_predict_cmd import CAM, write_frame


@pytest.fixture(scope="module")
def estimator(tmp_path_factory: pytest.TempPathFactory) -> PoseEstimator:
    run = make_random_run(tmp_path_factory.mktemp("runs_predict"), diagonal=0.3, sampler_h=4)
    return PoseEstimator.from_run(run, category="mug", seed=0)


def _camera(tmp_path: Path) -> Path:
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(CAM))
    return cam


def test_frames_written_and_reported(tmp_path: Path, estimator: PoseEstimator) -> None:
    for stem, seed in (("0001", 0), ("0002", 1)):
        write_frame(tmp_path / "in", stem, seed)
    d = tmp_path / "in"
    frames = match_frames(d, d, d)
    lines: list[str] = []
    bop = BopTarget(tmp_path / "rows.csv", scene_id=3, obj_id=7)
    preds = predict_frames(
        estimator, frames, FrameInputs(_camera(tmp_path)), "mug", tmp_path / "out",
        {"run": "r"}, bop, report=lines.append,
    )  # fmt: skip
    assert [p.name for p in preds] == ["0001", "0002"]
    assert len(lines) == 3 and lines[0].startswith("0001: mug t=(") and "BOP19" in lines[2]
    rec = json.loads((tmp_path / "out" / "0002.json").read_text())
    assert rec["inputs"]["run"] == "r" and rec["inputs"]["depth_encoding"] == "raw"
    assert np.allclose(rec["t_m"], preds[1].t)
    assert (tmp_path / "out" / "0001_overlay.png").is_file()
    rows = read_bop_results(bop.csv)
    assert [(r.scene_id, r.im_id, r.obj_id) for r in rows] == [(3, 1, 7), (3, 2, 7)]


def test_bad_frame_fails_before_any_output(tmp_path: Path, estimator: PoseEstimator) -> None:
    d = tmp_path / "in"
    write_frame(d, "0001", 0)
    bad = write_frame(d, "0002", 1)
    Image.fromarray(np.zeros((60, 80), np.uint8)).save(bad["mask"])  # an empty mask
    frames = match_frames(d, d, d)
    with pytest.raises(InputError, match="0002"):
        predict_frames(estimator, frames, FrameInputs(_camera(tmp_path)), "mug",
                       tmp_path / "out", {})  # fmt: skip
    assert not (tmp_path / "out").exists()
