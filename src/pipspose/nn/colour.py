"""Raw per-point colour as the implicit field's RGB input (``RunConfig.rgb = "colour"``).

The paper fuses DINOv2 features of the object crop with the field's point features
(Sec. "SO(3)-equivariant convolutional implicit network": "the downsampled point cloud
is projected onto the RGB feature maps ... concatenated to predict the point-wise
object canonical coordinates"). DINOv2 weights are not shipped (no network access at
run time), so the trainable RGB input here is the colour of each observed point's own
pixel, 3 scalars in ``[-1, 1]``: ``c / 127.5 - 1`` for a uint8 colour ``c``. Like
DINOv2 features they do not depend on the 3-D frame, so the field fuses them with its
invariant path and stays equivariant (:mod:`pipspose.models.field`).

Training reads the colours from :attr:`pipspose.data.types.Sample.colors` (the pixel of
each subsampled point, :func:`pixel_colours`); inference from an RGB-D frame samples the
same pixels with :class:`ColourPointFeatures`, the same call as
:class:`pipspose.nn.rgb.RGBPointFeatures`. Both give identical features for the same
frame (tested).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from pipspose.configs.rgb_inputs import RGB_INPUTS, rgb_input_dim
from pipspose.errors import InputError

__all__ = [
    "RGB_INPUTS",
    "ColourPointFeatures",
    "colour_features",
    "pixel_colours",
    "rgb_input_dim",
    "sample_colour_features",
]

#: How far (pixels) a point may lie outside the image before it is an error.
OUTSIDE_TOLERANCE_PX = 1.0


def colour_features(colors: torch.Tensor | np.ndarray) -> torch.Tensor:
    """``(*, N, 3)`` uint8 colours (or floats in ``[0, 255]``) to float32 features in
    ``[-1, 1]``.

    >>> colour_features(np.array([[0, 255, 51]], np.uint8)).tolist()
    [[-1.0, 1.0, -0.6000000238418579]]
    """
    c = torch.as_tensor(np.asarray(colors) if isinstance(colors, np.ndarray) else colors)
    if c.dim() < 2 or c.shape[-1] != 3:
        raise InputError(f"colours must have shape (*, N, 3), got {tuple(c.shape)}")
    return c.to(torch.float32) / 127.5 - 1.0


def sample_colour_features(samples: list) -> torch.Tensor:
    """``(B, N, 3)`` float32 colour features of loader samples
    (:attr:`pipspose.data.types.Sample.colors`); a sample without colours is an error
    naming it."""
    missing = [s.source for s in samples if getattr(s, "colors", None) is None]
    if missing:
        raise InputError(
            f"the colour RGB input needs each point's colour, but {len(missing)} of "
            f"{len(samples)} samples have none (first: {missing[0]}); was the RGB image missing?"
        )
    return colour_features(np.stack([s.colors for s in samples]))


def pixel_colours(rgb: np.ndarray, pixels: np.ndarray | torch.Tensor) -> np.ndarray:
    """The colour of each point's pixel.

    Args:
        rgb: ``(H, W, 3)`` uint8 frame.
        pixels: ``(N, 2)`` pixel ``(u, v)`` (integer centres, as back-projection gives).
    Returns:
        ``(N, 3)`` uint8.
    """
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise InputError(f"rgb must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
    uv = np.rint(np.asarray(pixels, dtype=np.float64)).astype(np.int64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(f"pixels must have shape (N, 2), got {uv.shape}")
    H, W = img.shape[:2]
    bad = (uv[:, 0] < 0) | (uv[:, 0] >= W) | (uv[:, 1] < 0) | (uv[:, 1] >= H)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"pixel {i} at (u, v) = ({uv[i, 0]}, {uv[i, 1]}) is outside the {W}x{H} image "
            f"({int(bad.sum())} of {len(uv)} points)"
        )
    return img[uv[:, 1], uv[:, 0]].copy()


class ColourPointFeatures(nn.Module):
    """Per-point colour features from an image: the ``"colour"`` RGB input at inference.

    Same call as :class:`pipspose.nn.rgb.RGBPointFeatures`; no parameters.
    """

    def forward(self, image: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
        """Nearest-pixel colours.

        Args:
            image: ``(B, 3, H, W)`` RGB in ``[0, 1]`` (a uint8 frame divided by 255).
            uv: ``(B, N, 2)`` pixel ``(u, v)`` of each point in ``image``.
        Returns:
            ``(B, N, 3)`` in ``[-1, 1]``, in ``image``'s dtype.
        """
        if image.dim() != 4 or image.shape[1] != 3:
            raise InputError(f"image must be (B, 3, H, W), got {tuple(image.shape)}")
        B, _, H, W = image.shape
        if uv.dim() != 3 or uv.shape[0] != B or uv.shape[2] != 2:
            raise InputError(f"uv must be (B={B}, N, 2), got {tuple(uv.shape)}")
        lim = torch.tensor([W - 1, H - 1], dtype=uv.dtype, device=uv.device)
        out = (uv < -OUTSIDE_TOLERANCE_PX) | (uv > lim + OUTSIDE_TOLERANCE_PX)
        if bool(out.any()):
            raise InputError(
                f"{int(out.any(-1).sum())} point(s) project outside the {W}x{H} image "
                f"by more than {OUTSIDE_TOLERANCE_PX} px (wrong intrinsics or image?)"
            )
        idx = torch.round(uv).long()
        u = idx[..., 0].clamp(0, W - 1)
        v = idx[..., 1].clamp(0, H - 1)
        flat = image.flatten(2)  # (B, 3, H W)
        lin = (v * W + u)[:, None].expand(-1, 3, -1)  # (B, 3, N)
        # Round to the uint8 level first so image / 255 gives exactly colour_features.
        c = torch.round(torch.gather(flat, 2, lin) * 255.0)
        return (c / 127.5 - 1.0).transpose(1, 2).contiguous()
