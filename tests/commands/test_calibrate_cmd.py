"""``pipspose calibrate``: fits the factor on a split, the estimators of the run apply
it (the covariance is exactly k times the raw one), ``eval synth`` reports it and flags
an evaluated split it was fitted on, and bad or stale input stops with one clear line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pipspose.cli import main
from pipspose.errors import DataFormatError
from pipspose.pose.api import Prediction
from pipspose.pose.calibration import CALIBRATION_FILE
from pipspose.pose.estimator import PoseEstimator
from pipspose.runs.evaluate import TEST_SPLITS, evaluate_synth
from pipspose.testing import N_POINTS, make_mini_data, make_random_run


@pytest.fixture(scope="module")
def mini_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_mini_data(tmp_path_factory.mktemp("mini_cal_data"))


def _calibrate(run: Path, data: Path, *extra: str) -> int:
    return main(["calibrate", "--run", str(run), "--data", str(data),
                 "--split", *TEST_SPLITS, *extra])  # fmt: skip


def test_the_factor_reaches_every_estimate_of_the_run(mini_data: Path, tmp_path: Path) -> None:
    run = make_random_run(tmp_path / "run")
    assert _calibrate(run, mini_data) == 0
    rec = json.loads((run / "mug" / "student" / CALIBRATION_FILE).read_text())
    k = rec["cov_scale"]
    assert k > 0 and rec["count"] >= 5 and rec["splits"] == list(TEST_SPLITS)
    assert rec["calibrated_in_sample"]["coverage_1sigma"] >= 0.6
    cal = PoseEstimator.from_run(run)
    raw = PoseEstimator.from_run(run, cov_scale=1.0)
    assert cal.config.cov_scale == k and cal.calibration is not None
    assert raw.config.cov_scale == 1.0 and raw.calibration is None
    pts = torch.as_tensor(np.random.default_rng(0).normal(0, 0.2, (2, N_POINTS, 3)) + [0, 0, 2])
    a, b = cal.estimate(pts.float()), raw.estimate(pts.float())
    torch.testing.assert_close(a.cov6, k * b.cov6)
    torch.testing.assert_close(a.rot_std_deg, k**0.5 * b.rot_std_deg)
    torch.testing.assert_close(a.R, b.R)  # the pose itself does not change


def test_eval_reports_the_factor_and_flags_the_split_it_was_fitted_on(
    mini_data: Path, tmp_path: Path
) -> None:
    run = make_random_run(tmp_path / "run")
    before = evaluate_synth(run, mini_data, ransac_iters=16)
    assert before["cov_scale"] == {"mug": 1.0} and "calibration_warnings" not in before
    assert set(before["covariance_crossfit"]) >= {"scales", "coverage_1sigma", "coverage_2sigma"}
    assert _calibrate(run, mini_data, "--dry-run") == 0
    assert not (run / "mug" / "student" / CALIBRATION_FILE).exists()
    assert _calibrate(run, mini_data) == 0
    after = evaluate_synth(run, mini_data, ransac_iters=16)
    assert after["cov_scale"]["mug"] != 1.0
    assert "calibrated on" in after["calibration_warnings"][0]
    held_out = evaluate_synth(run, mini_data, splits=["train"], ransac_iters=16)
    assert "calibration_warnings" not in held_out


def test_a_retrained_student_needs_a_new_calibration(mini_data: Path, tmp_path: Path) -> None:
    run = make_random_run(tmp_path / "run")
    assert _calibrate(run, mini_data) == 0
    make_random_run(run, seed=1)  # the student is retrained: new weights, same folder
    with pytest.raises(DataFormatError, match="rerun `pipspose calibrate`"):
        PoseEstimator.from_run(run)
    assert _calibrate(run, mini_data) == 0  # recalibrating ignores the stale file
    assert PoseEstimator.from_run(run).calibration is not None


def test_too_few_objects_stop_with_one_line_and_write_nothing(
    mini_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = make_random_run(tmp_path / "run")
    argv = ["calibrate", "--run", str(run), "--data", str(mini_data), "--split", "test_noise"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "need >= 5" in err and "mug" in err and len(err.splitlines()) == 1
    assert not (run / "mug" / "student" / CALIBRATION_FILE).exists()
    argv[-1] = "no_such_split"
    assert main(argv) == 2
    assert "no_such_split" in capsys.readouterr().err


def test_a_prediction_records_its_covariance_factor() -> None:
    eye = np.eye(3)
    fields = dict(R=eye, t=np.zeros(3), scale=1.0, extents=np.ones(3), cov6=np.eye(6),
                  rot_std_deg=np.ones(3), trans_std_m=np.ones(3), num_points=10, num_pips_c=1,
                  num_pips_s=1, num_queries=1, num_inliers=1, query_source="pips_s",
                  timings={}, K=eye, image_size=(4, 3), name="f", category="mug",
                  depth_units="mm", cov_scale=2.5, cov_calibrated=True, rgb=None)  # fmt: skip
    d = Prediction(**fields).to_dict()
    assert d["cov_scale"] == 2.5 and d["cov_calibrated"] is True
