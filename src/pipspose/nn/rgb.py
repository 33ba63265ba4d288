"""Per-point RGB features from DINOv2 (paper: "we crop the image to make it only
contain the target object and feed it into the DINOv2 to extract the RGB features ...
projected onto the RGB feature maps ... with a bilinear interpolation").

DINOv2 comes from ``transformers`` (``Dinov2Model``), an optional dependency (the
``rgb`` extra) imported only when a function here needs it; weights are read from a
local folder (``from_pretrained(local_dir, local_files_only=True)``), never
downloaded. The features are per-point scalars that do not depend on the 3-D frame,
so the implicit field can fuse them with its invariant path without breaking
equivariance.

Pixel convention (:mod:`pipspose.geometry`): pixel centres at integer ``(u, v)``,
``u`` along the width. A ``(B, C, h, w)`` patch-feature map covers the image evenly,
so image pixel ``u`` sits at feature-map position ``(u + 0.5) w / W - 0.5``; this is
``grid_sample`` with ``align_corners=False``, which holds whether or not the image was
resized to a multiple of the patch size.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any, NamedTuple, cast

import torch
import torch.nn.functional as F
from torch import nn

from pipspose.errors import DataFormatError, InputError

__all__ = [
    "CroppedImage",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "RGBPointFeatures",
    "crop_to_box",
    "dinov2_feature_map",
    "load_dinov2",
    "sample_feature_map",
]

#: The normalisation DINOv2 was trained with (ImageNet statistics, RGB order).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

#: How far (pixels) a sampled point may lie outside the image before it is an error;
#: within it the border feature is used (a back-projected point plus depth noise).
OUTSIDE_TOLERANCE_PX = 1.0


class CroppedImage(NamedTuple):
    """Result of :func:`crop_to_box`."""

    image: torch.Tensor
    """``(B, 3, S, S)`` the resampled crops."""
    uv: torch.Tensor
    """``(B, N, 2)`` the points' pixel coordinates in the crop."""


def _transformers() -> Any:
    try:
        return importlib.import_module("transformers")
    except ImportError as err:
        raise InputError(
            "RGB features need the optional dependency 'transformers' "
            "(pip install 'pipspose[rgb]' or pip install transformers)"
        ) from err


def load_dinov2(local_dir: str | Path) -> nn.Module:
    """A pretrained ``transformers`` ``Dinov2Model`` from a local folder (the layout
    ``save_pretrained`` writes: ``config.json`` and the weights); nothing is downloaded.

    Args:
        local_dir: folder with ``config.json`` and ``model.safetensors`` (or
            ``pytorch_model.bin``).
    Returns:
        the model in eval mode.
    """
    path = Path(local_dir)
    if not path.is_dir():
        raise DataFormatError(path, "DINOv2 weights folder does not exist")
    if not (path / "config.json").is_file():
        raise DataFormatError(path, "no config.json: expected a folder written by save_pretrained")
    tf = _transformers()
    try:
        model = tf.Dinov2Model.from_pretrained(str(path), local_files_only=True)
    except OSError as err:
        raise DataFormatError(path, f"cannot load DINOv2 weights: {err}") from err
    return model.eval()


def _check_image(image: torch.Tensor) -> None:
    if not isinstance(image, torch.Tensor) or image.dim() != 4 or image.shape[1] != 3:
        raise InputError(
            "image must be an RGB tensor of shape (B, 3, H, W), "
            f"got {getattr(image, 'shape', image)}"
        )
    if not image.is_floating_point():
        raise InputError(f"image must be floating point in [0, 1], got dtype {image.dtype}")


