"""BopDataset on a hand-made BOP layout (two images), our writer's layout, bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipspose.data.bop import BopDataset, bop_canonical_pose
from pipspose.data.bop_io import ModelInfo
from pipspose.errors import DataFormatError
from tests.data.fixtures.builders import (
    Ball,
    random_rotation,
    render_balls,
    write_occluded_bop,
    write_official_bop,
)

K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
H, W = 480, 640


def frames() -> list[tuple]:
    rng = np.random.default_rng(7)
    out = []
    for k in range(2):
        balls = [
            Ball(1, random_rotation(rng), np.array([-0.08, 0.0, 0.6 + 0.05 * k]), 0.12),
            Ball(5, random_rotation(rng), np.array([0.06, 0.03, 0.7]), 0.18),
        ]
        out.append((render_balls(balls, K, H, W), balls))
    return out


@pytest.fixture(scope="module")
def lmo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("lmo")
    write_official_bop(root, 2, frames(), K, {1: 120.0, 5: 180.0})
    return root


def test_samples_match_ground_truth(lmo: Path) -> None:
    ds = BopDataset(lmo, n_points=200)
    assert len(ds) == 4
    fr = frames()
    for i, s in enumerate(ds):
        ball = fr[i // 2][1][i % 2]
        assert s.obj_id == ball.inst_id and s.category is None
        np.testing.assert_allclose(s.R, ball.R, atol=1e-6)
        np.testing.assert_allclose(s.t, ball.t, atol=1e-6)
        assert s.scale == pytest.approx(ball.s)
        np.testing.assert_allclose(s.size, np.full(3, ball.s / 3**0.5))
        # Observed points lie on the ball: |canonical| = radius within depth quantisation.
        r = np.linalg.norm(s.canonical_of(s.points), axis=1)
        assert np.abs(r - ball.radius).max() < 0.0002 / ball.s + 0.002
        assert 0 < s.visibility < 1
        assert s.source == f"test/000002/{i // 2:06d}#gt{i % 2}"
    assert ds[0].symmetry.axis is not None and ds[1].symmetry.axis is None  # obj 1 has one


def test_targets_restrict_instances(lmo: Path, tmp_path: Path) -> None:
    targets = tmp_path / "targets.json"
    targets.write_text(json.dumps([{"scene_id": 2, "im_id": 1, "obj_id": 5, "inst_count": 1}]))
    ds = BopDataset(lmo, targets=targets, n_points=10)
    assert [(it.im_id, it.gt_id, it.obj_id) for it in ds.items] == [(1, 1, 5)]
    assert len(BopDataset(lmo, targets=lmo / "test_targets_bop19.json")) == 4


def test_canonical_pose_with_off_centre_model() -> None:
    info = ModelInfo(10.0, np.array([0.0, 0.0, 0.0]), np.array([20.0, 40.0, 40.0]))
    R = random_rotation(np.random.default_rng(0))
    t_mm = np.array([5.0, -3.0, 700.0])
    Rc, tc, s, size = bop_canonical_pose(R, t_mm, info)
    x_model = np.array([3.0, 7.0, 11.0])  # any model point, mm
    x_can = (x_model - np.array([10.0, 20.0, 20.0])) / (1000 * s)
    np.testing.assert_allclose(s * Rc @ x_can + tc, (R @ x_model + t_mm) / 1000)
    assert s == pytest.approx(0.06)


@pytest.fixture
def copy(lmo: Path, tmp_path: Path) -> Path:
    shutil.copytree(lmo, tmp_path / "lmo")
    return tmp_path / "lmo"


def scene(root: Path) -> Path:
    return root / "test" / "000002"


def test_truncated_depth_and_skip_bad(copy: Path) -> None:
    p = scene(copy) / "depth" / "000001.png"
    p.write_bytes(p.read_bytes()[:120])
    ds = BopDataset(copy, n_points=8)
    with pytest.raises(DataFormatError, match="000001.png"):
        ds[2]
    ok = BopDataset(copy, n_points=8, skip_bad=True)
    assert len(ok) == 2 and len(ok.report) == 1 and "depth/000001.png" in ok.report[0].error


def test_mask_with_unknown_values(copy: Path) -> None:
    p = scene(copy) / "mask_visib" / "000000_000001.png"
    m = np.array(Image.open(p))
    m[m > 0] = 7
    Image.fromarray(m).save(p)
    with pytest.raises(DataFormatError, match=r"000000_000001.png: mask values \[7\]"):
        BopDataset(copy, n_points=8)[1]


def test_empty_mask(copy: Path) -> None:
    p = scene(copy) / "mask_visib" / "000000_000000.png"
    Image.fromarray(np.zeros((H, W), np.uint8)).save(p)
    with pytest.raises(DataFormatError, match=r"000000_000000.png: empty mask"):
        BopDataset(copy, n_points=8)[0]


def test_depth_in_metres(copy: Path) -> None:
    p = scene(copy) / "depth" / "000000.png"
    raw = np.array(Image.open(p))
    Image.fromarray((raw > 0).astype(np.uint16)).save(p)  # 1 unit * 0.1 = 0.1 mm
    with pytest.raises(DataFormatError, match=r"depth/000000.png: .*look like metres"):
        BopDataset(copy, n_points=8)[0]


def test_mismatched_sizes(copy: Path) -> None:
    Image.fromarray(np.zeros((H, W + 4, 3), np.uint8)).save(scene(copy) / "rgb" / "000000.png")
    with pytest.raises(DataFormatError, match=r"depth/000000.png: image size 640x480 differs"):
        BopDataset(copy, n_points=8)[0]


def test_missing_files(copy: Path) -> None:
    (scene(copy) / "mask_visib" / "000001_000000.png").unlink()
    with pytest.raises(DataFormatError, match=r"000001_000000.png: missing mask"):
        BopDataset(copy, n_points=8)[2]
    (scene(copy) / "scene_gt.json").unlink()
    with pytest.raises(DataFormatError, match=r"scene_gt.json: file not found"):
        BopDataset(copy)
    (copy / "models" / "models_info.json").write_text("{")
    with pytest.raises(DataFormatError, match=r"models_info.json: invalid JSON"):
        BopDataset(copy)


def test_round_trip_through_bop_io_writers(tmp_path: Path) -> None:
    """Synthetic frame -> BOP files via pipspose's writers -> loader: poses within
    quantisation and canonical coordinates of the points agree with the pose."""
    from pipspose.data import bop_io

    (sc, balls), _ = frames()
    sd = bop_io.scene_dir(tmp_path, "test", 3)
    (sd / "rgb").mkdir(parents=True)
    (sd / "mask_visib").mkdir()
    Image.fromarray(sc.rgb).save(sd / "rgb" / "000004.png")
    bop_io.write_depth_png(sd / "depth" / "000004.png", sc.depth_m * 1000.0, 0.1)
    bop_io.write_scene_camera(sd / "scene_camera.json", {4: bop_io.CameraInfo(K, 0.1)})
    bop_io.write_scene_gt(
        sd / "scene_gt.json", {4: [bop_io.GtPose(b.inst_id, b.R, b.t * 1000) for b in balls]}
    )
    for g, b in enumerate(balls):
        m = (sc.mask == b.inst_id).astype(np.uint8) * 255
        Image.fromarray(m).save(sd / "mask_visib" / f"000004_{g:06d}.png")
    e = {b.inst_id: 1000 * b.s / 3**0.5 for b in balls}
    bop_io.write_models_info(
        bop_io.models_info_path(tmp_path, "models"),
        {k: ModelInfo(v * 3**0.5, np.full(3, -v / 2), np.full(3, v)) for k, v in e.items()},
    )
    ds = BopDataset(tmp_path, n_points=64)
    for s, b in zip(ds, balls, strict=True):
        np.testing.assert_allclose(s.R, b.R, atol=1e-6)
        np.testing.assert_allclose(s.t, b.t, atol=1e-6)
        r = np.linalg.norm(s.canonical_of(s.points), axis=1)
        assert np.abs(r - b.radius).max() < 0.0002 / b.s + 0.002
        assert np.isnan(s.visibility)  # no scene_gt_info.json written


# ------------------------------------------- nearly invisible instances, BOP19 targets


@pytest.fixture(scope="module")
def occluded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 images, 5 GT instances; image 0's gt 1 (object 8) shows 6 pixels (visib 0.0085)."""
    return write_occluded_bop(tmp_path_factory.mktemp("occluded"))


