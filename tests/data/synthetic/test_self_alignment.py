"""The self-alignment search: its ICP, its symmetry distance, and that it finds the
symmetries a shape really has (a box's half turns, the flip of two equal slabs)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from pipspose.data.synthetic import self_alignment as sa
from pipspose.data.synthetic import shapes
from pipspose.errors import InputError
from pipspose.geometry.symmetry import Symmetry

NONE = Symmetry(np.eye(3)[None])
ABOUT_Y = Symmetry(np.eye(3)[None], np.array([0.0, 1.0, 0.0]))


def _kabsch_reference(P: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One rigid fit by scipy's ``align_vectors`` (the obviously correct slow path)."""
    mp, my = P.mean(0), Y.mean(0)
    rot, _ = Rotation.align_vectors(Y - my, P - mp)
    R = rot.as_matrix()
    return R, my - R @ mp


def test_kabsch_matches_scipy() -> None:
    rng = np.random.default_rng(0)
    P = rng.normal(size=(50, 3))
    Y = rng.normal(size=(4, 50, 3)) + P  # noisy, so the fit is a real least squares
    R, t = sa._kabsch(P, Y)
    for k in range(4):
        R_ref, t_ref = _kabsch_reference(P, Y[k])
        np.testing.assert_allclose(R[k], R_ref, atol=1e-9)
        np.testing.assert_allclose(t[k], t_ref, atol=1e-9)
        assert np.linalg.det(R[k]) == pytest.approx(1.0)


def test_icp_recovers_a_rigid_motion_from_many_starts() -> None:
    rng = np.random.default_rng(1)
    P = rng.normal(size=(300, 3)) * [3.0, 2.0, 1.0]
    R_true = Rotation.from_rotvec([0.2, -0.3, 0.25]).as_matrix()
    t_true = np.array([0.5, -1.0, 2.0])
    Y = P @ R_true.T + t_true
    R0 = Rotation.from_rotvec(rng.normal(scale=0.05, size=(5, 3))).as_matrix()
    t0 = Y.mean(0) - R0 @ P.mean(0)
    for accelerate in (False, True):
        R, t, resid = sa.icp_point_to_point(P, Y, R0, t0, 60, accelerate=accelerate)
        assert sa.rotation_angle_deg(R_true.T @ R).max() < 1e-6
        np.testing.assert_allclose(t, np.broadcast_to(t_true, t.shape), atol=1e-6)
        assert resid.max() < 1e-6


def test_acceleration_converges_faster_on_a_sliding_surface() -> None:
    # A bowl's round wall slides over itself: plain point-to-point ICP creeps back.
    bowl = shapes.mean_shape("bowl")
    g = torch.Generator().manual_seed(0)
    a, b = shapes.sample_surface(bowl, 3000, g), shapes.sample_surface(bowl, 3000, g)
    R0 = Rotation.from_euler("x", 25.0, degrees=True).as_matrix()[None]
    errors = []
    for accelerate in (False, True):
        R, _, _ = sa.icp_point_to_point(a, b, R0, np.zeros((1, 3)), 30, accelerate=accelerate)
        errors.append(float(sa.symmetry_distance_deg(R, ABOUT_Y)[0]))
    assert errors[1] < 0.6 * errors[0] and errors[1] < 3.0


def test_symmetry_distance() -> None:
    R = Rotation.from_euler("xy", [[30, 80], [0, 123], [90, 0]], degrees=True).as_matrix()
    # About y the distance is the tilt of the axis, whatever the turn about it.
    np.testing.assert_allclose(sa.symmetry_distance_deg(R, ABOUT_Y), [30, 0, 90], atol=1e-9)
    np.testing.assert_allclose(
        sa.symmetry_distance_deg(R, NONE), sa.rotation_angle_deg(R), atol=1e-9
    )
    half_x = Symmetry(
        np.stack([np.eye(3), Rotation.from_euler("x", 180, degrees=True).as_matrix()])
    )
    flip = Rotation.from_euler("x", 170.0, degrees=True).as_matrix()[None]
    assert sa.symmetry_distance_deg(flip, half_x)[0] == pytest.approx(10.0)


def test_start_rotations_cover_the_group_and_the_flips() -> None:
    R = sa.start_rotations()
    np.testing.assert_allclose(R[0], np.eye(3))
    np.testing.assert_allclose(
        R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    assert np.allclose(np.linalg.det(R), 1.0)
    gaps = sa.rotation_angle_deg(R[:, None].transpose(0, 1, 3, 2) @ R[None])
    assert gaps[~np.eye(len(R), dtype=bool)].min() > 1.0  # no duplicates
    for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 1, 1], [1, 1, 1]):
        flip = Rotation.from_rotvec(np.pi * np.array(axis) / np.linalg.norm(axis)).as_matrix()
        assert sa.rotation_angle_deg(R.transpose(0, 2, 1) @ flip).min() < 1e-6, axis


