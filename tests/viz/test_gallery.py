"""Tests of pipspose.viz.gallery: the sampler/field read-out of one cloud (exact fakes),
the upscaled intrinsics, and the gallery of a real 2-step run (its errors are the ones
``eval synth`` recorded for the same objects)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch import nn

from pipspose.viz.gallery import _upscale, build_gallery, scene_of
from pipspose.viz.overlay import project_points


class _FakeSampler(nn.Module):
    def forward(self, points, centre, side):
        self.args = (points, centre, side)
        centres = torch.arange(15.0, dtype=points.dtype).reshape(1, 5, 3)
        return SimpleNamespace(
            centres=centres,
            pos_c=torch.tensor([[1.0, 1, 1, 0, 1]]),
            gate_hard=torch.tensor([[1.0, 0, 1, 1, 1]]),
        )


class _FakeField(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.zeros(1, dtype=torch.float64))

    def forward(self, points, queries, rgb):
        self.queries = queries
        B, Q, _ = queries.shape
        cov = torch.diag(torch.tensor([1.0, 4.0, 9.0], dtype=torch.float64)).expand(B, Q, 3, 3)
        return SimpleNamespace(coords=queries, cov=cov)


def test_scene_of_selects_pips_and_rotates_covariances() -> None:
    est = SimpleNamespace(
        sampler=_FakeSampler(),
        field=_FakeField(),
        config=SimpleNamespace(grid_side_factor=2.0, object_scale=0.5),
    )
    pts = np.random.default_rng(0).normal(size=(30, 3))
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    out = scene_of(est, pts, R, np.zeros(3), 2.0)
    centres = np.arange(15.0).reshape(5, 3)
    np.testing.assert_array_equal(out["pips_c"], centres[[0, 1, 2, 4]])
    np.testing.assert_array_equal(out["pips_s"], centres[[0, 2, 4]])  # gated AND positive
    np.testing.assert_array_equal(est.field.queries[0].numpy(), centres[[0, 2, 4]])
    assert out["cov_where"] == "PIPS-S"
    np.testing.assert_array_equal(out["cov_points"], centres[[0, 2, 4]])
    # s^2 R diag(1, 4, 9) R^T with R swapping x and y: diag(16, 4, 36)
    np.testing.assert_allclose(out["cov"], np.broadcast_to(np.diag([16.0, 4, 36]), (3, 3, 3)))
    _, centre, side = est.sampler.args
    np.testing.assert_allclose(centre[0].numpy(), pts.mean(0))
    assert float(side[0]) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "pos_c, gate, where, rows",
    [
        ([1, 1, 1, 0, 1], [1, 0, 0, 1, 0], "PIPS-C", [0, 1, 2, 4]),  # 1 PIPS-S point
        ([1, 0, 0, 0, 1], [1, 0, 0, 0, 1], "observed", None),
    ],  # 2 PIPS-C points
)
def test_scene_of_follows_the_estimator_fallbacks(pos_c, gate, where, rows) -> None:
    sampler = _FakeSampler()
    fwd = sampler.forward

    def forward(points, centre, side):
        out = fwd(points, centre, side)
        out.pos_c, out.gate_hard = (
            torch.tensor([pos_c], dtype=torch.float64),
            torch.tensor([gate], dtype=torch.float64),
        )
        return out

    sampler.forward = forward
    est = SimpleNamespace(
        sampler=sampler,
        field=_FakeField(),
        config=SimpleNamespace(grid_side_factor=2.0, object_scale=0.5),
    )
    pts = np.random.default_rng(1).normal(size=(7, 3))
    out = scene_of(est, pts, np.eye(3), np.zeros(3), 1.0)
    assert out["cov_where"] == where
    want = pts if rows is None else np.arange(15.0).reshape(5, 3)[rows]
    np.testing.assert_allclose(out["cov_points"], want)
    assert out["cov"].shape == (len(want), 3, 3)


def test_upscale_keeps_projection_consistent() -> None:
    rgb = np.random.default_rng(0).integers(0, 255, (12, 16, 3), dtype=np.uint8)
    K = np.array([[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1]])
    big, K2 = _upscale(rgb, K, 64)
    assert big.shape == (48, 64, 3)
    np.testing.assert_array_equal(
        big[4 * 3 : 4 * 3 + 4, 4 * 5 : 4 * 5 + 4], np.broadcast_to(rgb[3, 5], (4, 4, 3))
    )
    X = np.array([[0.1, -0.05, 1.0], [0.0, 0.02, 0.5]])
    uv, uv2 = project_points(K, X), project_points(K2, X)
    np.testing.assert_allclose(uv2, 4 * uv + 1.5)  # pixel centre (u, v) -> 4u + 1.5
    same, K3 = _upscale(rgb, K, 10)
    assert same is rgb and K3 is K


def test_gallery_of_a_trained_run_matches_eval(tiny_run: tuple[Path, Path]) -> None:
    run, data = tiny_run
    res = build_gallery(run, data, frames=3, num_scenes=2)
    assert len(res.items) == 3 and len(res.scenes) == 2
    # round-robin over the test subsets
    assert [it.name.split("/")[0] for it in res.items] == [
        "test_holdout_pose",
        "test_novel_shape",
        "test_occlusion",
    ]
    summary = json.loads((run / "eval" / "student.json").read_text())
    by_src = {o["source"].split("/CAMERA/")[1].split("#")[0]: o for o in summary["objects"]}
    from pipspose.evaluation.pose_errors import rotation_errors_deg, translation_errors_cm

    for it in res.items:
        rec = by_src[it.name]
        Mp, Mg = np.array(rec["M_pred"]), np.array(rec["M_gt"])
        (obj,) = it.objects
        # eval runs 8 objects per forward, the gallery one: in float32 the two round
        # differently once intra-op threads split the reductions (measured 1.7e-6 deg
        # on a 120 deg error at OMP_NUM_THREADS=2), so agree to float32 precision.
        assert obj["rot_err_deg"] == pytest.approx(float(rotation_errors_deg(Mp, Mg)), abs=1e-4)
        assert obj["trans_err_cm"] == pytest.approx(float(translation_errors_cm(Mp, Mg)), abs=1e-4)
        assert obj["query_source"] == rec["query_source"]
        assert it.image.dtype == np.uint8 and it.image.shape[1] >= 320
    for sc in res.scenes:
        assert sc.observed.shape == (256, 3) and sc.box_gt is not None
        # ellipsoids wherever the estimator queried the field (this run: its fallback)
        assert sc.cov is not None and len(sc.cov) == len(sc.cov_points) >= 3
        assert np.all(np.linalg.eigvalsh(sc.cov) > 0)


def test_gallery_missing_parts_are_notes(tiny_run: tuple[Path, Path], tmp_path: Path) -> None:
    run, data = tiny_run
    res = build_gallery(tmp_path, data)
    assert not res.items and "no trained category" in res.notes[0]
    res = build_gallery(run, tmp_path)
    assert not res.items and "no test subset" in res.notes[0]
