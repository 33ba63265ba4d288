"""The covariance calibration factor: cross-fitted coverage on chi-square data, the
calibration.json record, and its checks (schema, value, stale checkpoint)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipspose.errors import DataFormatError, InputError
from pipspose.pose.calibration import (
    CALIBRATION_FILE,
    calibration_record,
    checkpoint_digest,
    crossfit_coverage,
    read_calibration,
    write_calibration,
)
from pipspose.pose.uncertainty import fit_calibration


def _d2(n: int, scale: float, seed: int = 0) -> np.ndarray:
    """Squared distances of an over-confident covariance: chi2(6) times ``scale``."""
    return scale * (np.random.default_rng(seed).standard_normal((n, 6)) ** 2).sum(1)


@pytest.mark.parametrize("folds", [2, 3, 5])
def test_crossfit_recovers_nominal_coverage_and_the_factor(folds: int) -> None:
    c = crossfit_coverage(_d2(6000, 40.0), folds)
    assert c["count"] == 6000 and len(c["scales"]) == folds
    assert c["coverage_1sigma"] == pytest.approx(0.6827, abs=0.02)
    assert c["coverage_2sigma"] == pytest.approx(0.9545, abs=0.01)
    assert all(k == pytest.approx(40.0, rel=0.05) for k in c["scales"])


def test_crossfit_measures_on_left_out_folds_only() -> None:
    # Fold 0 (even indices) tiny, fold 1 huge: each fold's factor comes from the other,
    # so nothing is covered in fold 1 and everything in fold 0.
    d2 = np.where(np.arange(40) % 2 == 0, 1e-3, 1e3)
    c = crossfit_coverage(d2, 2)
    assert c["coverage_1sigma"] == pytest.approx(0.5)
    assert c["scales"][0] == pytest.approx(fit_calibration(d2[1::2]))


def test_crossfit_refuses_too_few_distances() -> None:
    with pytest.raises(InputError, match="2 \\* folds"):
        crossfit_coverage(np.ones(3), 2)


def _ckpt(folder: Path, content: bytes = b"weights") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "checkpoint.pt").write_bytes(content)
    return folder / "checkpoint.pt"


def test_record_makes_the_in_sample_coverage_nominal(tmp_path: Path) -> None:
    ckpt = _ckpt(tmp_path / "student")
    rec = calibration_record(_d2(400, 25.0), ckpt, ["val"], tmp_path)
    assert rec["raw"]["coverage_1sigma"] < 0.05
    assert rec["calibrated_in_sample"]["coverage_1sigma"] == pytest.approx(0.6827, abs=0.01)
    assert rec["cov_scale"] == pytest.approx(25.0, rel=0.15)
    assert rec["checkpoint_sha256"] == checkpoint_digest(ckpt) and rec["splits"] == ["val"]
    with pytest.raises(InputError, match=">= 5"):
        calibration_record(np.ones(4), ckpt, ["val"], tmp_path)


def test_write_read_round_trip_and_missing_file(tmp_path: Path) -> None:
    folder = tmp_path / "student"
    ckpt = _ckpt(folder)
    assert read_calibration(folder) is None
    rec = calibration_record(_d2(50, 3.0), ckpt, ["val"], tmp_path)
    path = write_calibration(folder, rec)
    assert path == folder / CALIBRATION_FILE
    assert read_calibration(folder) == json.loads(json.dumps(rec))


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda r: "{not json", "not a readable JSON"),
        (lambda r: json.dumps({**r, "schema": "other/1"}), "field 'schema'"),
        (lambda r: json.dumps({**r, "cov_scale": -2.0}), "field 'cov_scale'"),
        (lambda r: json.dumps({**r, "cov_scale": "big"}), "field 'cov_scale'"),
        (lambda r: json.dumps({**r, "checkpoint": "gone.pt"}), "gone.pt"),
    ],
)
def test_a_bad_file_names_itself_and_the_field(tmp_path: Path, edit, match: str) -> None:
    folder = tmp_path / "student"
    rec = calibration_record(_d2(50, 3.0), _ckpt(folder), ["val"], tmp_path)
    (folder / CALIBRATION_FILE).write_text(edit(rec))
    with pytest.raises(DataFormatError, match=match) as info:
        read_calibration(folder)
    assert str(info.value).startswith(str(folder / CALIBRATION_FILE))


def test_a_retrained_student_refuses_the_old_factor(tmp_path: Path) -> None:
    folder = tmp_path / "student"
    write_calibration(folder, calibration_record(_d2(50, 3.0), _ckpt(folder), ["v"], tmp_path))
    _ckpt(folder, b"new weights")
    with pytest.raises(DataFormatError, match="rerun `pipspose calibrate`"):
        read_calibration(folder)
