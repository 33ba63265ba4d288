"""Pinhole camera: back-projection, projection, depth units and intrinsics checks.

OpenCV convention (x right, y down, z forward), pixel centres at integer ``(u, v)``,
``u = fx * x / z + skew * y / z + cx``, ``v = fy * y / z + cy``; ``u`` indexes columns
(width) and ``v`` rows (height). Depth is metres inside the library; the conversion
from the stored image happens once, in :func:`depth_to_metres`, which refuses images
whose values look like the wrong unit rather than guessing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
import torch

from pipspose.errors import DataFormatError, DegenerateInputError, InputError

__all__ = [
    "BackprojectedPoints",
    "backproject",
    "check_intrinsics",
    "depth_to_metres",
    "depth_to_points",
    "intrinsics_from_json",
    "project",
]

#: Field of view bounds (degrees) that :func:`check_intrinsics` accepts on each axis.
FOV_RANGE_DEG = (10.0, 170.0)


class BackprojectedPoints(NamedTuple):
    """Result of :func:`backproject`.

    Attributes:
        points: ``(N, 3)`` camera-frame points, metres.
        pixels: ``(N, 2)`` long, the ``(u, v)`` pixel of each point (row-major order).
    """

    points: torch.Tensor
    pixels: torch.Tensor


def _check_K_tensor(K: object, name: str = "K") -> torch.Tensor:
    if not isinstance(K, torch.Tensor):
        raise InputError(
            f"{name} must be a torch.Tensor, got {type(K).__name__} "
            "(convert numpy arrays explicitly with torch.from_numpy)"
        )
    if K.dim() < 2 or tuple(K.shape[-2:]) != (3, 3):
        raise InputError(f"{name} must have shape (3, 3) or (*, 3, 3), got {tuple(K.shape)}")
    if not K.is_floating_point() or not bool(torch.isfinite(K).all()):
        raise InputError(f"{name} must be a finite floating-point tensor")
    return K


def _check_image(x: object, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise InputError(
            f"{name} must be a torch.Tensor, got {type(x).__name__} "
            "(convert numpy arrays explicitly with torch.from_numpy)"
        )
    if x.dim() != 2:
        raise InputError(f"{name} must have shape (H, W), got {tuple(x.shape)}")
    return x


def _pixel_rays(H: int, W: int, K: torch.Tensor) -> torch.Tensor:
    """``(H, W, 3)`` rays ``K^{-1} (u, v, 1)`` with unit z."""
    v, u = torch.meshgrid(
        torch.arange(H, dtype=K.dtype, device=K.device),
        torch.arange(W, dtype=K.dtype, device=K.device),
        indexing="ij",
    )
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    y = (v - cy) / fy
    x = (u - cx - skew * y) / fx
    return torch.stack([x, y, torch.ones_like(x)], dim=-1)


def depth_to_points(depth_m: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Back-project every pixel of a depth image (zero depth gives the origin).

    Args:
        depth_m: ``(H, W)`` depth in metres (z, not ray length).
        K: ``(3, 3)`` intrinsics.
    Returns:
        ``(H, W, 3)`` camera-frame points.

    >>> K = torch.tensor([[100.0, 0, 1], [0, 100.0, 1], [0, 0, 1]])
    >>> depth_to_points(torch.ones(3, 3), K)[1, 1]
    tensor([0., 0., 1.])
    """
    depth_m = _check_image(depth_m, "depth_m")
    K = _check_K_tensor(K)
    if K.dim() != 2:
        raise InputError(f"K must have shape (3, 3), got {tuple(K.shape)}")
    if not depth_m.is_floating_point():
        raise InputError(f"depth_m must be floating point (metres), got dtype {depth_m.dtype}")
    rays = _pixel_rays(depth_m.shape[0], depth_m.shape[1], K.to(depth_m.dtype))
    return rays * depth_m[..., None]


def backproject(depth_m: torch.Tensor, mask: torch.Tensor, K: torch.Tensor) -> BackprojectedPoints:
    """Camera-frame points of the masked pixels with valid (positive, finite) depth.

    Args:
        depth_m: ``(H, W)`` depth in metres.
        mask: ``(H, W)`` bool, the object's pixels.
        K: ``(3, 3)`` intrinsics.
    Returns:
        :class:`BackprojectedPoints` with ``N`` = number of valid masked pixels.

    >>> K = torch.tensor([[100.0, 0, 1], [0, 100.0, 1], [0, 0, 1]])
    >>> mask = torch.zeros(3, 3, dtype=torch.bool); mask[1, 2] = True
    >>> backproject(torch.ones(3, 3), mask, K).pixels
    tensor([[2, 1]])
    """
    depth_m = _check_image(depth_m, "depth_m")
    mask = _check_image(mask, "mask")
    if mask.dtype != torch.bool:
        raise InputError(f"mask must be a bool tensor, got dtype {mask.dtype}")
    if mask.shape != depth_m.shape:
        raise InputError(
            f"mask shape {tuple(mask.shape)} must equal depth_m shape {tuple(depth_m.shape)}"
        )
    pts = depth_to_points(depth_m, K)
    valid = mask & (depth_m > 0) & torch.isfinite(depth_m)
    vu = torch.nonzero(valid)
    return BackprojectedPoints(pts[valid], vu.flip(-1))