def test_finds_the_three_half_turns_of_a_box() -> None:
    box = trimesh.creation.box((1.0, 0.6, 0.3))
    res = sa.search_self_alignments(box, NONE, torch.Generator().manual_seed(0))
    aligned = res.symmetry_deg[res.ratio < 1.5]
    # The identity and the half turns about x, y and z, nothing else.
    assert len(aligned) == 4
    np.testing.assert_allclose(np.sort(aligned), [0, 180, 180, 180], atol=2.0)
    assert res.worst_ratio() < 1.5 and res.worst_ratio(min_deg=181.0) == math.inf


def _two_equal_slabs(depth: float, thickness: float, open_deg: float) -> trimesh.Trimesh:
    """The old laptop's flaw made exact: a slab, its image under the half turn about the
    bisector of the opening, and a hinge cylinder on the turn's axis."""
    base = shapes._box((-0.5, -thickness, 0.0), (0.5, 0.0, depth))
    a = math.radians(open_deg) / 2
    lid = base.copy()
    lid.apply_transform(
        trimesh.transformations.rotation_matrix(np.pi, (0, math.sin(a), math.cos(a)))
    )
    hinge = trimesh.creation.cylinder(thickness, 1.0, sections=16)
    hinge.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    return shapes.normalise_canonical(shapes._union([base, lid, hinge]))


def _old_laptop(params: dict[str, float]) -> trimesh.Trimesh:
    """``make_laptop`` before the lid was made thinner than the base (two plain slabs)."""
    d, tb, ts = params["depth"], params["base_thickness"], params["screen_thickness"]
    base = shapes._box((-0.5, 0, -d / 2), (0.5, tb, d / 2))
    screen = shapes._box((-0.5, -ts, -ts), (0.5, 0, d - ts))
    screen.apply_transform(
        trimesh.transformations.rotation_matrix(-math.radians(params["open_angle"]), (1, 0, 0))
    )
    screen.apply_translation((0, tb, -d / 2 + ts))
    return shapes.normalise_canonical(shapes._union([base, screen]))


def test_finds_the_flip_of_two_equal_slabs() -> None:
    res = sa.search_self_alignments(
        _two_equal_slabs(0.68, 0.03, 110.0), NONE, torch.Generator().manual_seed(0)
    )
    i = res.worst()
    assert i is not None and res.symmetry_deg[i] == pytest.approx(180.0, abs=2.0)
    assert res.ratio[i] < 1.3  # at the resampling floor: a true symmetry
    assert res.worst_ratio() < 3.0  # so the category test would fail on this shape


def test_flags_the_old_laptop() -> None:
    # The old benchmark laptop at its training mean (base 0.04, lid 0.0225).
    old = _old_laptop(
        {"depth": 0.675, "base_thickness": 0.04, "screen_thickness": 0.0225, "open_angle": 110.0}
    )
    res = sa.search_self_alignments(old, NONE, torch.Generator().manual_seed(0))
    assert res.worst_ratio() < 3.0
    new = sa.search_self_alignments(
        shapes.mean_shape("laptop"), NONE, torch.Generator().manual_seed(0)
    )
    assert new.worst_ratio() > 1.5 * res.worst_ratio()


def test_finds_the_flip_of_the_old_can() -> None:
    # The old can had equal bevels at both ends: upside down it fitted itself.
    h, b = 3.0, 0.06
    old = shapes._revolve([(0, 0), (1 - b, 0), (1, 1.5 * b), (1, h - 1.5 * b), (1 - b, h), (0, h)])
    res = sa.search_self_alignments(
        shapes.normalise_canonical(old), ABOUT_Y, torch.Generator().manual_seed(0)
    )
    i = res.worst()
    assert i is not None and res.symmetry_deg[i] == pytest.approx(180.0, abs=2.0)
    assert res.ratio[i] < 1.3


def test_a_declared_axis_is_not_an_unintended_symmetry() -> None:
    # Turns about y align a bottle with itself, the search reports none of them.
    res = sa.search_self_alignments(
        shapes.mean_shape("bottle"), ABOUT_Y, torch.Generator().manual_seed(0)
    )
    assert res.worst() is None and res.ratio[0] < 1.2
    # Undeclared, a turn about y is found, at the floor.
    bare = sa.search_self_alignments(
        shapes.mean_shape("bottle"), NONE, torch.Generator().manual_seed(0)
    )
    i = bare.worst()
    assert i is not None and bare.ratio[i] < 1.5
    assert sa.symmetry_distance_deg(bare.R[i : i + 1], ABOUT_Y)[0] < 3.0


def test_bad_inputs_raise() -> None:
    with pytest.raises(InputError, match="n_icp"):
        sa.search_self_alignments(trimesh.creation.box(), NONE, torch.Generator(), n_icp=5)
    with pytest.raises(InputError, match="quantile"):
        sa.search_self_alignments(trimesh.creation.box(), NONE, torch.Generator(), quantile=1.0)
    with pytest.raises(InputError, match="R0"):
        sa.icp_point_to_point(np.zeros((4, 3)), np.zeros((4, 3)), np.eye(3), np.zeros(3))
    with pytest.raises(InputError, match="category"):
        sa.category_symmetry("teapot")