def dinov2_feature_map(model: nn.Module, image: torch.Tensor) -> torch.Tensor:
    """DINOv2 patch features of an image, as a feature map.

    The image is normalised with the ImageNet statistics and resized (bilinear) to the
    nearest multiple of the patch size, at least one patch per side.

    Args:
        model: a ``transformers`` ``Dinov2Model``.
        image: ``(B, 3, H, W)`` RGB in ``[0, 1]``.
    Returns:
        ``(B, C, h, w)`` with ``h = round(H / p)``, ``w = round(W / p)``, ``p`` the patch
        size and ``C`` the hidden size.
    """
    _check_image(image)
    p = int(cast(Any, model).config.patch_size)
    B, _, H, W = image.shape
    h, w = max(1, round(H / p)), max(1, round(W / p))
    mean = torch.tensor(IMAGENET_MEAN, dtype=image.dtype, device=image.device)
    std = torch.tensor(IMAGENET_STD, dtype=image.dtype, device=image.device)
    x = (image - mean[:, None, None]) / std[:, None, None]
    if (H, W) != (h * p, w * p):
        x = F.interpolate(x, size=(h * p, w * p), mode="bilinear", align_corners=False)
    tokens = model(pixel_values=x).last_hidden_state  # (B, 1 + h w, C): CLS first
    patches = tokens[:, tokens.shape[1] - h * w :]
    return patches.transpose(1, 2).reshape(B, -1, h, w)


def sample_feature_map(
    feature_map: torch.Tensor, uv: torch.Tensor, image_size: tuple[int, int]
) -> torch.Tensor:
    """Bilinear features of a map at pixel positions of the image it was computed from.

    Args:
        feature_map: ``(B, C, h, w)``.
        uv: ``(B, N, 2)`` pixel coordinates ``(u, v)`` in the image (centres at integers).
        image_size: ``(H, W)`` of that image.
    Returns:
        ``(B, N, C)``.

    >>> fmap = torch.arange(4.0).reshape(1, 1, 2, 2)  # 2x2 map of a 4x4 image
    >>> sample_feature_map(fmap, torch.tensor([[[0.5, 0.5], [2.5, 0.5], [1.5, 1.5]]]), (4, 4))
    tensor([[[0.0000],
             [1.0000],
             [1.5000]]])
    """
    if feature_map.dim() != 4:
        raise InputError(f"feature_map must be (B, C, h, w), got {tuple(feature_map.shape)}")
    B = feature_map.shape[0]
    if uv.dim() != 3 or uv.shape[0] != B or uv.shape[-1] != 2:
        raise InputError(f"uv must have shape (B={B}, N, 2), got {tuple(uv.shape)}")
    if not torch.isfinite(uv).all():
        raise InputError("uv contains NaN or infinite pixel coordinates")
    H, W = image_size
    tol = OUTSIDE_TOLERANCE_PX
    out = (uv[..., 0] < -0.5 - tol) | (uv[..., 0] > W - 0.5 + tol)
    out |= (uv[..., 1] < -0.5 - tol) | (uv[..., 1] > H - 0.5 + tol)
    if bool(out.any()):
        raise InputError(
            f"{int(out.sum())} of the uv points lie more than {tol} px outside the "
            f"{W}x{H} image (u in [-0.5, {W - 0.5}], v in [-0.5, {H - 0.5}] expected)"
        )
    size = torch.tensor([W, H], dtype=uv.dtype, device=uv.device)
    grid = ((uv + 0.5) / size * 2 - 1).to(feature_map.dtype)[:, :, None, :]  # (B, N, 1, 2)
    s = F.grid_sample(
        feature_map, grid, mode="bilinear", padding_mode="border", align_corners=False
    )
    return s[..., 0].transpose(1, 2)


