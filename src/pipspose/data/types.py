"""The one sample type every loader yields, and its collated batch.

A :class:`Sample` is one object instance seen in one RGB-D frame: the back-projected
points of its mask in the camera frame (metres), the ground-truth similarity
``x_cam = s R x_obj + t`` (DESIGN.md conventions, ``s`` = box diagonal in metres), the
box size, the symmetry and the provenance. Samples hold numpy arrays (what files give);
:func:`collate` stacks them into a :class:`Batch` of torch tensors, ``B`` leading.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from pipspose.errors import InputError
from pipspose.geometry.symmetry import Symmetry

__all__ = ["Sample", "Batch", "BadFrame", "BadInstance", "collate", "crop_around_mask"]


def _arr(value: Any, shape: tuple[int | None, ...], name: str, dtype: Any) -> np.ndarray:
    a = np.asarray(value, dtype=dtype)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = ", ".join("?" if s is None else str(s) for s in shape)
        raise InputError(f"Sample.{name} must have shape ({want}), got {a.shape}")
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise InputError(f"Sample.{name} contains NaN or inf")
    return a


@dataclass
class Sample:
    """One object instance in one frame.

    Attributes:
        points: ``(N, 3)`` float32 observed points, camera frame, metres.
        rgb_crop: ``(h, w, 3)`` uint8 crop around the instance, or ``None``.
        K: ``(3, 3)`` float64 intrinsics.
        R: ``(3, 3)`` float64 ground-truth rotation, object to camera.
        t: ``(3,)`` float64 translation, metres (the box centre in the camera frame).
        scale: box diagonal ``s`` in metres (the NOCS scale).
        size: ``(3,)`` box extents in metres (``norm(size) == scale``).
        category: NOCS category name, or ``None`` for BOP objects.
        obj_id: BOP object id, or ``None`` for NOCS categories.
        symmetry: the object's :class:`pipspose.geometry.symmetry.Symmetry`.
        visibility: visible fraction in ``[0, 1]`` (BOP ``visib_fract``, the synthetic
            sidecar's ``visib_fract``), or NaN where the format does not record it
            (real NOCS).
        pixels: ``(N, 2)`` float64 pixel ``(u, v)`` of each point.
        source: file and frame id, e.g. ``"Real/test/scene_1/0000#inst3"``.
        canonical: ``(N, 3)`` float32 ground-truth canonical coordinates of the points
            from the file (NOCS coord map), or ``None`` where the format has none.
        colors: ``(N, 3)`` uint8 colour of each point's pixel in the frame's RGB image
            (the ``"colour"`` RGB input, :mod:`pipspose.nn.colour`), or ``None``.
    """

    points: np.ndarray
    rgb_crop: np.ndarray | None
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    scale: float
    size: np.ndarray
    category: str | None
    obj_id: int | None
    symmetry: Symmetry
    visibility: float
    pixels: np.ndarray
    source: str
    canonical: np.ndarray | None = field(default=None)
    colors: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        self.points = _arr(self.points, (None, 3), "points", np.float32)
        n = self.points.shape[0]
        self.pixels = _arr(self.pixels, (n, 2), "pixels", np.float64)
        self.K = _arr(self.K, (3, 3), "K", np.float64)
        self.R = _arr(self.R, (3, 3), "R", np.float64)
        self.t = _arr(self.t, (3,), "t", np.float64)
        self.size = _arr(self.size, (3,), "size", np.float64)
        if self.canonical is not None:
            self.canonical = _arr(self.canonical, (n, 3), "canonical", np.float32)
        if self.colors is not None:
            self.colors = _arr(self.colors, (n, 3), "colors", np.uint8)
        if self.rgb_crop is not None:
            self.rgb_crop = _arr(self.rgb_crop, (None, None, 3), "rgb_crop", np.uint8)
        if np.abs(self.R.T @ self.R - np.eye(3)).max() > 1e-4 or np.linalg.det(self.R) < 0:
            raise InputError(f"Sample.R is not a rotation (source {self.source})")
        self.scale = float(self.scale)
        if not self.scale > 0:
            raise InputError(f"Sample.scale must be > 0, got {self.scale} ({self.source})")
        self.visibility = float(self.visibility)
        if not (0.0 <= self.visibility <= 1.0 or np.isnan(self.visibility)):
            raise InputError(f"Sample.visibility must be in [0, 1], got {self.visibility}")
        if not isinstance(self.symmetry, Symmetry):
            raise InputError(f"Sample.symmetry must be a Symmetry, got {type(self.symmetry)}")

    def canonical_of(self, q: np.ndarray) -> np.ndarray:
        """Canonical coordinates ``x = R^T (q - t) / s`` of camera-frame points.

        Args:
            q: ``(*, 3)`` metres.
        Returns:
            ``(*, 3)`` float64.
        """
        return (np.asarray(q, dtype=np.float64) - self.t) @ self.R / self.scale


@dataclass
class Batch:
    """:func:`collate` of ``B`` samples with the same ``N``; tensors on one device.

    Attributes:
        points: ``(B, N, 3)`` float32. pixels: ``(B, N, 2)`` float32.
        K, R: ``(B, 3, 3)`` float32. t, size: ``(B, 3)``. scale, visibility: ``(B,)``.
        rgb: ``(B, h, w, 3)`` uint8 when every sample has a crop of one size, else None.
        canonical: ``(B, N, 3)`` when every sample has one, else None.
        category, obj_id, symmetry, source: per-sample lists.
    """

    points: torch.Tensor
    pixels: torch.Tensor
    K: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    scale: torch.Tensor
    size: torch.Tensor
    visibility: torch.Tensor
    rgb: torch.Tensor | None
    canonical: torch.Tensor | None
    category: list[str | None]
    obj_id: list[int | None]
    symmetry: list[Symmetry]
    source: list[str]

    def to(self, device: torch.device | str) -> Batch:
        """The same batch with every tensor on ``device``."""
        moved: dict[str, Any] = {
            k: (v.to(device) if isinstance(v, torch.Tensor) else v)
            for k, v in self.__dict__.items()
        }
        return Batch(**moved)

    def __len__(self) -> int:
        return int(self.points.shape[0])


def collate(samples: Sequence[Sample], dtype: torch.dtype = torch.float32) -> Batch:
    """Stack samples into a :class:`Batch` (usable as a ``DataLoader`` ``collate_fn``).

    Args:
        samples: ``B >= 1`` samples, all with the same number of points ``N``.
        dtype: floating dtype of the geometric tensors.
    Returns:
        :class:`Batch` with ``B`` leading.

    >>> from pipspose.geometry.symmetry import Symmetry
    >>> s = Sample(np.zeros((4, 3)), None, np.eye(3), np.eye(3), np.zeros(3), 1.0,
    ...            np.full(3, 3**-0.5), "can", None, Symmetry.from_nocs_class(4), 1.0,
    ...            np.zeros((4, 2)), "doc")
    >>> collate([s, s]).points.shape
    torch.Size([2, 4, 3])
    """
    if len(samples) == 0:
        raise InputError("collate needs at least one sample")
    ns = {s.points.shape[0] for s in samples}
    if len(ns) != 1:
        raise InputError(f"samples have different point counts {sorted(ns)}; subsample to one N")

    def stack(name: str) -> torch.Tensor:
        return torch.as_tensor(np.stack([getattr(s, name) for s in samples]), dtype=dtype)

    crops = [s.rgb_crop for s in samples]
    rgb = None
    if all(c is not None for c in crops) and len({c.shape for c in crops}) == 1:  # type: ignore[union-attr]
        rgb = torch.as_tensor(np.stack(crops))  # type: ignore[arg-type]
    canon = None
    if all(s.canonical is not None for s in samples):
        canon = stack("canonical")
    return Batch(
        points=stack("points"),
        pixels=stack("pixels"),
        K=stack("K"),
        R=stack("R"),
        t=stack("t"),
        scale=torch.tensor([s.scale for s in samples], dtype=dtype),
        size=stack("size"),
        visibility=torch.tensor([s.visibility for s in samples], dtype=dtype),
        rgb=rgb,
        canonical=canon,
        category=[s.category for s in samples],
        obj_id=[s.obj_id for s in samples],
        symmetry=[s.symmetry for s in samples],
        source=[s.source for s in samples],
    )


@dataclass(frozen=True)
class BadFrame:
    """A frame a loader skipped (``skip_bad=True``): its path and the error's message."""

    path: str
    error: str


@dataclass(frozen=True)
class BadInstance:
    """One object instance a loader skipped while keeping the rest of its image
    (``skip_bad=True``): the sample's ``source`` (``split/scene/image#gt<id>``), its
    object id and the error's message."""

    source: str
    obj_id: int | None
    error: str


def crop_around_mask(
    rgb: np.ndarray, mask: np.ndarray, pad: float = 0.1, size: int | None = None
) -> np.ndarray:
    """The RGB crop around a mask's bounding box, grown by ``pad`` of its side.

    Args:
        rgb: ``(H, W, 3)`` uint8.
        mask: ``(H, W)`` bool, not empty.
        pad: fraction of the box side added on each side.
        size: resize the (square) crop to ``size x size`` (bilinear); ``None`` keeps
            the box's own (rectangular) size.
    Returns:
        ``(h, w, 3)`` uint8.

    >>> m = np.zeros((10, 10), bool); m[2:4, 3:7] = True
    >>> crop_around_mask(np.zeros((10, 10, 3), np.uint8), m, pad=0.0).shape
    (2, 4, 3)
    """
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        raise InputError("crop_around_mask: the mask is empty")
    h, w = mask.shape
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    if size is not None:  # A square box, so resizing keeps the aspect ratio.
        side = max(y1 - y0, x1 - x0)
        cy, cx = (y0 + y1) / 2, (x0 + x1) / 2
        y0, y1 = int(round(cy - side / 2)), int(round(cy + side / 2))
        x0, x1 = int(round(cx - side / 2)), int(round(cx + side / 2))
    py, px = int(round(pad * (y1 - y0))), int(round(pad * (x1 - x0)))
    y0, y1 = max(0, y0 - py), min(h, y1 + py)
    x0, x1 = max(0, x0 - px), min(w, x1 + px)
    crop = np.ascontiguousarray(rgb[y0:y1, x0:x1])
    if size is not None:
        from PIL import Image

        crop = np.asarray(Image.fromarray(crop).resize((size, size), Image.Resampling.BILINEAR))
    return crop
