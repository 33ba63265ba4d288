"""No procedural shape aligns with itself under a rotation its category does not declare.

A pose network cannot tell apart poses related by such a rotation, so it would show up as
gross rotation errors (the old laptop, two equal slabs, flipped about the hinge bisector;
the old can, upside down). ``python -m pipspose.data.synthetic.self_alignment`` prints the
numbers behind this test; ``docs/decisions.md`` records them.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipspose.data.synthetic import shapes
from pipspose.data.synthetic.self_alignment import category_symmetry, search_self_alignments

#: A rotation aligns a shape when both its Chamfer distance and its 98th-percentile
#: distance are within this factor of their resampling floors (50k-point samples).
MAX_RATIO = 3.0


def _check(category: str, params: dict[str, float], handle_visibility: int = 0) -> None:
    mesh = shapes.make_shape(category, params)
    symmetry = category_symmetry(category, handle_visibility)
    res = search_self_alignments(mesh, symmetry, torch.Generator().manual_seed(0))
    assert res.ratio[0] < 1.3, "the search did not find the identity"
    i = res.worst()
    if i is not None:
        msg = (
            f"{category} {params}: a rotation {res.symmetry_deg[i]:.0f} deg from every declared "
            f"symmetry aligns the shape (Chamfer {res.chamfer[i]:.4f} = "
            f"{res.chamfer[i] / res.floor:.2f} x floor, 98th percentile "
            f"{res.tail[i] / res.tail_floor:.2f} x floor)"
        )
        assert res.ratio[i] > MAX_RATIO, msg


def test_declared_symmetries_agree_with_the_meshes() -> None:
    axis = {c for c in shapes.CATEGORIES if category_symmetry(c, 1).axis is not None}
    assert axis == set(shapes.SYMMETRIC_ABOUT_Y)


def test_the_mug_handle_breaks_the_turns_about_y() -> None:
    # The search treats a mug as symmetric about y (its handle may be hidden); in view,
    # the handle of the mean mug tells every turn about y apart.
    _check("mug", shapes.mean_params("mug"), handle_visibility=1)


@pytest.mark.parametrize("category", shapes.CATEGORIES)
def test_no_unintended_self_alignment(category: str) -> None:
    _check(category, shapes.mean_params(category))
    _check(category, shapes.sample_params(category, "novel", torch.Generator().manual_seed(2)))


@pytest.mark.slow
@pytest.mark.parametrize("category", shapes.CATEGORIES)
@pytest.mark.parametrize("seed", [1, 3, 4])
def test_no_unintended_self_alignment_more_instances(category: str, seed: int) -> None:
    for split in shapes.SPLITS:
        _check(category, shapes.sample_params(category, split, torch.Generator().manual_seed(seed)))


@pytest.mark.slow
def test_laptop_extremes_do_not_flip() -> None:
    # The laptop's flip is least distinct with the thinnest base, the thickest lid and
    # the largest diagonal (the lid misfit is measured relative to the diagonal).
    for depth in (0.45, 0.9):
        for angle in (60.0, 170.0):
            p = {
                "depth": depth,
                "base_thickness": 0.045,
                "screen_thickness": 0.018,
                "open_angle": angle,
            }
            _check("laptop", p)


@pytest.mark.slow
@pytest.mark.parametrize("height", [1.2, 5.0])
@pytest.mark.parametrize("bevel", [0.01, 0.15])
def test_can_extremes_do_not_flip(height: float, bevel: float) -> None:
    _check("can", {"height": height, "bevel": bevel})


def test_the_floor_is_resampling_noise() -> None:
    # The floors are what two samples of one surface reach: about 0.5 / sqrt(density).
    mesh = shapes.mean_shape("laptop")
    res = search_self_alignments(
        mesh, category_symmetry("laptop"), torch.Generator().manual_seed(0)
    )
    expected = 0.5 * np.sqrt(mesh.area / 50000)
    assert 0.7 * expected < res.floor < 1.4 * expected
    assert res.tail_floor > res.floor
