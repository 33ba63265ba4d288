"""The ``h^3`` voxel grid of the PIPS estimation network (paper Sec. "PIPS-C
estimation"): voxel centres, point-to-voxel indices, scattering of point features into
the grid, and the small 3D U-Net decoder (ConvONet-style).

Grid convention (used by the pseudo ground truth, PIPS-C and PIPS-S alike): a grid has
a centre ``c`` (camera frame, metres) and a side ``L``; voxel ``(i, j, k)`` covers
``c - L/2 + L/h * ([i, j, k] + [0, 1))`` with ``i`` along x, ``j`` along y, ``k`` along
z, and its flat index is ``v = (i * h + j) * h + k``. A dense grid tensor is
``(B, C, h, h, h)`` indexed ``[b, :, i, j, k]``, so ``grid.flatten(2)`` is ``(B, C, V)``
in the same order as :func:`voxel_centres`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import nn

from pipspose.errors import InputError

__all__ = [
    "UNet3D",
    "VoxelIndex",
    "check_grid",
    "point_to_voxel",
    "scatter_to_grid",
    "voxel_centres",
]


class VoxelIndex(NamedTuple):
    """Result of :func:`point_to_voxel`."""

    index: torch.Tensor  # type: ignore[assignment]  # a NamedTuple field shadowing tuple.index
    """``(B, N)`` long flat voxel index in ``[0, h^3)`` (clamped for outside points)."""
    inside: torch.Tensor
    """``(B, N)`` bool, the point lies inside the grid."""


def check_grid(centre: torch.Tensor, side: torch.Tensor, h: int) -> None:
    """Raise :class:`InputError` unless ``centre`` is ``(B, 3)``, ``side`` is ``(B,)``
    positive and finite, and ``h >= 1``."""
    if int(h) < 1:
        raise InputError(f"grid resolution h must be >= 1, got {h}")
    if centre.dim() != 2 or centre.shape[-1] != 3:
        raise InputError(f"grid centre must have shape (B, 3), got {tuple(centre.shape)}")
    if side.shape != centre.shape[:1]:
        raise InputError(
            f"grid side must have shape (B,) = ({centre.shape[0]},), got {tuple(side.shape)}"
        )
    if not torch.isfinite(centre).all():
        raise InputError("grid centre contains NaN or infinite values")
    if not (torch.isfinite(side).all() and (side > 0).all()):
        raise InputError(f"grid side must be finite and > 0, got {side.tolist()}")


def voxel_centres(centre: torch.Tensor, side: torch.Tensor, h: int) -> torch.Tensor:
    """Centres of the ``h^3`` voxels of each grid, in flat-index order.

    Args:
        centre: ``(B, 3)`` grid centres.
        side: ``(B,)`` side lengths.
        h: voxels per side.
    Returns:
        ``(B, V, 3)`` with ``V = h^3``.

    >>> c = voxel_centres(torch.zeros(1, 3), torch.tensor([2.0]), 2)
    >>> c[0, 0].tolist(), c[0, 1].tolist(), c[0, 7].tolist()
    ([-0.5, -0.5, -0.5], [-0.5, -0.5, 0.5], [0.5, 0.5, 0.5])
    """
    check_grid(centre, side, h)
    ticks = (torch.arange(h, dtype=centre.dtype, device=centre.device) + 0.5) / h - 0.5
    ii, jj, kk = torch.meshgrid(ticks, ticks, ticks, indexing="ij")
    unit = torch.stack([ii, jj, kk], dim=-1).reshape(-1, 3)  # (V, 3) in [-1/2, 1/2]
    return centre[:, None, :] + side[:, None, None] * unit[None]


def point_to_voxel(
    points: torch.Tensor, centre: torch.Tensor, side: torch.Tensor, h: int
) -> VoxelIndex:
    """Flat index of the voxel that holds each point.

    A point exactly on the upper boundary belongs to the last voxel (closed grid), so
    every voxel centre maps to its own voxel.

    Args:
        points: ``(B, N, 3)``.
        centre: ``(B, 3)``.
        side: ``(B,)``.
        h: voxels per side.
    Returns:
        :class:`VoxelIndex` ``(B, N)`` long and ``(B, N)`` bool.

    >>> vi = point_to_voxel(torch.tensor([[[0.4, -0.4, 0.1], [2.0, 0, 0]]]),
    ...                     torch.zeros(1, 3), torch.tensor([2.0]), 2)
    >>> vi.index.tolist(), vi.inside.tolist()
    ([[5, 7]], [[True, False]])
    """
    check_grid(centre, side, h)
    if points.dim() != 3 or points.shape[-1] != 3 or points.shape[0] != centre.shape[0]:
        raise InputError(
            f"points must have shape (B={centre.shape[0]}, N, 3), got {tuple(points.shape)}"
        )
    u = (points - centre[:, None, :]) / side[:, None, None] + 0.5  # [0, 1] inside
    inside = ((u >= 0) & (u <= 1)).all(-1)
    ijk = (u * h).floor().long().clamp(0, h - 1)
    index = (ijk[..., 0] * h + ijk[..., 1]) * h + ijk[..., 2]
    return VoxelIndex(index, inside)


def scatter_to_grid(
    features: torch.Tensor,
    index: torch.Tensor,
    h: int,
    valid: torch.Tensor | None = None,
    reduce: str = "mean",
) -> torch.Tensor:
    """Pool per-point features into their voxels; empty voxels get zeros.

    Args:
        features: ``(B, C, N)``.
        index: ``(B, N)`` long flat voxel index (from :func:`point_to_voxel`).
        h: voxels per side.
        valid: ``(B, N)`` bool, points to use (e.g. ``VoxelIndex.inside``); ``None``: all.
        reduce: ``"mean"`` or ``"max"``.
    Returns:
        ``(B, C, h, h, h)``.

    >>> f = torch.tensor([[[1.0, 3.0, 5.0]]])
    >>> g = scatter_to_grid(f, torch.tensor([[0, 0, 7]]), 2)
    >>> g.flatten(2).tolist()
    [[[2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0]]]
    """
    if reduce not in ("mean", "max"):
        raise InputError(f"reduce must be 'mean' or 'max', got {reduce!r}")
    if features.dim() != 3 or index.shape != (features.shape[0], features.shape[2]):
        raise InputError(
            f"features (B, C, N) and index (B, N) expected, got {tuple(features.shape)} and "
            f"{tuple(index.shape)}"
        )
    B, C, N = features.shape
    V = h**3
    if valid is None:
        valid = torch.ones(B, N, dtype=torch.bool, device=features.device)
    if valid.shape != (B, N):
        raise InputError(f"valid must have shape (B, N) = {(B, N)}, got {tuple(valid.shape)}")
    # Invalid points go to an extra trash voxel that is dropped afterwards.
    idx = torch.where(valid, index, torch.full_like(index, V))
    idx_c = idx[:, None, :].expand(B, C, N)
    if reduce == "mean":
        total = features.new_zeros(B, C, V + 1).scatter_add(2, idx_c, features)
        count = features.new_zeros(B, 1, V + 1).scatter_add(
            2, idx[:, None, :], features.new_ones(B, 1, N)
        )
        out = total / count.clamp_min(1.0)
    else:
        init = features.new_full((B, C, V + 1), float("-inf"))
        out = init.scatter_reduce(2, idx_c, features, reduce="amax", include_self=True)
        out = torch.where(torch.isinf(out), torch.zeros_like(out), out)
    return out[..., :V].reshape(B, C, h, h, h)


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv3d(c_in, c_out, 3, padding=1), nn.BatchNorm3d(c_out), nn.ReLU(inplace=True)
    )


class UNet3D(nn.Module):
    """A small 3D U-Net (as in ConvONet's volume decoder): one conv block per level,
    max-pool by 2 between levels, trilinear upsampling and skip concatenation on the way
    up. With ``L`` levels the grid side must be divisible by ``2^(L-1)``.

    Args:
        c_in: input channels.
        channels: widths of the levels, finest first (``L = len(channels)``).
    The output has ``channels[0]`` channels at the input resolution.
    """

    def __init__(self, c_in: int, channels: Sequence[int]) -> None:
        super().__init__()
        if not channels or any(int(c) < 1 for c in channels):
            raise InputError(f"UNet3D channels must be non-empty positive ints, got {channels}")
        ch = [int(c) for c in channels]
        self.levels = len(ch)
        self.down = nn.ModuleList(
            [_block(c_in if i == 0 else ch[i - 1], ch[i]) for i in range(len(ch))]
        )
        self.up = nn.ModuleList([_block(ch[i + 1] + ch[i], ch[i]) for i in range(len(ch) - 1)])
        self.out_channels = ch[0]

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        """``(B, C_in, h, h, h) -> (B, channels[0], h, h, h)``.

        >>> UNet3D(4, (8, 16))(torch.randn(2, 4, 8, 8, 8)).shape
        torch.Size([2, 8, 8, 8, 8])
        """
        h = grid.shape[-1]
        if grid.dim() != 5 or h % (2 ** (self.levels - 1)) != 0:
            raise InputError(
                f"grid must be (B, C, h, h, h) with h divisible by {2 ** (self.levels - 1)}, "
                f"got {tuple(grid.shape)}"
            )
        skips: list[torch.Tensor] = []
        x = grid
        for i, block in enumerate(self.down):
            if i > 0:
                x = nn.functional.max_pool3d(x, 2)
            x = block(x)
            skips.append(x)
        for i in reversed(range(self.levels - 1)):
            x = nn.functional.interpolate(x, scale_factor=2, mode="trilinear", align_corners=False)
            x = self.up[i](torch.cat([x, skips[i]], dim=1))
        return x
