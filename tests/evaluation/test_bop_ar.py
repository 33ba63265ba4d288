"""BOP19 AR: a frozen results file re-scored to frozen numbers, matching rules, targets."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from pipspose.errors import DataFormatError, DegenerateInputError
from pipspose.evaluation.bop_ar import (
    MSPD_THRESHOLDS,
    MSSD_THRESHOLDS,
    ErrorGroup,
    evaluate_bop19,
    match_group,
    score_groups,
    valid_gt_mask,
)
from pipspose.evaluation.bop_results import BopEstimate
from tests.evaluation.data.bop_fixture import GT, AnalyticRenderer, build_dataset

FROZEN_CSV = Path(__file__).parent / "data" / "bop_results_frozen.csv"

# Frozen numbers for FROZEN_CSV on the fixture dataset (5 targets), with the analytic
# renderer. MSSD/MSPD recalls and the matching were re-derived with a private transcription
# of bop_toolkit's pose_error.mssd/mspd, pose_matching.match_poses and the
# eval_calc_scores flow; VSD with its pose_error.vsd/visibility on the same depth images
# (docs/_parts/bopeval.md). Counts of matched targets, divided by 5 below.
FROZEN_MSSD = [2, 3, 3, 3, 3, 3, 4, 4, 4, 4]
FROZEN_MSPD = [3, 4, 4, 4, 4, 4, 4, 4, 4, 4]
FROZEN_VSD = [  # rows tau = 0.05..0.50, columns theta = 0.05..0.50
    [1, 3, 3, 3, 3, 4, 4, 4, 4, 4],
    [1, 3, 3, 3, 4, 4, 4, 4, 4, 4],
    [1, 3, 3, 4, 4, 4, 4, 4, 4, 4],
    [2, 3, 3, 4, 4, 4, 4, 4, 4, 4],
    [2, 3, 3, 4, 4, 4, 4, 4, 4, 4],
    [2, 3, 3, 4, 4, 4, 4, 4, 4, 4],
    [2, 3, 4, 5, 5, 5, 5, 5, 5, 5],
    [2, 4, 4, 5, 5, 5, 5, 5, 5, 5],
    [2, 4, 4, 5, 5, 5, 5, 5, 5, 5],
    [2, 4, 4, 5, 5, 5, 5, 5, 5, 5],
]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_dataset(tmp_path_factory.mktemp("bop") / "tiny")


def _gt_estimates() -> list[BopEstimate]:
    return [
        BopEstimate(1, im, obj, 1.0, R, t, 0.1)
        for im, gts in GT.items()
        for obj, R, t, visib in gts
        if visib >= 0.1
    ]


def test_frozen_results_rescored_to_frozen_numbers(dataset: Path) -> None:
    s = evaluate_bop19(dataset, FROZEN_CSV, renderer=AnalyticRenderer())
    assert (s.n_targets, s.n_estimates, s.n_ignored) == (5, 5, 3)
    np.testing.assert_array_equal(s.recalls_mssd, np.array(FROZEN_MSSD) / 5)
    np.testing.assert_array_equal(s.recalls_mspd, np.array(FROZEN_MSPD) / 5)
    np.testing.assert_array_equal(s.recalls_vsd, np.array(FROZEN_VSD) / 5)
    assert s.ar_mssd == pytest.approx(0.66, abs=1e-15)
    assert s.ar_mspd == pytest.approx(0.78, abs=1e-15)
    assert s.ar_vsd == pytest.approx(0.778, abs=1e-15)
    assert s.ar == pytest.approx((0.778 + 0.66 + 0.78) / 3, abs=1e-15)
    assert s.average_time_per_image == 0.375  # images with 0.5 s and 0.25 s


def test_identity_results_give_ar_one(dataset: Path) -> None:
    s = evaluate_bop19(dataset, _gt_estimates(), renderer=AnalyticRenderer())
    assert s.ar == 1.0 and s.ar_vsd == 1.0 and s.ar_mssd == 1.0 and s.ar_mspd == 1.0
    assert s.n_targets == 5 and s.n_ignored == 0


def test_targets_default_to_visible_gt_instances(dataset: Path, tmp_path: Path) -> None:
    root = tmp_path / "no_targets"
    shutil.copytree(dataset, root)
    (root / "test_targets_bop19.json").unlink()
    a = evaluate_bop19(root, FROZEN_CSV, renderer=AnalyticRenderer())
    b = evaluate_bop19(dataset, FROZEN_CSV, renderer=AnalyticRenderer())
    assert a.n_targets == 5  # the 5 %-visible box of image 0 is no target
    assert a.to_dict()["recalls_vsd"] == b.to_dict()["recalls_vsd"] and a.ar == b.ar


def test_only_top_inst_count_estimates_are_evaluated(dataset: Path) -> None:
    ests = _gt_estimates()
    wrong = BopEstimate(1, 0, 1, 2.0, GT[0][0][1], GT[0][0][2] + [300.0, 0, 0], 0.1)
    s = evaluate_bop19(dataset, [wrong, *ests], renderer=AnalyticRenderer())
    # Image 0 has inst_count 1 for object 1: the wrong, higher-scored estimate is the one
    # evaluated, the exact one is dropped, so 4 of 5 targets are found at every threshold.
    assert s.n_ignored == 1
    np.testing.assert_array_equal(s.recalls_mssd, np.full(10, 0.8))
    np.testing.assert_array_equal(s.recalls_mspd, np.full(10, 0.8))


def test_dataset_without_models_info(dataset: Path, tmp_path: Path) -> None:
    root = tmp_path / "broken"
    shutil.copytree(dataset, root)
    (root / "models_eval" / "models_info.json").unlink()
    with pytest.raises(DataFormatError) as info:
        evaluate_bop19(root, FROZEN_CSV, renderer=AnalyticRenderer())
    assert str(root / "models_eval" / "models_info.json") in str(info.value)
    assert "file not found" in str(info.value)


def test_target_image_missing_from_scene_gt(dataset: Path, tmp_path: Path) -> None:
    root = tmp_path / "missing"
    shutil.copytree(dataset, root)
    (root / "test_targets_bop19.json").write_text(
        '[{"scene_id": 1, "im_id": 7, "obj_id": 1, "inst_count": 1}]'
    )
    with pytest.raises(DataFormatError, match=r"scene_gt.json: image 7 of the targets missing"):
        evaluate_bop19(root, FROZEN_CSV, renderer=AnalyticRenderer())


# ----------------------------------------------------------------- matching rules
def test_match_strictly_below_threshold() -> None:
    e = np.array([[[0.2]], [[0.2]]])
    out = match_group(e, np.array([0.2, np.nextafter(0.2, 1.0)]), np.array([True]))
    assert out.tolist() == [[-1], [0]]


def test_match_greedy_in_score_order_smallest_error() -> None:
    # Estimate 0 (best score) is closest to GT 1, so estimate 1 has to take GT 0; GT 2 is
    # invalid and never taken even though it would be the best for estimate 2.
    e = np.array([[[0.3, 0.1, 0.9], [0.2, 0.15, 0.9], [0.9, 0.9, 0.01]]])
    out = match_group(e, np.array([0.5]), np.array([True, True, False]))
    assert out.tolist() == [[1, 0, -1]]
    # Ties: the first GT with the smallest error wins, as the toolkit's strict scan does.
    tie = match_group(np.array([[[0.1, 0.1]]]), np.array([0.5]), np.array([True, True]))
    assert tie.tolist() == [[0]]


def _group(obj: int, mssd: list[list[float]], valid: list[bool]) -> ErrorGroup:
    m = np.array(mssd)
    E, G = m.shape
    return ErrorGroup(
        1,
        0,
        obj,
        np.linspace(1, 0, E),
        np.arange(G),
        np.array(valid),
        np.ones((E, G, 10)),
        m,
        np.full((E, G), np.inf),
    )


def test_recall_is_pooled_over_targets_not_averaged_per_object() -> None:
    # Object 1: its single target found; object 2: none of 3 found. Pooled 1/4, while the
    # mean of per-object recalls would be (1 + 0) / 2.
    groups = [_group(1, [[0.01]], [True]), _group(2, [[0.9, 0.9, 0.9]], [True, True, True])]
    s = score_groups(groups, n_targets=4)
    np.testing.assert_array_equal(s.recalls_mssd, np.full(10, 0.25))
    assert s.ar_mssd == 0.25 and s.ar_vsd == 0.0 and s.ar_mspd == 0.0
    assert s.ar == pytest.approx(0.25 / 3)
    with pytest.raises(DegenerateInputError, match="n_targets must be > 0"):
        score_groups(groups, n_targets=0)


def test_thresholds_are_the_toolkit_constants() -> None:
    np.testing.assert_array_equal(MSSD_THRESHOLDS, np.arange(0.05, 0.51, 0.05))
    np.testing.assert_array_equal(MSPD_THRESHOLDS, [5, 10, 15, 20, 25, 30, 35, 40, 45, 50])
    assert MSSD_THRESHOLDS[5] == 0.3 and MSSD_THRESHOLDS[2] == 0.15000000000000002


def test_valid_gt_keeps_most_visible_per_object() -> None:
    valid = valid_gt_mask([1, 2, 1, 1, 2], [0.3, 0.1, 0.7, 0.3, 0.9], {1: 2, 2: 1})
    assert valid.tolist() == [True, False, True, False, True]  # tie 0.3: first gt_id wins
