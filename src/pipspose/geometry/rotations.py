"""Rotations: conversions, geodesic distance, random rotations, finite rotation groups.

Every function is batched over leading dimensions ``*`` and differentiable where the
underlying map is smooth. Quaternions are scalar-first (``w, x, y, z``) and are
returned with ``w >= 0``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch

from pipspose.configs.groups import GROUP_ORDERS
from pipspose.errors import InputError

__all__ = [
    "axis_angle_to_matrix",
    "geodesic_angle",
    "hat",
    "matrix_to_axis_angle",
    "matrix_to_quat_wxyz",
    "quat_wxyz_to_matrix",
    "random_rotations",
    "rotation_about_axis",
    "rotation_group",
    "GROUP_ORDERS",
]

#: Orders of the finite rotation groups offered by :func:`rotation_group`.


def _check_last(x: torch.Tensor, shape: tuple[int, ...], name: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[-len(shape) :]) != shape or x.dim() < len(shape):
        want = ", ".join(["*"] + [str(s) for s in shape])
        raise InputError(f"{name} must have shape ({want}), got {tuple(x.shape)}")


def hat(v: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrix of a vector, ``hat(v) @ w == cross(v, w)``.

    Args:
        v: ``(*, 3)``.
    Returns:
        ``(*, 3, 3)``.

    >>> hat(torch.tensor([0.0, 0.0, 1.0])) @ torch.tensor([1.0, 0.0, 0.0])
    tensor([0., 1., 0.])
    """
    _check_last(v, (3,), "v")
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*v.shape[:-1], 3, 3)


def quat_wxyz_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of a (not necessarily unit) quaternion in ``w, x, y, z`` order.

    Args:
        q: ``(*, 4)``, non-zero.
    Returns:
        ``(*, 3, 3)`` rotation matrices.

    >>> quat_wxyz_to_matrix(torch.tensor([1.0, 0.0, 0.0, 0.0]))
    tensor([[1., 0., 0.],
            [0., 1., 0.],
            [0., 0., 1.]])
    """
    _check_last(q, (4,), "q")
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(q.dtype).tiny)
    w, x, y, z = q.unbind(-1)
    m = torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    )
    return m.reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat_wxyz(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternion (``w, x, y, z``, ``w >= 0``) of a rotation matrix.

    Uses the numerically stable branch (largest of ``1 + tr``, ``1 + 2 R_ii - tr``).

    Args:
        R: ``(*, 3, 3)`` rotation matrices.
    Returns:
        ``(*, 4)``.

    >>> matrix_to_quat_wxyz(torch.eye(3))
    tensor([1., 0., 0., 0.])
    """
    _check_last(R, (3, 3), "R")
    m = R
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    t = torch.stack(
        [
            1 + m00 + m11 + m22,
            1 + m00 - m11 - m22,
            1 - m00 + m11 - m22,
            1 - m00 - m11 + m22,
        ],
        dim=-1,
    )
    cand = torch.stack(
        [
            torch.stack([t[..., 0], m21 - m12, m02 - m20, m10 - m01], dim=-1),
            torch.stack([m21 - m12, t[..., 1], m01 + m10, m02 + m20], dim=-1),
            torch.stack([m02 - m20, m01 + m10, t[..., 2], m12 + m21], dim=-1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, t[..., 3]], dim=-1),
        ],
        dim=-2,
    )  # (*, 4 candidates, 4)
    best = t.max(dim=-1).indices
    tb = t.gather(-1, best[..., None]).clamp_min(torch.finfo(R.dtype).tiny)
    q = cand.gather(-2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / (2 * tb.sqrt())
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def axis_angle_to_matrix(v: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of an axis-angle vector (direction = axis, norm = angle in
    radians), by Rodrigues' formula with a Taylor expansion near zero.

    Args:
        v: ``(*, 3)``.
    Returns:
        ``(*, 3, 3)``.

    >>> axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2])).round(decimals=6)
    tensor([[ 0., -1.,  0.],
            [ 1.,  0.,  0.],
            [ 0.,  0.,  1.]])
    """
    _check_last(v, (3,), "v")
    theta2 = (v * v).sum(-1)
    small = theta2 < 1e-8
    theta = theta2.clamp_min(1e-12).sqrt()
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-12))
    K = hat(v)
    eye = torch.eye(3, dtype=v.dtype, device=v.device).expand(K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Axis-angle vector (angle in ``[0, pi]``) of a rotation matrix, via the quaternion
    (stable near 0 and near pi).

    Args:
        R: ``(*, 3, 3)``.
    Returns:
        ``(*, 3)``.
    """
    q = matrix_to_quat_wxyz(R)
    w, xyz = q[..., 0], q[..., 1:]
    s = xyz.norm(dim=-1)
    angle = 2 * torch.atan2(s, w)
    small = s < 1e-6
    factor = torch.where(small, 2 / w.clamp_min(1e-12), angle / s.clamp_min(1e-12))
    return xyz * factor[..., None]


