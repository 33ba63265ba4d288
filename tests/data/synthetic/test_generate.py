"""Generation: determinism across runs and worker counts, resume, formats, CLI."""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipspose.data.synthetic import generate as gen
from pipspose.errors import InputError

MINI = gen.SynthPreset(
    "mini",
    ("can", "mug"),
    gen._frames(6, 2),
    width=64,
    height=48,
    instances=2,
    test_instances=1,
    chamfer_points=300,
)


def _tree(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def clean_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = {}
    for fmt in gen.FORMATS:
        d = tmp_path_factory.mktemp(f"clean_{fmt}")
        gen.generate_dataset(d, MINI, fmt, seed=7, workers=1, progress=False)
        out[fmt] = d
    return out


@pytest.mark.parametrize("fmt", gen.FORMATS)
def test_same_seed_same_bytes_for_any_worker_count(
    fmt: str, clean_runs: dict[str, Path], tmp_path: Path
) -> None:
    res = gen.generate_dataset(tmp_path, MINI, fmt, seed=7, workers=2, progress=False)
    assert res.frames == res.rendered == 14
    assert _tree(tmp_path) == _tree(clean_runs[fmt])


def test_other_seed_other_bytes(clean_runs: dict[str, Path], tmp_path: Path) -> None:
    gen.generate_dataset(tmp_path, MINI, "nocs", seed=8, workers=1, progress=False, figure=False)
    a, b = _tree(tmp_path), _tree(clean_runs["nocs"])
    frame = "CAMERA/train/00000/0000_depth.png"
    assert a[frame] != b[frame]


@pytest.mark.parametrize("fmt", gen.FORMATS)
def test_resume_after_a_killed_run(fmt: str, clean_runs: dict[str, Path], tmp_path: Path) -> None:
    # A "killed" run: only some frames done, no dataset-level files yet.
    gen.generate_dataset(
        tmp_path,
        MINI,
        fmt,
        seed=7,
        progress=False,
        frame_filter=lambda split, i: split == "train" and i < 4,
    )
    assert not (tmp_path / "synth_info.json").exists()
    markers = sorted((tmp_path / "_synth" / "frames" / "train").iterdir())
    assert len(markers) == 4
    # Corrupt it further: a frame lost its marker, one has a truncated file, one lost a file.
    markers[0].unlink()
    files = [json.loads(m.read_text())["files"] for m in markers[1:3]]
    victim = tmp_path / next(iter(files[0]))
    victim.write_bytes(victim.read_bytes()[:10])
    (tmp_path / list(files[1])[-1]).unlink()
    (tmp_path / "_synth" / ".half_written.json.123.tmp").write_text("{")
    res = gen.generate_dataset(tmp_path, MINI, fmt, seed=7, workers=2, progress=False)
    assert res.rendered == 14 - 1  # only the one untouched frame was kept
    assert _tree(tmp_path) == _tree(clean_runs[fmt])
    again = gen.generate_dataset(tmp_path, MINI, fmt, seed=7, workers=1, progress=False)
    assert again.rendered == 0


def test_refuses_a_folder_of_another_dataset(clean_runs: dict[str, Path], tmp_path: Path) -> None:
    shutil.copytree(clean_runs["nocs"], tmp_path / "d")
    with pytest.raises(InputError, match="another preset/seed/format"):
        gen.generate_dataset(tmp_path / "d", MINI, "nocs", seed=99, progress=False)
    with pytest.raises(InputError, match="preset"):
        gen.generate_dataset(tmp_path / "e", "huge", "nocs")
    with pytest.raises(InputError, match="format"):
        gen.generate_dataset(tmp_path / "e", MINI, "coco")
    with pytest.raises(InputError, match="workers"):
        gen.generate_dataset(tmp_path / "e", MINI, "nocs", workers=0)


@pytest.mark.parametrize("fmt", gen.FORMATS)
def test_test_frames_grow_a_folder_in_place(
    fmt: str, clean_runs: dict[str, Path], tmp_path: Path
) -> None:
    grown, fresh = tmp_path / "grown", tmp_path / "fresh"
    shutil.copytree(clean_runs[fmt], grown)
    res = gen.generate_dataset(grown, MINI, fmt, seed=7, progress=False, test_frames=4)
    assert res.frames == 6 + 4 * 4 and res.rendered == 4 * 2  # only the new test frames
    # The same bytes as a folder generated with 4 test frames from the start ...
    gen.generate_dataset(fresh, MINI.with_test_frames(4), fmt, seed=7, progress=False)
    assert _tree(grown) == _tree(fresh)
    info = json.loads((grown / "synth_info.json").read_text())
    assert info["splits"] == {"train": 6, **{s: 4 for s in gen.SPLITS if s != "train"}}
    # ... and the training split and the first test frames are those of the clean run.
    old = _tree(clean_runs[fmt])
    same = [k for k in old if "/frames/" in k]  # every frame's record of the clean run
    assert same and all(_tree(grown)[k] == old[k] for k in same)
    if fmt == "nocs":
        train = [k for k in old if k.startswith("CAMERA/train/")]
        assert train and all(_tree(grown)[k] == old[k] for k in train)


def test_test_frames_never_shrink_a_folder(clean_runs: dict[str, Path], tmp_path: Path) -> None:
    shutil.copytree(clean_runs["nocs"], tmp_path / "d")
    gen.generate_dataset(tmp_path / "d", MINI, "nocs", seed=7, progress=False, test_frames=3)
    with pytest.raises(InputError, match=r"holds 3 frames in each test split.*--test-frames"):
        gen.generate_dataset(tmp_path / "d", MINI, "nocs", seed=7, progress=False)
    with pytest.raises(InputError, match="another preset"):  # train is still compared
        five = dataclasses.replace(MINI, frames=gen._frames(5, 3))
        gen.generate_dataset(tmp_path / "d", five, "nocs", seed=7, progress=False)
    for bad in (0, -2, True, 2.5):
        with pytest.raises(InputError, match="test frames must be an int >= 1"):
            gen.generate_dataset(tmp_path / "e", MINI, "nocs", test_frames=bad)  # type: ignore[arg-type]


def test_nocs_frames_read_back(clean_runs: dict[str, Path]) -> None:
    from pipspose.data.nocs_io import read_nocs_frame

    root = clean_runs["nocs"]
    info = json.loads((root / "synth_info.json").read_text())
    marker = json.loads((root / "_synth/frames/test_occlusion/000000.json").read_text())
    frame = read_nocs_frame(root / "CAMERA/test_occlusion/00000", 0, kind="camera")
    assert frame.pose_source == "sidecar"
    (inst,) = frame.instances
    assert inst.cls_id == info["classes"][marker["objects"][0]["category"]]["cls_id"]
    R = inst.RT[:3, :3] / np.cbrt(np.linalg.det(inst.RT[:3, :3]))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.norm(inst.scales) == pytest.approx(1.0)
    visible = int((frame.mask == inst.inst_id).sum())
    assert visible < 0.5 * marker["objects"][0]["px_count_all"]
    model = root / "obj_models/train/02946921/can_train_000/model.obj"
    assert model.is_file() and (model.parent / "bbox.txt").is_file()


def test_bop_files_read_back(clean_runs: dict[str, Path]) -> None:
    from pipspose.data import bop_io

    root = clean_runs["bop"]
    gt = bop_io.read_scene_gt(root / "train/000000/scene_gt.json")
    info = bop_io.read_scene_gt_info(root / "train/000000/scene_gt_info.json")
    cams = bop_io.read_scene_camera(root / "train/000000/scene_camera.json")
    assert sorted(gt) == sorted(info) == sorted(cams) == list(range(6))
    models = bop_io.read_models_info(bop_io.models_info_path(root))
    g = gt[0][0]
    ply = bop_io.read_ply_model(bop_io.model_path(root, g.obj_id))
    # ShapeNet-C scale: the model's box diagonal is 1 m = 1000 mm.
    ext = ply.vertices.max(axis=0) - ply.vertices.min(axis=0)
    assert np.linalg.norm(ext) == pytest.approx(1000.0, rel=1e-5)
    assert models[g.obj_id].symmetries_continuous  # the can turns about y
    np.testing.assert_allclose(g.R @ g.R.T, np.eye(3), atol=1e-9)
    depth = bop_io.read_depth_png(bop_io.depth_path(root, "train", 0, 0), cams[0].depth_scale)
    from PIL import Image

    visib = np.asarray(Image.open(root / "train/000000/mask_visib/000000_000000.png")) > 0
    z = depth[visib & (depth > 0)]
    # The visible surface lies within the object's bounding sphere (radius 500 mm).
    assert len(z) == info[0][0].px_count_visib
    assert np.all(np.abs(z - g.t[2]) < 500.0 + 5.0)
    assert info[0][0].px_count_visib <= info[0][0].px_count_all
    targets = bop_io.read_targets(root / "test_noise_targets_bop19.json")
    assert len(targets) == 2


def test_stats_saved_with_the_data(clean_runs: dict[str, Path]) -> None:
    stats = json.loads((clean_runs["nocs"] / "synth_stats.json").read_text())
    assert set(stats) == set(gen.SPLITS)
    assert stats["test_occlusion"]["summary"]["fraction_occlusion_over_50"] == 1.0
    assert stats["test_noise"]["summary"]["fraction_noise_over_2mm"] == 1.0
    nov, tr = stats["test_novel_shape"]["summary"], stats["train"]["summary"]
    assert nov["chamfer_mm"]["mean"] > 0 and tr["chamfer_mm"]["mean"] > 0
    assert (clean_runs["nocs"] / "dataset_figure.png").stat().st_size > 10_000


def test_cli_synth(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pipspose.commands import data_cmd

    monkeypatch.setitem(gen.PRESETS, "tiny", MINI)
    parser = argparse.ArgumentParser()
    data_cmd.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        [
            "data",
            "synth",
            "--preset",
            "tiny",
            "--format",
            "bop",
            "--out",
            str(tmp_path),
            "--seed",
            "3",
            "--no-progress",
        ]
    )
    assert args.func(args) == 0
    assert json.loads((tmp_path / "synth_info.json").read_text())["seed"] == 3
    more = parser.parse_args(["data", "synth", "--format", "bop", "--out", str(tmp_path),
                              "--seed", "3", "--no-progress", "--test-frames", "3"])  # fmt: skip
    assert more.func(more) == 0
    info = json.loads((tmp_path / "synth_info.json").read_text())
    assert info["splits"]["test_noise"] == 3 and info["splits"]["train"] == 6


def test_tabletop_scenes(tmp_path: Path) -> None:
    from pipspose.data.nocs_io import read_nocs_frame

    preset = gen.SynthPreset(
        "mini_table",
        ("bowl", "mug", "can"),
        gen._frames(2, 1),
        width=96,
        height=72,
        instances=2,
        test_instances=1,
        scale="tabletop",
        objects_per_frame=(2, 3),
        chamfer_points=300,
    )
    gen.generate_dataset(tmp_path, preset, "nocs", seed=1, progress=False, figure=False)
    info = json.loads((tmp_path / "synth_info.json").read_text())
    assert all(0.1 <= i["size_m"] <= 0.3 for i in info["instances"])
    frame = read_nocs_frame(tmp_path / "CAMERA/train/00000", 0, kind="camera")
    assert 2 <= len(frame.instances) <= 3
    sizes = {i["model_name"]: i["size_m"] for i in info["instances"]}
    for inst in frame.instances:
        s = np.cbrt(np.linalg.det(inst.RT[:3, :3]))
        assert s == pytest.approx(sizes[inst.model_name.split("/")[1]], rel=1e-9)


@pytest.mark.slow
def test_cli_killed_halfway_then_rerun(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys
    import time

    cmd = [
        sys.executable,
        "-m",
        "pipspose",
        "data",
        "synth",
        "--preset",
        "tiny",
        "--format",
        "nocs",
        "--workers",
        "2",
        "--no-progress",
    ]
    subprocess.run([*cmd, "--out", str(tmp_path / "clean")], check=True, capture_output=True)
    proc = subprocess.Popen([*cmd, "--out", str(tmp_path / "killed")], start_new_session=True)
    frames = tmp_path / "killed" / "_synth" / "frames" / "train"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(frames.glob("*.json"))) < 20:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "killed" / "synth_info.json").exists()
    subprocess.run([*cmd, "--out", str(tmp_path / "killed")], check=True, capture_output=True)
    assert _tree(tmp_path / "killed") == _tree(tmp_path / "clean")


def test_cli_stats_reads_the_generated_data(clean_runs: dict[str, Path], tmp_path: Path) -> None:
    from pipspose.commands import data_cmd

    parser = argparse.ArgumentParser()
    data_cmd.add_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "stats.json"
    args = parser.parse_args(["data", "stats", str(clean_runs["bop"]), "--json-out", str(out)])
    assert args.func(args) == 0
    assert json.loads(out.read_text())["images"] == 14
