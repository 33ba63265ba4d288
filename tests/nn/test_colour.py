"""The raw-colour RGB input: feature values, the pixel lookup of training and the image
lookup of inference agree exactly, and bad input is refused with the offending value."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipspose.errors import InputError
from pipspose.nn.colour import (
    ColourPointFeatures,
    colour_features,
    pixel_colours,
    rgb_input_dim,
)


def _frame(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (7, 9, 3), dtype=np.uint8)


def test_colour_features_map_uint8_onto_minus_one_to_one() -> None:
    c = np.array([[[0, 127, 255]]], np.uint8)
    f = colour_features(c)
    assert f.dtype == torch.float32 and f.shape == (1, 1, 3)
    torch.testing.assert_close(f, torch.tensor([[[-1.0, 127 / 127.5 - 1, 1.0]]]))
    with pytest.raises(InputError, match=r"\(\*, N, 3\)"):
        colour_features(np.zeros((4, 2), np.uint8))


def test_pixel_colours_reads_each_points_own_pixel_and_names_an_outside_point() -> None:
    img = _frame()
    pix = np.array([[0.0, 0.0], [8.0, 6.0], [3.0, 2.0]])  # (u, v)
    got = pixel_colours(img, pix)
    assert got.dtype == np.uint8
    np.testing.assert_array_equal(got, img[[0, 6, 2], [0, 8, 3]])
    with pytest.raises(InputError, match=r"pixel 1 at \(u, v\) = \(9, 0\) is outside the 9x7"):
        pixel_colours(img, np.array([[0.0, 0.0], [9.0, 0.0]]))
    with pytest.raises(InputError, match="uint8"):
        pixel_colours(img.astype(np.float32), pix)


def test_inference_lookup_equals_the_training_features_for_the_same_frame() -> None:
    img = _frame(3)
    g = np.random.default_rng(1)
    pix = np.stack([g.integers(0, 9, 50), g.integers(0, 7, 50)], 1).astype(np.float64)
    train = colour_features(pixel_colours(img, pix)[None])  # what the training set holds
    image = torch.as_tensor(img).permute(2, 0, 1)[None].to(torch.float32) / 255
    infer = ColourPointFeatures()(image, torch.as_tensor(pix, dtype=torch.float32)[None])
    assert infer.shape == (1, 50, 3)
    assert torch.equal(infer, train)  # exact, not close: the same uint8 levels


def test_inference_lookup_refuses_points_far_outside_the_image() -> None:
    image = torch.zeros(1, 3, 7, 9)
    ok = ColourPointFeatures()(image, torch.tensor([[[-0.4, 6.9]]]))  # rounding tolerance
    assert ok.shape == (1, 1, 3)
    with pytest.raises(InputError, match="1 point.*outside the 9x7 image"):
        ColourPointFeatures()(image, torch.tensor([[[0.0, 0.0], [20.0, 3.0]]]))
    with pytest.raises(InputError, match=r"uv must be \(B=1, N, 2\)"):
        ColourPointFeatures()(image, torch.zeros(2, 4, 2))


def test_rgb_input_dim_names_the_allowed_modes() -> None:
    assert (rgb_input_dim("none"), rgb_input_dim("colour")) == (0, 3)
    with pytest.raises(InputError, match=r"\['none', 'colour'\].*'dinov2'"):
        rgb_input_dim("dinov2")
