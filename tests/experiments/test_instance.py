"""``pipspose experiment instance`` (:mod:`pipspose.experiments.instance`)."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from pipspose.data.synthetic import generate as gen
from pipspose.experiments import instance
from pipspose.experiments.common import ExperimentContext

MINI_BOP = gen.SynthPreset("mini_bop", ("laptop", "mug"), gen._frames(24, 1), width=96, height=72,
                           instances=2, test_instances=1, chamfer_points=300)  # fmt: skip


@pytest.fixture(scope="module")
def bop(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mini_bop")
    gen.generate_dataset(out, MINI_BOP, "bop", seed=4, workers=1, progress=False, figure=False)
    return out


@pytest.fixture
def ctx(tmp_path: Path, bop: Path, monkeypatch) -> ExperimentContext:
    monkeypatch.setattr(instance, "ensure_data", lambda c, fmt="nocs", seed=0: bop)
    return ExperimentContext("instance", "tiny", [0], tmp_path / "out", tmp_path / "work")


def _ims(root: Path, split: str) -> set[int]:
    return {
        int(k) for f in (root / split).glob("*/scene_gt.json") for k in json.loads(f.read_text())
    }


def test_instance_dataset_holds_out_every_fifth_view_of_each_object(ctx, bop):
    d = instance.instance_dataset(ctx)
    train, test = _ims(d, "train"), _ims(d, "test")
    assert train | test == _ims(bop, "train") and not train & test
    gt = {int(k): v for f in (bop / "train").glob("*/scene_gt.json")
          for k, v in json.loads(f.read_text()).items()}  # fmt: skip
    per_obj = Counter(v[0]["obj_id"] for v in gt.values())
    held = Counter(gt[i][0]["obj_id"] for i in test)
    assert all(held[o] == n // 5 for o, n in per_obj.items())  # every 5th view of each
    tg = json.loads((d / "test_targets_bop19.json").read_text())
    assert {t["im_id"] for t in tg} <= test
    only = instance.targets_for(d, ["obj_000001"], ctx.work_dir / "t.json")
    assert {t["obj_id"] for t in json.loads(only.read_text())} <= {1}
    for sub in ("rgb", "depth", "mask_visib"):
        names = {int(p.name[:6]) for p in (d / "test" / "000000" / sub).glob("*.png")}
        assert names == test
    assert (d / "models_eval" / "models_info.json").is_file()
    assert instance.instance_dataset(ctx) == d  # made once


def test_default_objects_pick_the_most_seen_object_per_category(ctx):
    d = instance.instance_dataset(ctx)
    ctx.categories = None
    objs = instance.default_objects(ctx, d)
    counts = Counter()
    for f in (d / "train").glob("*/scene_gt.json"):
        for gts in json.loads(f.read_text()).values():
            counts.update(g["obj_id"] for g in gts)
    info = {
        i["obj_id"]: i["category"]
        for i in json.loads((d / "synth_info.json").read_text())["instances"]
    }
    laptops = {o: n for o, n in counts.items() if info[o] == "laptop"}
    assert objs == [f"obj_{max(laptops, key=lambda o: (laptops[o], -o)):06d}"]
    ctx.categories = ("obj_3", "obj_000004")
    assert instance.default_objects(ctx, d) == ["obj_000003", "obj_000004"]


def test_classical_baseline_scores_with_the_bop_metrics(ctx):
    pytest.importorskip("open3d")
    d = instance.instance_dataset(ctx)
    tg = json.loads((d / "test_targets_bop19.json").read_text())
    objs = sorted({f"obj_{t['obj_id']:06d}" for t in tg})
    sc = instance.classical_scores(ctx, d, objs)
    assert sc["n_targets"] == len(tg)
    assert 0.0 <= sc["AR"] <= 1.0 and sc["time_s"] > 0


def test_records_with_the_true_pose_score_full_recall(ctx):
    """The record -> BOP estimate -> AR path used by both methods is exact."""
    from pipspose.data.bop import BopDataset
    from pipspose.runs.evaluate import ObjectResult

    d = instance.instance_dataset(ctx)
    ds = BopDataset(d, split="test", targets=d / "test_targets_bop19.json", n_points=64)
    recs = []
    for s in ds:
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = s.scale * s.R, s.t
        recs.append(
            ObjectResult(s, "test", M, np.ones(3), np.eye(6), 0, 0, "gt", 1.0, (0, 0, 0.01))
        )
    objs = sorted({f"obj_{s.obj_id:06d}" for s in ds})
    sc = instance.score_records(ctx, d, objs, recs)
    assert sc["AR_MSSD"] == pytest.approx(1.0) and sc["AR_MSPD"] == pytest.approx(1.0)
    assert sc["AR_VSD"] > 0.9


@pytest.mark.slow
def test_end_to_end_tiny(tmp_path):
    from pipspose.cli import main

    rc = main(["experiment", "instance", "--preset", "tiny", "--max-steps", "2",
               "--work", str(tmp_path / "w"), "--out", str(tmp_path / "o")])  # fmt: skip
    assert rc == 0
    assert "AR" in (tmp_path / "o" / "instance.md").read_text()
