"""``pipspose predict``: a random-weight run on hand-made frames (outputs, directories,
BOP rows, one-line errors with exit status 2 and nothing written), frame matching, and
(slow) the newcomer's path: ``data synth --preset tiny``, a 2-step ``train all``, then
``predict`` on one of its frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from pipspose.cli import main
from pipspose.evaluation.bop_results import read_bop_results
from pipspose.pose.estimator import EstimatorConfig, PoseEstimator
from pipspose.pose.frame_files import match_frames
from pipspose.testing import make_random_run
from tests.pose.fakes import ExactField, GridSampler

H, W = 60, 80
CAM = {"fx": 70.0, "fy": 70.0, "cx": 39.5, "cy": 29.5}


@pytest.fixture(scope="module")
def random_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run folder (category mug) with random-weight student and sampler checkpoints
    in the trainer's format."""
    # 64 voxels (h = 4): fast
    return make_random_run(tmp_path_factory.mktemp("predict_run"), diagonal=0.3, sampler_h=4)


def write_frame(folder: Path, stem: str, seed: int = 0, depth_mm: int = 900) -> dict[str, Path]:
    """A 25x19-pixel tilted face ``depth_mm`` away on a 1.6 m wall, as user files."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), 1600, np.uint16)
    mask = np.zeros((H, W), np.uint8)
    v, u = np.mgrid[0:H, 0:W]
    sel = (abs(u - 40) < 13) & (abs(v - 30) < 10)
    depth[sel] = depth_mm + 4 * (u[sel] - 27)
    mask[sel] = 255
    paths = {r: folder / f"{stem}_{r}.png" for r in ("color", "depth", "mask")}
    for r, a in zip(paths, (rgb, depth, mask), strict=True):
        Image.fromarray(a).save(paths[r])
    return paths


def _args(files: dict[str, Path], cam: Path, run: Path, out: Path, *extra: str) -> list[str]:
    return [
        "predict", "--rgb", str(files["color"]), "--depth", str(files["depth"]),
        "--mask", str(files["mask"]), "--camera", str(cam), "--run", str(run),
        "--out", str(out), *extra,
    ]  # fmt: skip


@pytest.fixture
def cam(tmp_path: Path) -> Path:
    p = tmp_path / "cam.json"
    p.write_text(json.dumps(CAM))
    return p


def test_predict_writes_json_overlay_summary_and_bop_row(
    random_run: Path, cam: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    files = write_frame(tmp_path / "in", "000042")
    out, csv = tmp_path / "out", tmp_path / "res.csv"
    rc = main(_args(files, cam, random_run, out, "--category", "mug", "--bop-csv", str(csv),
                    "--scene-id", "3", "--obj-id", "6"))  # fmt: skip
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and lines[0].startswith("000042: mug t=(")
    rec = json.loads((out / "000042.json").read_text())
    assert np.asarray(rec["R"]).shape == (3, 3) and len(rec["t_m"]) == 3
    assert np.allclose(np.asarray(rec["R"]) @ np.asarray(rec["R"]).T, np.eye(3), atol=1e-6)
    assert rec["scale_m"] > 0 and len(rec["size_m"]) == 3
    cov = np.asarray(rec["cov6"])
    assert cov.shape == (6, 6) and np.allclose(cov, cov.T)
    assert len(rec["rot_std_deg"]) == 3 and len(rec["trans_std_m"]) == 3
    assert rec["cov_scale"] == 1.0 and rec["cov_calibrated"] is False  # no calibrate run
    assert "cm (raw), PIPS-S" in lines[0]
    mask = np.asarray(Image.open(files["mask"])) > 0
    assert rec["num_points"] == int(mask.sum()) == 25 * 19  # every mask pixel has depth
    assert {"num_pips_c", "num_pips_s", "query_source"} <= set(rec)
    assert {"load_validate", "sampler", "field", "fit", "total"} <= set(rec["timings_s"])
    assert rec["inputs"]["depth"] == str(files["depth"]) and rec["category"] == "mug"
    # t is near the observed points (the grid is centred on them), whatever the weights
    assert 0.5 < rec["t_m"][2] < 2.5
    overlay = np.asarray(Image.open(out / "000042_overlay.png"))
    rgb = np.asarray(Image.open(files["color"]))
    assert overlay.shape == rgb.shape and (overlay != rgb).any()
    (row,) = read_bop_results(csv)
    assert (row.scene_id, row.im_id, row.obj_id) == (3, 42, 6)
    np.testing.assert_allclose(row.t, np.asarray(rec["t_m"]) * 1000)


def test_a_field_choice_is_used_and_said(
    random_run: Path, cam: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """Without --student, the category's field_choice.json picks the field, and predict
    says which and why."""
    import shutil

    from pipspose.pretrained import FIELD_CHOICE

    run = tmp_path / "run"
    shutil.copytree(random_run, run)
    shutil.copytree(run / "mug" / "student", run / "mug" / "teacher")
    (run / "mug" / FIELD_CHOICE).write_text(
        json.dumps({"field": "teacher", "reason": "validation 5deg5cm: teacher 0.6 > 0.5"})
    )
    files = write_frame(tmp_path / "in", "000007")
    assert main(_args(files, cam, run, tmp_path / "out")) == 0
    out = capsys.readouterr().out
    assert "mug: using the teacher field: validation 5deg5cm: teacher 0.6 > 0.5" in out
    rec = json.loads((tmp_path / "out" / "000007.json").read_text())
    assert rec["inputs"]["student"] == "teacher"


def _exact_estimator(*args: object, **kwargs: object) -> PoseEstimator:
    """Stands in for ``PoseEstimator.from_run``: exact fake networks, pose R = I."""
    one = torch.ones((), dtype=torch.float64)
    field = ExactField(torch.eye(3), torch.tensor([0.0, 0.0, 0.9]), 0.3 * one)
    return PoseEstimator(field, GridSampler(), EstimatorConfig(0.3, n_points=64)).eval()


def test_directories_of_frames_give_one_output_each(
    random_run: Path,
    cam: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(PoseEstimator, "from_run", _exact_estimator)
    folder = tmp_path / "frames"
    for i in range(3):
        write_frame(folder, f"{i:04d}", seed=i)
    (folder / "0000_meta.txt").write_text("ignored\n")
    out = tmp_path / "out"
    files = {"color": folder, "depth": folder, "mask": folder}
    assert main(_args(files, cam, random_run, out)) == 0  # one category: no --category
    names = [f"{i:04d}{s}" for i in range(3) for s in (".json", "_overlay.png")]
    assert sorted(p.name for p in out.iterdir()) == names
    assert len(capsys.readouterr().out.strip().splitlines()) == 3
    for i in range(3):
        rec = json.loads((out / f"{i:04d}.json").read_text())
        np.testing.assert_allclose(rec["R"], np.eye(3), atol=1e-6)
        np.testing.assert_allclose(rec["t_m"], [0.0, 0.0, 0.9], atol=1e-6)
        assert rec["inputs"]["rgb"].endswith(f"{i:04d}_color.png")


def _fails(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


def test_a_bad_frame_stops_everything_before_computing(
    random_run: Path, cam: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    folder = tmp_path / "frames"
    write_frame(folder, "0000")
    write_frame(folder, "0001")
    # metres stored as integers: 2 "mm" everywhere
    Image.fromarray(np.full((H, W), 2, np.uint16)).save(folder / "0001_depth.png")
    out = tmp_path / "out"
    err = _fails(_args({"color": folder, "depth": folder, "mask": folder}, cam, random_run, out),
                 capsys)  # fmt: skip
    assert "0001_depth.png: median valid depth is 0.002 m" in err
    assert "metres or centimetres stored as integers" in err
    assert not out.exists()  # the valid frame 0000 was not estimated either


def test_unknown_category_lists_the_trained_ones(
    random_run: Path, cam: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    files = write_frame(tmp_path / "in", "f")
    err = _fails(_args(files, cam, random_run, tmp_path / "o", "--category", "bowl"), capsys)
    assert "'bowl' is not trained" in err and "(trained: mug)" in err
    bop_run = tmp_path / "bop_run"
    (bop_run / "obj_000001" / "student").mkdir(parents=True)
    (bop_run / "obj_000001" / "student" / "checkpoint.pt").write_bytes(b"")  # never loaded
    err = _fails(_args(files, cam, bop_run, tmp_path / "o"), capsys)
    assert "instance-level (BOP) object" in err and "pipspose eval bop" in err


def test_too_few_depth_points_names_counts(
    random_run: Path, cam: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    files = write_frame(tmp_path / "in", "f")
    depth = np.asarray(Image.open(files["depth"])).copy()
    mask = np.asarray(Image.open(files["mask"])) > 0
    keep = np.argwhere(mask)[:50]
    depth[mask] = 0
    depth[keep[:, 0], keep[:, 1]] = 900
    Image.fromarray(depth).save(files["depth"])
    err = _fails(_args(files, cam, random_run, tmp_path / "o"), capsys)
    assert f"50 of the mask's {int(mask.sum())} pixels have valid depth" in err
    assert ">= 129" in err  # the tiny networks' minimum


def test_bad_camera_and_options(
    random_run: Path, cam: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    files = write_frame(tmp_path / "in", "f")
    big = tmp_path / "big.json"
    big.write_text(json.dumps({**CAM, "cx": 639.5, "cy": 359.5}))
    err = _fails(_args(files, big, random_run, tmp_path / "o"), capsys)
    assert f"{big}: principal point cx = 639.5 is outside the image (width 80)" in err
    err = _fails(_args(files, cam, random_run, tmp_path / "o", "--bop-csv", "x.csv"), capsys)
    assert "--bop-csv needs --scene-id" in err
    err = _fails(_args(files, cam, random_run, tmp_path / "o", "--bop-csv", "x.csv",
                       "--scene-id", "1", "--obj-id", "1"), capsys)  # fmt: skip
    assert "integer image id" in err and "['f']" in err
    err = _fails(_args(files, cam, random_run, tmp_path / "o", "--depth-scale", "0"), capsys)
    assert "--depth-scale must be a positive number" in err
    err = _fails(_args(files, cam, random_run, cam), capsys)
    assert f"--out {cam} is a file" in err


def test_match_frames_by_stem(tmp_path: Path) -> None:
    for d, suffix in (("rgb", "_color"), ("depth", ""), ("mask", "_mask")):
        (tmp_path / d).mkdir()
        for i in (1, 2):
            Image.fromarray(np.zeros((2, 2), np.uint8)).save(tmp_path / d / f"{i:03d}{suffix}.png")
    frames = match_frames(tmp_path / "rgb", tmp_path / "depth", tmp_path / "mask")
    assert [f.name for f in frames] == ["001", "002"]
    assert frames[1].rgb.name == "002_color.png" and frames[1].mask.name == "002_mask.png"
    one = match_frames(tmp_path / "rgb", tmp_path / "depth", tmp_path / "mask" / "001_mask.png")
    assert all(f.mask.name == "001_mask.png" for f in one)  # a file is shared by every frame
    (tmp_path / "depth" / "002.png").unlink()
    with pytest.raises(Exception, match=r"no depth file for frame\(s\) \['002'\]"):
        match_frames(tmp_path / "rgb", tmp_path / "depth", tmp_path / "mask")
    with pytest.raises(Exception, match="--mask: no such file"):
        match_frames(tmp_path / "rgb", tmp_path / "depth", tmp_path / "nope")


# --------------------------------------------------------------------- slow path


def _user_files_from_nocs(frame: Path, out: Path) -> tuple[dict[str, Path], Path, int]:
    """Turn a synthetic NOCS frame (CAMERA depth encoding, id mask, K in the sidecar)
    into what a user has: colour PNG, uint16 mm depth PNG, id mask, camera JSON."""
    out.mkdir(parents=True, exist_ok=True)
    stem = frame.name
    d = np.asarray(Image.open(f"{frame}_depth.png")).astype(np.int64)
    depth = 256 * d[..., 1] + d[..., 0]
    depth[depth == 32001] = 0  # the CAMERA encoding's "no depth"
    files = {"color": out / f"{stem}_color.png", "depth": out / f"{stem}_depth.png",
             "mask": out / f"{stem}_mask.png"}  # fmt: skip
    Image.open(f"{frame}_color.png").save(files["color"])
    Image.fromarray(depth.astype(np.uint16)).save(files["depth"])
    Image.open(f"{frame}_mask.png").save(files["mask"])
    gt = json.loads(Path(f"{frame}_gt.json").read_text())
    cam = out / "camera.json"
    cam.write_text(json.dumps({"K": gt["K"]}))
    return files, cam, int(gt["inst_ids"][0])


@pytest.mark.slow
def test_newcomer_path_tiny_synth_two_step_run(
    tmp_path_factory: pytest.TempPathFactory, capsys: pytest.CaptureFixture
) -> None:
    root = tmp_path_factory.mktemp("predict_e2e")
    data, run = root / "data", root / "run"
    assert main(["data", "synth", "--preset", "tiny", "--format", "nocs", "--out", str(data),
                 "--workers", "2", "--no-progress"]) == 0  # fmt: skip
    assert main(["train", "all", "--preset", "tiny", "--data", str(data), "--out", str(run),
                 "--max-steps", "2"]) == 0  # fmt: skip
    cats = sorted(p.name for p in run.iterdir() if (p / "student").is_dir())
    cls_id = {"bottle": "1", "laptop": "5", "mug": "6"}[cats[0]]
    metas = sorted((data / "CAMERA" / "test_holdout_pose").rglob("*_meta.txt"))
    meta = next(m for m in metas if m.read_text().split()[1] == cls_id)
    files, cam, inst = _user_files_from_nocs(meta.with_name(meta.name[:4]), root / "user")
    out = root / "out"
    capsys.readouterr()
    rc = main(_args(files, cam, run, out, "--category", cats[0], "--instance", str(inst)))
    assert rc == 0 and capsys.readouterr().out.startswith(f"{meta.name[:4]}: {cats[0]}")
    rec = json.loads((out / f"{meta.name[:4]}.json").read_text())
    for k in ("R", "t_m", "scale_m", "size_m", "cov6", "rot_std_deg", "trans_std_m",
              "num_pips_c", "num_pips_s", "timings_s"):  # fmt: skip
        assert k in rec, k
    # The user-file path (uint16 mm PNG, camera JSON, id mask) gives the pose that the
    # estimator gives on the frame's arrays in metres, with the same seed.
    d = np.asarray(Image.open(meta.with_name(f"{meta.name[:4]}_depth.png"))).astype(np.int64)
    depth_m = np.where(256 * d[..., 1] + d[..., 0] == 32001, 0, 256 * d[..., 1] + d[..., 0])
    ids = np.asarray(Image.open(meta.with_name(f"{meta.name[:4]}_mask.png")))[..., 0]
    K = np.asarray(json.loads(cam.read_text())["K"])
    est = PoseEstimator.from_run(run, category=cats[0])
    metres = (depth_m * 1e-3).astype(np.float32)  # the library's depth dtype
    ref = est.estimate_rgbd(None, metres, ids == inst, K)  # seeded by config.seed = 0
    np.testing.assert_allclose(rec["R"], ref.R[0].numpy(), atol=1e-6)
    np.testing.assert_allclose(rec["t_m"], ref.t[0].numpy(), atol=1e-6)
    assert rec["num_points"] == int(((ids == inst) & (depth_m > 0)).sum())
    overlay = np.asarray(Image.open(out / f"{meta.name[:4]}_overlay.png"))
    assert (overlay != np.asarray(Image.open(files["color"]))).any()
    # The benchmark's own files work as they are: packed depth, id mask, K in the sidecar.
    nocs = {r: meta.with_name(f"{meta.name[:4]}_{r}.png") for r in ("color", "depth", "mask")}
    gt_json = meta.with_name(f"{meta.name[:4]}_gt.json")
    rc = main(_args(nocs, gt_json, run, root / "out2", "--category", cats[0], "--instance",
                    str(inst), "--depth-encoding", "nocs_camera"))  # fmt: skip
    rec2 = json.loads((root / "out2" / f"{meta.name[:4]}.json").read_text())
    assert rc == 0 and rec2["R"] == rec["R"] and rec2["t_m"] == rec["t_m"]
