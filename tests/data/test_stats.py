"""dataset_stats and ``pipspose data stats`` on hand-made NOCS and BOP folders."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipspose.data.nocs_io import REAL_K
from pipspose.data.stats import dataset_stats, detect_format
from pipspose.errors import DataFormatError, InputError
from tests.data.fixtures.builders import (
    Ball,
    render_balls,
    write_occluded_bop,
    write_official_bop,
    write_official_nocs,
)

K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])


def balls(k: int) -> list[Ball]:
    near = Ball(1, np.eye(3), np.array([0.0, 0.0, 0.5]), 0.1, cls_id=1, name="bottle_a")
    far = Ball(2, np.eye(3), np.array([0.03 * k, 0.0, 0.7]), 0.15, cls_id=6, name="mug_a")
    return [near, far]


@pytest.fixture(scope="module")
def nocs_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("real")
    for k in range(3):
        b = balls(k)
        sc = render_balls(b, REAL_K, 480, 640)
        if k == 0:  # holes in every other column of the mug: half its pixels lack depth
            sc.depth_m[(sc.mask == 2) & (np.arange(640)[None, :] % 2 == 0)] = 0.0
        write_official_nocs(root / "Real" / "test" / "scene_1", k, sc, b, "real")
    return root


def test_nocs_stats(nocs_root: Path, tmp_path: Path) -> None:
    root = tmp_path / "n"
    shutil.copytree(nocs_root, root)
    (root / "Real" / "test" / "scene_1" / "0002_coord.png").write_bytes(b"\x89PNG")
    st = dataset_stats(root, "nocs")
    assert st["images"] == 2 and st["instances"] == 4
    assert st["per_category"] == {"bottle": 2, "mug": 2}
    assert st["subsets"]["Real/test"]["images"] == 2
    assert st["visibility"]["unknown"] == 4  # real NOCS does not record visibility
    holes = st["depth_missing_in_mask"]
    assert holes["min"] == 0.0 and 0.45 < holes["max"] < 0.55
    assert len(st["bad_frames"]) == 1 and "0002_coord.png" in st["bad_frames"][0]["error"]
    assert detect_format(root) == "nocs"


def test_bop_stats_and_generator_json(tmp_path: Path) -> None:
    frames = []
    for k in range(2):
        b = [
            Ball(1, np.eye(3), np.array([0.0, 0.0, 0.5]), 0.1),
            Ball(8, np.eye(3), np.array([0.02 + 0.02 * k, 0.0, 0.6]), 0.15),
        ]
        frames.append((render_balls(b, K, 240, 320), b))
    write_official_bop(tmp_path, 2, frames, K, {1: 100.0, 8: 150.0})
    gen = {
        "test": {
            "frames": 2,
            "summary": {"noise_sigma_mm": {"mean": 1.5}, "occlusion": {"mean": 0.3}},
        }
    }
    (tmp_path / "synth_stats.json").write_text(json.dumps(gen))
    st = dataset_stats(tmp_path)
    assert st["format"] == "bop" and st["images"] == 2 and st["instances"] == 4
    assert st["per_object"] == {"obj_000001": 2, "obj_000008": 2}
    # visib_fract of the fixture is n / (n + 10), so occlusion is 10 / (n + 10) > 0.
    occ = st["occlusion"]
    assert occ["count"] == 4 and 0 < occ["min"] <= occ["max"] < 0.1
    assert occ["fraction_over_50"] == 0.0
    assert st["generator"]["test"]["noise_sigma_mm"]["mean"] == 1.5
    assert dataset_stats(tmp_path, max_images=1)["images"] == 1


def test_cli_writes_json(nocs_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import argparse

    from pipspose.commands import data_cmd

    parser = argparse.ArgumentParser()
    data_cmd.add_parser(parser.add_subparsers(dest="command"))  # as pipspose.cli registers it
    out = tmp_path / "o" / "stats.json"
    args = parser.parse_args(["data", "stats", str(nocs_root), "--format", "nocs",
                              "--json-out", str(out)])  # fmt: skip
    assert args.func(args) == 0
    data = json.loads(out.read_text())
    assert data["images"] == 3 and data["instances"] == 6
    assert json.loads(capsys.readouterr().out)["images"] == 3


def test_stats_errors(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match="dataset folder not found"):
        dataset_stats(tmp_path / "none")
    with pytest.raises(DataFormatError, match="neither NOCS frames.*found an empty folder"):
        dataset_stats(tmp_path)
    with pytest.raises(InputError, match="fmt must be"):
        dataset_stats(tmp_path, "coco")


def test_one_nearly_invisible_instance_keeps_its_image(tmp_path: Path) -> None:
    """The files hold 2 images and 5 GT instances; one (6 pixels, visib 0.0085) is
    unusable: it is skipped and listed, its image and the other 4 instances counted."""
    root = write_occluded_bop(tmp_path / "occ")
    st = dataset_stats(root)
    assert (st["images"], st["instances"], st["gt_instances"]) == (2, 4, 5)
    assert st["bad_frames"] == []
    (skip,) = st["skipped_instances"]
    assert skip["source"] == "test/000002/000000#gt1" and skip["obj_id"] == 8
    assert "6 pixels with depth, fewer than min_points=32" in skip["error"]
    assert st["per_object"] == {"obj_000001": 2, "obj_000008": 2}
    assert st["subsets"]["test"]["gt_instances"] == 5
    # A broken image is still a bad frame, with its instances counted beside it.
    p = root / "test" / "000002" / "depth" / "000001.png"
    p.write_bytes(p.read_bytes()[:120])
    st = dataset_stats(root)
    assert (st["images"], st["instances"], st["gt_instances"]) == (1, 2, 5)
    assert [b["instances"] for b in st["bad_frames"]] == [2]
    lost = len(st["skipped_instances"]) + sum(b["instances"] for b in st["bad_frames"])
    assert st["instances"] + lost == st["gt_instances"]


def test_a_folder_of_the_other_layout_fails_naming_what_it_holds(
    nocs_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from pipspose.cli import main

    assert main(["data", "stats", str(nocs_root), "--format", "bop"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{nocs_root}: no BOP scenes" in err
    assert "scene_gt.json); found Real/ \N{EM DASH} a NOCS layout? use --format nocs" in err
    with pytest.raises(DataFormatError, match="a NOCS layout\\? pass fmt='nocs'"):
        dataset_stats(nocs_root, "bop")
    bop = write_occluded_bop(tmp_path / "bop")
    assert main(["data", "stats", str(bop), "--format", "nocs"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no NOCS frames" in err and "found models/, models_eval/, test/" in err
    assert err.endswith("a BOP layout? use --format bop")
    (tmp_path / "empty" / "test").mkdir(parents=True)  # a split folder, no scene in it
    with pytest.raises(DataFormatError, match="no BOP scenes .*found test/$"):
        dataset_stats(tmp_path / "empty", "bop")