def project(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pixel coordinates ``(u, v)`` of camera-frame points (differentiable).

    Args:
        points: ``(*, N, 3)``, all with ``z > 0``.
        K: ``(3, 3)`` or ``(*, 3, 3)``.
    Returns:
        ``(*, N, 2)``.
    Raises:
        DegenerateInputError: a point at or behind the camera plane (``z <= 0``).

    >>> K = torch.tensor([[100.0, 0, 1], [0, 100.0, 1], [0, 0, 1]])
    >>> project(torch.tensor([[0.01, 0.0, 1.0]]), K)
    tensor([[2., 1.]])
    """
    if not isinstance(points, torch.Tensor) or points.dim() < 2 or points.shape[-1] != 3:
        got = tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__
        raise InputError(f"points must be a torch.Tensor of shape (*, N, 3), got {got}")
    K = _check_K_tensor(K)
    z = points[..., 2]
    if bool((z <= 0).any()):
        raise DegenerateInputError(
            f"points: {int((z <= 0).sum())} of {z.numel()} have z <= 0 (at or behind the "
            "camera) and cannot be projected"
        )
    Kb = K.to(points.dtype)[..., None, :, :]
    uvw = (Kb @ points[..., None])[..., 0]
    return uvw[..., :2] / uvw[..., 2:3]


def depth_to_metres(
    depth: np.ndarray, depth_scale: float | None = None, source: str = "depth"
) -> np.ndarray:
    """Convert a stored depth image to metres, refusing values in the wrong unit.

    ``uint16`` images hold millimetres times ``depth_scale`` (the BOP convention:
    ``mm = value * depth_scale``); float images hold metres times ``depth_scale``.
    Zero, NaN and inf mean "no depth" and come back as 0.

    Args:
        depth: ``(H, W)`` uint16, float32 or float64.
        depth_scale: multiplier of the stored values (default 1).
        source: what to call the image in errors (a path, a CLI option).
    Returns:
        ``(H, W)`` float32 metres.
    Raises:
        InputError: another dtype or shape; negative values; no valid pixel; a median
            valid depth that looks like the wrong unit (float > 20 m: millimetres?;
            uint16 < 10 mm: metres cast to integers?).

    >>> depth_to_metres(np.array([[0, 1500]], dtype=np.uint16))
    array([[0. , 1.5]], dtype=float32)
    """
    if not isinstance(depth, np.ndarray):
        raise InputError(f"{source}: depth must be a numpy array, got {type(depth).__name__}")
    if depth.ndim != 2:
        raise InputError(f"{source}: depth must have shape (H, W), got {depth.shape}")
    scale = 1.0 if depth_scale is None else float(depth_scale)
    if not (math.isfinite(scale) and scale > 0):
        raise InputError(f"{source}: depth_scale must be a positive number, got {depth_scale}")
    if depth.dtype == np.uint16:
        metres = depth.astype(np.float64) * scale / 1000.0
    elif depth.dtype in (np.float32, np.float64):
        metres = np.where(np.isfinite(depth), depth, 0.0).astype(np.float64) * scale
    else:
        raise InputError(
            f"{source}: depth dtype must be uint16 (millimetres) or float32/float64 "
            f"(metres), got {depth.dtype}"
        )
    if (metres < 0).any():
        raise InputError(f"{source}: depth has negative values (min {metres.min():.4g})")
    valid = metres[metres > 0]
    if valid.size == 0:
        raise InputError(f"{source}: depth has no valid pixel (all zero or non-finite)")
    median = float(np.median(valid))
    if depth.dtype == np.uint16 and median < 0.010:
        raise InputError(
            f"{source}: median valid depth is {median * 1000:.4g} mm, which looks like "
            "metres cast to integers; store millimetres or pass depth_scale= (the factor "
            "from stored values to millimetres, e.g. 1000 for metres)"
        )
    if depth.dtype != np.uint16 and median > 20.0:
        raise InputError(
            f"{source}: median valid depth is {median:.4g} m, which looks like millimetres "
            "in a float image; pass depth_scale=0.001 (the factor to metres)"
        )
    return metres.astype(np.float32)


def check_intrinsics(K: object, width: int, height: int, source: str = "camera") -> np.ndarray:
    """Validate a pinhole intrinsics matrix against its image size.

    Accepts non-zero skew ``K[0, 1]``. Requires ``K[1, 0] = K[2, 0] = K[2, 1] = 0``,
    ``K[2, 2] = 1``, ``fx, fy > 0``, a field of view within :data:`FOV_RANGE_DEG` on
    both axes, and the principal point inside the image (``-0.5 <= cx <= W - 0.5``).

    Args:
        K: ``(3, 3)`` array-like (numpy, torch, nested lists).
        width, height: image size in pixels.
        source: what to call the camera in errors.
    Returns:
        ``(3, 3)`` float64 numpy copy of ``K``.

    >>> float(check_intrinsics([[577.5, 0, 319.5], [0, 577.5, 239.5], [0, 0, 1]], 640, 480)[0, 0])
    577.5
    """
    if isinstance(K, torch.Tensor):
        K = K.detach().cpu().numpy()
    try:
        Kn = np.array(K, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{source}: K must be a 3x3 array of numbers ({err})") from None
    if Kn.shape != (3, 3):
        raise InputError(f"{source}: K must have shape (3, 3), got {Kn.shape}")
    if not np.isfinite(Kn).all():
        raise InputError(f"{source}: K has NaN or inf entries: {Kn.tolist()}")
    for name, val in (("width", width), ("height", height)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val <= 0:
            raise InputError(f"{source}: image {name} must be a positive integer, got {val!r}")
    if Kn[1, 0] != 0 or Kn[2, 0] != 0 or Kn[2, 1] != 0 or Kn[2, 2] != 1:
        raise InputError(
            f"{source}: K must be upper triangular with last row (0, 0, 1), got rows "
            f"{Kn[1].tolist()} and {Kn[2].tolist()}"
        )
    fx, fy, cx, cy = Kn[0, 0], Kn[1, 1], Kn[0, 2], Kn[1, 2]
    for name, f in (("fx", fx), ("fy", fy)):
        if f <= 0:
            raise InputError(f"{source}: {name} must be > 0 pixels, got {f:g}")
    for name, c, size in (("cx", cx, width), ("cy", cy, height)):
        if not -0.5 <= c <= size - 0.5:
            raise InputError(
                f"{source}: principal point {name}={c:g} is outside the image "
                f"[-0.5, {size - 0.5:g}]"
            )
    lo, hi = FOV_RANGE_DEG
    for axis, name, f, c, size in (
        ("horizontal", "fx", fx, cx, width),
        ("vertical", "fy", fy, cy, height),
    ):
        # Pixels span [-0.5, size - 0.5] around their integer centres.
        fov = math.degrees(math.atan((c + 0.5) / f) + math.atan((size - 0.5 - c) / f))
        if not lo <= fov <= hi:
            raise InputError(
                f"{source}: {axis} field of view {fov:.3g} deg from {name}={f:g} and "
                f"{'width' if axis == 'horizontal' else 'height'} {size} is outside "
                f"[{lo:g}, {hi:g}] deg (wrong unit or image size?)"
            )
    return Kn


def _number(obj: Mapping, key: str, source: str) -> float:
    val = obj[key]
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
        raise DataFormatError(source, f"field {key!r} must be a finite number, got {val!r}")
    return float(val)


def intrinsics_from_json(obj: Mapping, source: str) -> np.ndarray:
    """Intrinsics from a parsed JSON object.

    Accepts ``{"fx", "fy", "cx", "cy"}`` (optional ``"skew"``), or ``{"K": ...}`` /
    ``{"cam_K": ...}`` (BOP) as 3x3 nested lists or 9 row-major numbers. Other keys
    are ignored, except ``"width"`` and ``"height"``: when both are present the result
    goes through :func:`check_intrinsics`.

    Args:
        obj: the parsed JSON object.
        source: the file it came from, named in errors.
    Returns:
        ``(3, 3)`` float64.

    >>> intrinsics_from_json({"fx": 500, "fy": 500, "cx": 320, "cy": 240}, "cam.json")[0]
    array([500.,   0., 320.])
    """
    if not isinstance(obj, Mapping):
        raise DataFormatError(source, f"intrinsics must be a JSON object, got {type(obj).__name__}")
    matrix_keys = [k for k in ("K", "cam_K") if k in obj]
    scalar_keys = ("fx", "fy", "cx", "cy")
    if len(matrix_keys) > 1:
        raise DataFormatError(source, "give one of 'K' and 'cam_K', not both")
    if matrix_keys:
        key = matrix_keys[0]
        try:
            K = np.array(obj[key], dtype=np.float64)
        except (TypeError, ValueError):
            raise DataFormatError(
                source, f"field {key!r} must be 3x3 or 9 numbers, got {obj[key]!r}"
            ) from None
        if K.shape == (9,):
            K = K.reshape(3, 3)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise DataFormatError(
                source, f"field {key!r} must be 3x3 or 9 finite numbers, got {obj[key]!r}"
            )
        present = [k for k in scalar_keys if k in obj]
        if present:
            raise DataFormatError(
                source, f"give either {key!r} or fx/fy/cx/cy, not both (found {present})"
            )
    else:
        missing = [k for k in scalar_keys if k not in obj]
        if missing:
            raise DataFormatError(
                source, f"intrinsics need 'K' or all of fx, fy, cx, cy; missing field(s) {missing}"
            )
        fx, fy, cx, cy = (_number(obj, k, source) for k in scalar_keys)
        skew = _number(obj, "skew", source) if "skew" in obj else 0.0
        K = np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if "width" in obj and "height" in obj:
        try:
            check_intrinsics(K, obj["width"], obj["height"], source=source)
        except InputError as err:
            raise DataFormatError(source, str(err).removeprefix(f"{source}: ")) from None
    return K