def test_one_unusable_instance_skips_only_itself(occluded: Path) -> None:
    ds = BopDataset(occluded, n_points=8, skip_bad=True)
    assert [(it.im_id, it.gt_id) for it in ds.items] == [(0, 0), (0, 2), (1, 0), (1, 1)]
    assert ds.report == []  # no image is lost
    (bad,) = ds.skipped_instances
    assert bad.source == "test/000002/000000#gt1" and bad.obj_id == 8
    assert "6 pixels with depth, fewer than min_points=32" in bad.error
    assert len(ds) + len(ds.skipped_instances) == 5  # the files' GT instances


def test_a_bad_image_still_skips_the_whole_image(occluded: Path, tmp_path: Path) -> None:
    root = tmp_path / "occ"
    shutil.copytree(occluded, root)
    p = scene(root) / "depth" / "000001.png"
    p.write_bytes(p.read_bytes()[:120])
    ds = BopDataset(root, n_points=8, skip_bad=True)
    assert [(it.im_id, it.gt_id) for it in ds.items] == [(0, 0), (0, 2)]
    assert len(ds.report) == 1 and "depth/000001.png" in ds.report[0].error
    assert len(ds.skipped_instances) == 1


def test_targets_take_the_inst_count_most_visible(occluded: Path, tmp_path: Path) -> None:
    # Object 8 in image 0: gt 1 (visib 0.0085, listed first) and gt 2 (0.93), inst_count 1.
    ds = BopDataset(occluded, targets=occluded / "test_targets_bop19.json", n_points=8)
    assert [(it.im_id, it.gt_id, it.obj_id) for it in ds.items] == [
        (0, 0, 1), (0, 2, 8), (1, 0, 1), (1, 1, 8),
    ]  # fmt: skip
    assert ds[1].visibility > 0.9
    targets = tmp_path / "t.json"
    targets.write_text(json.dumps([{"scene_id": 2, "im_id": 0, "obj_id": 8, "inst_count": 2}]))
    both = BopDataset(occluded, targets=targets, n_points=8)
    assert [it.gt_id for it in both.items] == [1, 2]
    # Choosing the most visible needs scene_gt_info.json; without it, the file is named.
    root = tmp_path / "noinfo"
    shutil.copytree(occluded, root)
    (scene(root) / "scene_gt_info.json").unlink()
    with pytest.raises(DataFormatError, match=r"scene_gt_info.json: image 0: object 8 has 2"):
        BopDataset(root, targets=root / "test_targets_bop19.json")
    assert len(BopDataset(root, targets=targets)) == 2  # inst_count covers them all


def test_no_scene_or_no_target_is_an_error(occluded: Path, tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match=r"no BOP scenes .*found models/, models_eval/"):
        BopDataset(occluded, split="train")
    targets = tmp_path / "t.json"
    targets.write_text(json.dumps([{"scene_id": 9, "im_id": 0, "obj_id": 8, "inst_count": 1}]))
    with pytest.raises(DataFormatError, match=r"test: none of the targets of .*t.json in scenes"):
        BopDataset(occluded, targets=targets)
