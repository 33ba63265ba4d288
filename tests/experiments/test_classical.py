"""The FPFH + RANSAC + ICP baseline (:mod:`pipspose.experiments.classical`)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipspose.data.sdf import sample_surface
from pipspose.data.types import Sample
from pipspose.geometry.symmetry import Symmetry

o3d = pytest.importorskip("open3d")

from pipspose.experiments import classical  # noqa: E402


def _rot(deg: tuple[float, float, float]) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", deg, degrees=True).as_matrix()


def _shape() -> trimesh.Trimesh:
    """An asymmetric solid of diagonal ~1: an L with unequal arms and a bump on top."""
    a = trimesh.creation.box((0.6, 0.2, 0.2))
    b = trimesh.creation.box((0.2, 0.4, 0.2))
    b.apply_translation((0.2, 0.2, 0.0))
    c = trimesh.creation.box((0.15, 0.15, 0.15))
    c.apply_translation((-0.2, 0.0, 0.15))
    m = a.union(b).union(c)
    m.apply_translation(-m.bounds.mean(0))
    return m


def test_register_recovers_a_known_pose_of_the_mesh_own_cloud():
    m = _shape()
    model = sample_surface(m.vertices, m.faces, 2048, seed=0)
    R, t = _rot((30, 50, -20)), np.array([0.1, -0.2, 2.0])
    obs = sample_surface(m.vertices, m.faces, 1500, seed=1) @ R.T + t
    T, fit, rmse = classical.register(model, obs, float(np.linalg.norm(m.extents)))
    ang = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3].T @ R) - 1) / 2, -1, 1)))
    assert ang < 3.0 and np.linalg.norm(T[:3, 3] - t) < 0.01
    assert fit > 0.9 and rmse < 0.03


def test_estimate_classical_writes_the_estimator_record_with_scale():
    m = _shape()
    diag = float(np.linalg.norm(m.extents))
    canon = sample_surface(m.vertices, m.faces, 2048, seed=0) / diag
    R, t, s = _rot((10, -40, 70)), np.array([0.0, 0.1, 1.5]), 0.3
    pts = (sample_surface(m.vertices, m.faces, 600, seed=2) / diag * s) @ R.T + t
    smp = Sample(points=pts, rgb_crop=None, K=np.eye(3), R=R, t=t, scale=s,
                 size=s * m.extents / diag, category="toy", obj_id=None, symmetry=Symmetry(np.eye(3)[None]),
                 visibility=1.0, pixels=np.zeros((600, 2)), source="toy#inst1")  # fmt: skip
    ext = m.extents / diag
    r = classical.estimate_classical(smp, "test", canon, ext, diagonal=s, scales=(0.9, 1.0, 1.1))
    s_hat = np.cbrt(np.linalg.det(r.M_pred[:3, :3]))
    assert s_hat == pytest.approx(s)  # the true scale wins the search
    assert r.query_source == "classical" and r.times[2] > 0
    assert np.abs(r.M_pred - r.M_gt).max() < 0.02


def test_register_is_reproducible_call_to_call():
    # Open3D's own RANSAC is not, even seeded (isl-org/Open3D#7475): ours replaces it.
    m = _shape()
    model = sample_surface(m.vertices, m.faces, 2048, seed=0)
    R, t = _rot((80, -20, 140)), np.array([0.0, 0.05, 1.2])
    obs = sample_surface(m.vertices, m.faces, 400, seed=3) @ R.T + t
    obs = obs[obs[:, 2] < np.median(obs[:, 2])]  # a partial view
    d = float(np.linalg.norm(m.extents))
    runs = [classical.register(model, obs, d) for _ in range(3)]
    for T, fit, rmse in runs[1:]:
        assert np.array_equal(T, runs[0][0]) and fit == runs[0][1] and rmse == runs[0][2]


def test_ransac_rigid_finds_the_pose_among_outlier_matches():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(200, 3))
    R, t = _rot((20, 110, -60)), np.array([0.3, -1.0, 2.0])
    dst = src @ R.T + t
    bad = rng.random(200) < 0.7  # 70 % wrong matches
    dst[bad] = rng.normal(size=(int(bad.sum()), 3)) * 2
    T = classical.ransac_rigid(src, dst, 0.05, np.random.default_rng(1), keep=3)
    assert T.shape == (3, 4, 4)
    assert np.allclose(T[0, :3, :3], R, atol=1e-9) and np.allclose(T[0, :3, 3], t, atol=1e-9)
    again = classical.ransac_rigid(src, dst, 0.05, np.random.default_rng(1), keep=3)
    assert np.array_equal(T, again)
    # nothing consistent: the identity, not an error
    assert np.array_equal(
        classical.ransac_rigid(src[:2], dst[:2], 0.05, np.random.default_rng(1)), np.eye(4)[None]
    )


def test_feature_matches_mutual_or_fallback():
    f = np.eye(4)
    i, j = classical.feature_matches(f, f[[1, 0, 3, 2]], min_mutual=2)
    assert i.tolist() == [0, 1, 2, 3] and j.tolist() == [1, 0, 3, 2]
    # target rows all nearest to source 0: one mutual pair < 2, so every source's NN
    i, j = classical.feature_matches(f, np.array([[1.0, 0, 0, 0], [0.9, 0, 0, 0]]), min_mutual=2)
    assert i.tolist() == [0, 1, 2, 3] and len(j) == 4