def rotation_about_axis(axis: torch.Tensor, angle: torch.Tensor | float) -> torch.Tensor:
    """Rotation by ``angle`` radians about ``axis`` (normalised here).

    Args:
        axis: ``(*, 3)`` or ``(3,)``, non-zero.
        angle: ``(*)`` or a float.
    Returns:
        ``(*, 3, 3)`` (broadcast of the two batch shapes).
    """
    _check_last(axis, (3,), "axis")
    n = axis.norm(dim=-1, keepdim=True)
    if bool((n == 0).any()):
        raise InputError("axis must be non-zero")
    angle_t = torch.as_tensor(angle, dtype=axis.dtype, device=axis.device)
    return axis_angle_to_matrix(axis / n * angle_t[..., None])


def geodesic_angle(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Geodesic distance on SO(3), the angle of ``R1^T R2`` in radians, in ``[0, pi]``.

    Computed as ``atan2(sin, cos)``, accurate at 0 and pi alike (``arccos`` of the trace
    loses half the digits near 0).

    Args:
        R1, R2: ``(*, 3, 3)`` (broadcast).
    Returns:
        ``(*)``.

    >>> float(geodesic_angle(torch.eye(3), torch.eye(3)))
    0.0
    """
    _check_last(R1, (3, 3), "R1")
    _check_last(R2, (3, 3), "R2")
    A = R1.transpose(-1, -2) @ R2
    cos = (A.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    axis = torch.stack(
        [A[..., 2, 1] - A[..., 1, 2], A[..., 0, 2] - A[..., 2, 0], A[..., 1, 0] - A[..., 0, 1]],
        dim=-1,
    )
    sin = axis.norm(dim=-1) / 2
    return torch.atan2(sin, cos)


def random_rotations(
    n: int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """``n`` rotations drawn uniformly (Haar measure) from SO(3), from normalised
    Gaussian quaternions.

    Args:
        n: how many.
        generator: source of randomness (its device is where the numbers are drawn).
    Returns:
        ``(n, 3, 3)``.

    >>> random_rotations(2, torch.Generator().manual_seed(0)).shape
    torch.Size([2, 3, 3])
    """
    if n < 0:
        raise InputError(f"n must be >= 0, got {n}")
    gen_device = generator.device if generator is not None else "cpu"
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64, device=gen_device)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    return quat_wxyz_to_matrix(q).to(dtype=dtype, device=device)


def _rot_np(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)


@functools.cache
def _group_np(name: str) -> np.ndarray:
    phi = (1 + math.sqrt(5)) / 2
    # Generators share the 2-fold axis z and the 3-fold axis (1,1,1), so T < O and T < I
    # in the same orientation (T's elements are literally among O's and I's).
    c3 = _rot_np((1, 1, 1), 2 * math.pi / 3)
    c2z = _rot_np((0, 0, 1), math.pi)
    gens = {
        "C1": [np.eye(3)],
        "T": [c3, c2z],
        "O": [c3, _rot_np((0, 0, 1), math.pi / 2)],
        # 5-fold axis through the icosahedron vertex (0, 1, phi).
        "I": [c3, c2z, _rot_np((0, 1, phi), 2 * math.pi / 5)],
    }[name]
    elems = [np.eye(3)]
    frontier = [np.eye(3)]
    while frontier:
        new = []
        for a in frontier:
            for g in gens:
                b = g @ a
                if not any(np.abs(b - e).max() < 1e-9 for e in elems):
                    elems.append(b)
                    new.append(b)
        frontier = new
    out = np.stack(elems)
    # Re-orthonormalise (closure products accumulate ~1e-16 drift).
    u, _, vt = np.linalg.svd(out)
    out = u @ vt
    # Snap values that are exactly 0/±1 in theory, so the identity and sign flips are exact.
    for v in (0.0, 1.0, -1.0, 0.5, -0.5):
        out[np.abs(out - v) < 1e-12] = v
    return out


def rotation_group(
    name: str = "I",
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """The elements of a finite rotation group, identity first.

    Args:
        name: ``"T"`` (tetrahedral, 12), ``"O"`` (octahedral, 24), ``"I"``
            (icosahedral, 60) or ``"C1"`` (identity only). T is a subgroup of O and of I
            in the same orientation.
    Returns:
        ``(G, 3, 3)``.

    >>> rotation_group("I").shape
    torch.Size([60, 3, 3])
    """
    if name not in GROUP_ORDERS:
        raise InputError(f"unknown rotation group {name!r}; expected one of {list(GROUP_ORDERS)}")
    return torch.from_numpy(_group_np(name).copy()).to(dtype=dtype, device=device)
