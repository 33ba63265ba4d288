"""Procedural meshes: watertight, canonical, parameter ranges, mean shape, Chamfer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from pipspose.data.synthetic import shapes
from pipspose.errors import InputError


@pytest.mark.parametrize("category", shapes.CATEGORIES)
def test_meshes_are_watertight_and_canonical(category: str, generator: torch.Generator) -> None:
    for split in ("train", "novel"):
        for _ in range(2):
            m = shapes.make_shape(category, shapes.sample_params(category, split, generator))
            assert m.is_watertight and m.is_volume, (category, split)
            assert abs(np.linalg.norm(m.extents) - 1.0) < 1e-6
            np.testing.assert_allclose(m.bounds.mean(axis=0), 0.0, atol=1e-9)
            assert len(m.faces) <= 5000
            assert m.metadata["part_ids"].shape == (len(m.faces),)


@pytest.mark.parametrize("category", ["bottle", "bowl", "can"])
def test_revolved_categories_have_y_as_axis(category: str) -> None:
    m = shapes.mean_shape(category)
    # Revolution about y: the x and z extents agree, and a quarter turn about y maps the
    # vertex set onto itself (32 sections divide by 4).
    assert abs(m.extents[0] - m.extents[2]) < 1e-9
    turned = m.vertices @ trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0))[:3, :3].T
    d, _ = trimesh.proximity.ProximityQuery(m).vertex(turned)
    assert d.max() < 1e-9


def test_can_aspect_matches_its_parameter() -> None:
    # Radius 1 and height h before normalisation: y extent / x extent = h / 2.
    params = {"height": 3.0, "bevel": 0.05}
    e = shapes.make_shape("can", params).extents
    assert e[1] / e[0] == pytest.approx(1.5, rel=1e-9)


def test_y_is_up_for_furniture() -> None:
    # A chair's back rest rises above the seat: the highest vertices sit at the back (-z).
    m = shapes.mean_shape("chair")
    top = m.vertices[m.vertices[:, 1] > m.bounds[1, 1] - 1e-6]
    assert top[:, 2].mean() < 0


def test_param_ranges_and_novel_outside_train(generator: torch.Generator) -> None:
    for category, ranges in shapes.SHAPE_PARAMS.items():
        for r in ranges.values():
            assert r.novel[0] <= r.train[0] < r.train[1] <= r.novel[1]
            assert r.novel[0] < r.train[0] or r.train[1] < r.novel[1]
        for _ in range(20):
            p = shapes.sample_params(category, "train", generator)
            assert all(ranges[k].train[0] <= v <= ranges[k].train[1] for k, v in p.items())
            q = shapes.sample_params(category, "novel", generator)
            assert all(ranges[k].novel[0] <= v <= ranges[k].novel[1] for k, v in q.items())
            outside = [not ranges[k].train[0] <= v <= ranges[k].train[1] for k, v in q.items()]
            assert any(outside), (category, q)


def test_sampling_is_deterministic() -> None:
    a = shapes.sample_params("mug", "novel", torch.Generator().manual_seed(3))
    b = shapes.sample_params("mug", "novel", torch.Generator().manual_seed(3))
    assert a == b


def test_mug_handle_part_ids() -> None:
    m = shapes.mean_shape("mug")
    ids = m.metadata["part_ids"]
    assert set(np.unique(ids)) == {shapes.PART_BODY, shapes.PART_HANDLE}
    c = m.triangles_center
    body = m.vertices[np.unique(m.faces[ids == 0])]
    axis = 0.5 * (body.min(axis=0) + body.max(axis=0))  # the body cylinder's axis (x, z)
    radial = np.hypot(c[:, 0] - axis[0], c[:, 2] - axis[2])
    # The handle is on +x, entirely outside the body cylinder.
    assert (c[ids == 1, 0] > axis[0]).all()
    assert radial[ids == 1].min() > radial[ids == 0].max()


def test_bad_inputs_raise() -> None:
    with pytest.raises(InputError, match="category"):
        shapes.sample_params("teapot", "train", torch.Generator())
    with pytest.raises(InputError, match="split"):
        shapes.sample_params("can", "test", torch.Generator())
    with pytest.raises(InputError, match="keys"):
        shapes.make_can({"height": 2.0})
    with pytest.raises(InputError, match="height=99"):
        shapes.make_can({"height": 99.0, "bevel": 0.05})
    with pytest.raises(InputError, match="diagonal"):
        shapes.normalise_canonical(trimesh.Trimesh(np.zeros((3, 3)), [[0, 1, 2]]))


def test_chamfer_of_concentric_spheres(generator: torch.Generator) -> None:
    # Every point of one sphere is 0.1 from the other: the Chamfer distance is 0.1.
    a = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    b = trimesh.creation.icosphere(subdivisions=4, radius=1.1)
    # Sampling adds a small positive bias (nearest samples are not radially aligned).
    assert shapes.chamfer_distance(a, b, 20000, generator) == pytest.approx(0.1, abs=3e-3)
    assert shapes.chamfer_distance(a, a, 20000, generator) < 0.02


def test_mean_shape_is_the_mean_parameter_mesh(generator: torch.Generator) -> None:
    m = shapes.mean_shape("bottle")
    ref = shapes.make_shape("bottle", shapes.mean_params("bottle"))
    np.testing.assert_array_equal(m.vertices, ref.vertices)
    novel = shapes.make_shape("bottle", shapes.sample_params("bottle", "novel", generator))
    assert shapes.chamfer_distance(novel, m, 1000, generator) > 0.0


@pytest.mark.parametrize("split", ["train", "novel"])
def test_laptop_screen_faces_the_user_and_the_lid_is_thinner(
    split: str, generator: torch.Generator
) -> None:
    p = shapes.sample_params("laptop", split, generator)
    m = shapes.make_laptop(p)  # before normalisation: the base is 1 wide
    a = np.radians(p["open_angle"])
    screen = np.array([0.0, -np.cos(a), np.sin(a)])  # the lid's inner-face normal

    def levels(normal: np.ndarray, where: np.ndarray | None = None) -> np.ndarray:
        """Offsets along ``normal`` of the planes of the faces facing ``normal``."""
        sel = m.face_normals @ normal > 1 - 1e-6
        if where is not None:
            sel &= where
        return np.unique(np.round(m.triangles_center[sel] @ normal, 6))

    assert screen[2] > 0  # opened, the inner face looks towards the user (+z)
    # The inner face has the bezel and the recessed screen, the back of the lid one plane.
    assert len(levels(screen)) == 2 and len(levels(-screen)) == 1
    lid = levels(screen).max() + levels(-screen)[0]
    # The top of the base (away from the hinge): deck, keyboard and trackpad recesses.
    front = m.triangles_center[:, 2] > -p["depth"] / 2 + 2 * p["base_thickness"]
    top, bottom = levels(np.array([0.0, 1.0, 0.0]), front), levels(np.array([0.0, -1.0, 0.0]))
    assert len(top) == 3 and len(bottom) == 1
    base = top.max() + bottom[0]
    assert lid == pytest.approx(p["screen_thickness"], abs=1e-5)
    assert base == pytest.approx(p["base_thickness"], abs=1e-5)
    assert lid < 0.45 * base
    # Leaning back, the top edge of the lid is the highest, behind the base.
    if p["open_angle"] > 100:
        highest = m.vertices[m.vertices[:, 1] > m.bounds[1, 1] - 1e-6]
        assert highest[:, 2].max() < -p["depth"] / 2