def crop_to_box(
    image: torch.Tensor, uv: torch.Tensor, box: torch.Tensor, size: int
) -> CroppedImage:
    """Crop each image to a square box around the object and resample it to
    ``size x size`` (bilinear), moving the points' pixel coordinates with it.

    Args:
        image: ``(B, 3, H, W)``.
        uv: ``(B, N, 2)`` pixel coordinates in the full image.
        box: ``(B, 4)`` boxes ``(u0, v0, u1, v1)`` in pixels (the crop spans the pixel
            edges ``u0 - 0.5 .. u1 + 0.5``), ``u1 >= u0`` and ``v1 >= v0``.
        size: crop side ``S`` in pixels.
    Returns:
        :class:`CroppedImage` with ``(B, 3, S, S)`` and ``(B, N, 2)``.

    >>> img = torch.rand(1, 3, 8, 8)
    >>> c = crop_to_box(img, torch.tensor([[[2.0, 3.0]]]), torch.tensor([[2.0, 2, 5, 5]]), 4)
    >>> c.uv.tolist(), bool(torch.allclose(c.image[0, :, 1, 0], img[0, :, 3, 2]))
    ([[[0.0, 1.0]]], True)
    """
    _check_image(image)
    B, _, H, W = image.shape
    if box.shape != (B, 4):
        raise InputError(f"box must have shape (B={B}, 4), got {tuple(box.shape)}")
    if uv.dim() != 3 or uv.shape[0] != B or uv.shape[-1] != 2:
        raise InputError(f"uv must have shape (B={B}, N, 2), got {tuple(uv.shape)}")
    if size < 1:
        raise InputError(f"size must be >= 1, got {size}")
    lo, hi = box[:, :2] - 0.5, box[:, 2:] + 0.5  # pixel edges, (B, 2) each
    if bool(((hi - lo) <= 0).any()):
        raise InputError(f"box must have u1 >= u0 and v1 >= v0, got {box.tolist()}")
    scale = size / (hi - lo)  # crop pixels per image pixel
    crop_uv = (uv - lo[:, None]) * scale[:, None] - 0.5
    # Crop pixel centres, mapped back to image pixels, then to grid_sample's [-1, 1].
    centres = torch.arange(size, dtype=image.dtype, device=image.device) + 0.5
    u = lo[:, 0:1] + centres / scale[:, 0:1]  # (B, S) image pixel coordinates
    v = lo[:, 1:2] + centres / scale[:, 1:2]
    gu = ((u + 0.5) / W * 2 - 1)[:, None, :].expand(B, size, size)
    gv = ((v + 0.5) / H * 2 - 1)[:, :, None].expand(B, size, size)
    grid = torch.stack([gu, gv], dim=-1)
    crop = F.grid_sample(image, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return CroppedImage(crop, crop_uv)


class RGBPointFeatures(nn.Module):
    """DINOv2 features at the image positions of points, optionally projected to
    ``out_dim`` channels by a learned linear map.

    Args:
        backbone: a ``transformers`` ``Dinov2Model`` (pretrained via :func:`load_dinov2`,
            or a small random-weight one in tests).
        out_dim: output channels; ``None`` keeps DINOv2's hidden size.
        freeze: keep the backbone fixed (no gradient, eval mode); the projection still
            trains.
    """

    def __init__(
        self, backbone: nn.Module, out_dim: int | None = None, freeze: bool = True
    ) -> None:
        super().__init__()
        self.backbone = backbone
        self.freeze = freeze
        hidden = int(cast(Any, backbone).config.hidden_size)
        self.proj: nn.Module = nn.Identity() if out_dim is None else nn.Linear(hidden, out_dim)
        self.out_channels = hidden if out_dim is None else int(out_dim)
        if freeze:
            self.backbone.requires_grad_(False)

    @classmethod
    def from_pretrained(
        cls, local_dir: str | Path, out_dim: int | None = None, freeze: bool = True
    ) -> RGBPointFeatures:
        """Build around the weights in ``local_dir`` (see :func:`load_dinov2`)."""
        return cls(load_dinov2(local_dir), out_dim=out_dim, freeze=freeze)

    def train(self, mode: bool = True) -> RGBPointFeatures:
        super().train(mode)
        if self.freeze:
            self.backbone.eval()  # a frozen backbone keeps its dropout off
        return self

    def forward(self, image: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
        """Per-point features.

        Args:
            image: ``(B, 3, H, W)`` RGB in ``[0, 1]`` (typically the object crop).
            uv: ``(B, N, 2)`` the points' pixel coordinates in ``image``.
        Returns:
            ``(B, N, C)``.
        """
        _check_image(image)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.freeze):
            fmap = dinov2_feature_map(self.backbone, image)
        feats = sample_feature_map(fmap, uv, (image.shape[2], image.shape[3]))
        return self.proj(feats)
