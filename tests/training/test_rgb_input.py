"""The ``rgb="colour"`` input end to end: each point's pixel colour travels from the
loader through the training set, the teacher, the pseudo ground truth and the student
into the estimator, unrotated by the augmentation; geometry-only runs and old run
folders are unchanged; mismatched settings are refused with what to do."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pipspose.cli import main
from pipspose.data.nocs import NocsDataset
from pipspose.errors import DataFormatError, InputError
from pipspose.nn.colour import ColourPointFeatures, colour_features, pixel_colours
from pipspose.pose.estimator import PoseEstimator
from pipspose.runs.evaluate import evaluate_synth
from pipspose.runs.run_folder import check_run_config
from pipspose.runs.train import run_training
from pipspose.testing import torch_threads
from pipspose.training.checkpoint import load_checkpoint
from pipspose.training.data import load_training_set, training_set_from_samples
from pipspose.training.stages import TeacherStage
from tests.training.conftest import small_run_config


@pytest.fixture(scope="module")
def colour_run(mini_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("rgb_run") / "run"
    cfg = small_run_config(mini_data, categories=("mug",)).with_rgb("colour")
    with torch_threads(1):
        run_training(cfg, "all", run, "cpu", False)
    return run


def _load(data: Path, rgb: str):
    return load_training_set(data, "train", "mug", 160, torch.Generator().manual_seed(0), rgb=rgb)


def test_loader_colours_are_the_pixels_of_the_points(mini_data: Path) -> None:
    folder = mini_data / "CAMERA" / "train"
    ds = NocsDataset(folder, kind="camera", n_points=160, sampling="fps", seed=0)
    s = ds[0]
    frame = ds.frames[ds.items[0][0]]
    from pipspose.data.nocs_read import read_nocs_frame

    rgb = read_nocs_frame(frame.folder, frame.index, kind="camera").rgb
    assert s.colors is not None and s.colors.shape == (160, 3)
    np.testing.assert_array_equal(s.colors, pixel_colours(rgb, s.pixels))


def test_training_set_features_follow_the_samples_and_leave_the_points_alone(
    mini_data: Path,
) -> None:
    geo, col = _load(mini_data, "none"), _load(mini_data, "colour")
    assert geo.point_feats is None
    assert torch.equal(geo.points, col.points)
    assert col.point_feats is not None and col.point_feats.shape == (len(col), 160, 3)
    assert float(col.point_feats.abs().max()) <= 1.0
    sub = col.index(torch.tensor([2, 0]))
    assert torch.equal(sub.point_feats, col.point_feats[[2, 0]])
    assert geo.index(torch.tensor([1])).point_feats is None


def test_a_sample_without_colours_is_named(mini_data: Path) -> None:
    folder = mini_data / "CAMERA" / "train"
    ds = NocsDataset(folder, kind="camera", n_points=160, sampling="fps", seed=0)
    a, b = ds[0], ds[1]
    b.colors = None
    with pytest.raises(InputError, match=rf"1 of 2 samples have none \(first: {b.source}"):
        training_set_from_samples([a, b], "mug", 0.3, rgb="colour")
    feats = training_set_from_samples([a], "mug", 0.3, rgb="colour").point_feats
    assert torch.equal(feats, colour_features(a.colors[None]))


def test_stage_batches_carry_unrotated_features_and_refuse_a_mismatch(mini_data: Path) -> None:
    cfg = small_run_config(mini_data).with_rgb("colour")
    col = _load(mini_data, "colour")
    st = TeacherStage(
        col, cfg.field, batch_size=2, num_queries=16, rotation_augment=True, rgb="colour"
    )
    g = torch.Generator().manual_seed(4)
    b = st.batch(0, g, 0, 1)
    idx = col.pick(2, torch.Generator().manual_seed(4))
    assert torch.equal(b["rgb"], col.point_feats[idx])  # the same objects, not rotated
    assert not torch.allclose(b["points"], col.points[idx])  # the points were rotated
    assert st.config_dict()["rgb"] == "colour"
    geo_cfg = small_run_config(mini_data)
    assert "rgb" not in TeacherStage(_load(mini_data, "none"), geo_cfg.field).config_dict()
    with pytest.raises(InputError, match=r"rgb='colour' needs field rgb_dim=3.*got rgb_dim=0"):
        TeacherStage(col, geo_cfg.field, rgb="colour")
    with pytest.raises(InputError, match="no point features"):
        TeacherStage(_load(mini_data, "none"), cfg.field, rgb="colour")
    with pytest.raises(InputError, match=r"rgb='none' needs field rgb_dim=0.*3 channels"):
        TeacherStage(col, geo_cfg.field)


def test_colour_run_trains_every_stage_and_the_estimator_uses_the_colours(
    colour_run: Path, mini_data: Path
) -> None:
    for stage in ("teacher", "sampler", "student"):
        assert load_checkpoint(colour_run / "mug" / stage / "checkpoint.pt").step == 2
    assert json.loads((colour_run / "run_config.json").read_text())["rgb"] == "colour"
    est = PoseEstimator.from_run(colour_run)
    assert est.config.rgb == "colour" and est.field.cfg.rgb_dim == 3
    summary = evaluate_synth(colour_run, mini_data)
    assert len(summary["objects"]) > 0 and summary["failed"] == 0

    # One frame through estimate_rgbd: the colour features need no feature module.
    from pipspose.data.nocs_read import read_nocs_frame

    ds = NocsDataset(mini_data / "CAMERA" / "train", kind="camera", n_points=160, seed=0)
    ref = ds.frames[ds.items[0][0]]
    fr = read_nocs_frame(ref.folder, ref.index, kind="camera")
    inst = fr.instances[0].inst_id
    depth = fr.depth_mm.astype(np.float64) / 1000
    pe = est.estimate_rgbd(fr.rgb, depth, fr.mask == inst, fr.K)
    assert pe.R.shape == (1, 3, 3)
    seen = []

    class Spy(torch.nn.Module):  # a feature module runs without autograd, like the field
        def forward(self, image, uv):
            seen.append(torch.is_grad_enabled())
            return ColourPointFeatures()(image, uv)

    est.estimate_rgbd(fr.rgb, depth, fr.mask == inst, fr.K, rgb_features=Spy())
    assert seen == [False]
    with pytest.raises(InputError, match=r"needs rgb \(H, W, 3\)$"):
        est.estimate_rgbd(None, depth, fr.mask == inst, fr.K)
    # Changing the colours changes the estimate's field output: they are really used.
    pts = torch.as_tensor(
        np.stack(
            [
                NocsDataset(mini_data / "CAMERA" / "train", kind="camera", n_points=160, seed=0)[
                    0
                ].points
            ]
        )
    )
    q = pts.clone()
    f = torch.zeros(1, 160, 3)
    assert not torch.allclose(est.field(pts, q, f).coords, est.field(pts, q, f + 0.5).coords)


def test_run_folders_keep_their_rgb_setting(colour_run: Path, mini_data: Path, tmp_path) -> None:
    geo = small_run_config(mini_data, categories=("mug",))
    with pytest.raises(DataFormatError, match=r"rgb: 'colour' -> 'none'"):
        check_run_config(colour_run, geo)
    # A run folder written before the setting existed reads as rgb="none".
    old = geo.to_dict()
    del old["rgb"]
    (tmp_path / "run_config.json").write_text(json.dumps(old))
    check_run_config(tmp_path, geo)
    with pytest.raises(DataFormatError, match=r"rgb: 'none' -> 'colour'"):
        check_run_config(tmp_path, geo.with_rgb("colour"))


def test_cli_train_takes_rgb(mini_data: Path, tmp_path: Path, capsys) -> None:
    argv = ["train", "teacher", "--preset", "tiny", "--data", str(mini_data), "--out",
            str(tmp_path / "r"), "--category", "mug", "--max-steps", "1", "--no-progress",
            "--rgb", "colour"]  # fmt: skip
    assert main(argv) == 0
    ck = load_checkpoint(tmp_path / "r" / "mug" / "teacher" / "checkpoint.pt")
    assert ck.config["stage"]["rgb"] == "colour" and ck.config["stage"]["field"]["rgb_dim"] == 3
    with pytest.raises(SystemExit):
        main([*argv[:-1], "dinov2"])
    assert "invalid choice: 'dinov2'" in capsys.readouterr().err
