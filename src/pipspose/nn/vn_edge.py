"""A vector-neuron edge-convolution encoder (VN-DGCNN style, Deng et al. 2021): the
``vn`` backbone of the implicit field.

Exactly SO(3)-equivariant for *every* rotation (no loop over a finite group): every
layer is a VN linear map, a VN leaky-ReLU or a mean, and the kNN sets of a rotated
cloud are the same sets. One edge convolution, for point ``n`` and its neighbours
``m in N(n)``::

    e_nm = W_a (f_m - f_n) + W_b f_n [+ W_c (p_m x p_n)]   (first layer only: p x p)
    y_n  = mean_m  LReLU_{U e_nm}(e_nm)

Both linear maps are applied per *point* before the gather, ``W_a f_m + (W_b - W_a)
f_n``, so an edge costs a gather and an add, not a matmul (the same holds for the
direction ``U e``): per point a small multiple of a plain point network's cost.

Shapes: points ``(B, N, 3)``, features ``(B, C, 3, N)``, neighbours ``(B, N, K)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import nn

from pipspose.errors import InputError
from pipspose.nn.pointops import gather_features, knn
from pipspose.nn.vn import VNLinearLeakyReLU, _init_linear, vn_leaky_relu, vn_linear

__all__ = ["VNEdgeConv", "VNEdgeEncoder", "VNEdgeLevels"]


class VNEdgeConv(nn.Module):
    """One VN edge convolution ``(B, C, 3, N) -> (B, C', 3, N)``.

    Args:
        c_in: input vector channels ``C``.
        c_out: output vector channels ``C'``.
        cross: add the edge term ``W_c (p_m x p_n)`` (first layer: the only term that
            tells a shape from its mirror image).
        negative_slope: of the VN leaky-ReLU.
    """

    def __init__(
        self, c_in: int, c_out: int, cross: bool = False, negative_slope: float = 0.2
    ) -> None:
        super().__init__()
        if c_in < 1 or c_out < 1:
            raise InputError(f"VNEdgeConv needs c_in, c_out >= 1, got {c_in}, {c_out}")
        self.slope = negative_slope
        # rows [0, c_out): features, rows [c_out, 2 c_out): leaky-ReLU directions
        self.w_nbr = _init_linear(2 * c_out, c_in)
        self.w_ctr = _init_linear(2 * c_out, c_in)
        self.w_cross = _init_linear(2 * c_out, 1) if cross else None
        self.c_out = c_out

    def forward(
        self, f: torch.Tensor, nbr: torch.Tensor, points: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Args:
            f: ``(B, C, 3, N)``.
            nbr: ``(B, N, K)`` neighbour indices.
            points: ``(B, N, 3)``, needed with ``cross``.
        Returns:
            ``(B, C', 3, N)``.

        >>> conv = VNEdgeConv(1, 4, cross=True)
        >>> p = torch.randn(2, 20, 3)
        >>> conv(p.transpose(1, 2)[:, None], knn(p, 5), p).shape
        torch.Size([2, 4, 3, 20])
        """
        c = self.c_out
        w_nbr, w_ctr = self.w_nbr, self.w_ctr - self.w_nbr
        cr = None
        if self.w_cross is not None:
            if points is None:
                raise InputError("VNEdgeConv(cross=True) needs the points")
            pm = points[torch.arange(points.shape[0])[:, None, None], nbr]  # (B, N, K, 3)
            cr = torch.linalg.cross(pm, points[:, :, None, :].expand_as(pm), dim=-1)
            cr = cr.permute(0, 3, 1, 2)[:, None]  # (B, 1, 3, N, K)

        def edge(rows: slice) -> torch.Tensor:  # (B, C', 3, N, K)
            # W_a f_m + (W_b - W_a) f_n: linear maps per point, then gather and add
            e = gather_features(vn_linear(f, w_nbr[rows]), nbr)
            e = e + vn_linear(f, w_ctr[rows])[..., None]
            if cr is not None:
                assert self.w_cross is not None
                e = e + self.w_cross[rows, 0][None, :, None, None, None] * cr
            return e

        x, d = edge(slice(0, c)), edge(slice(c, 2 * c))
        return vn_leaky_relu(x, d, self.slope).mean(-1)


class VNEdgeLevels(NamedTuple):
    """Per-point and global features of :class:`VNEdgeEncoder`."""

    point_features: torch.Tensor
    """``(B, C_p, 3, N)``."""
    global_features: torch.Tensor
    """``(B, C_p, 3)`` the mean over the points."""


class VNEdgeEncoder(nn.Module):
    """Edge convolutions on one static spatial kNN graph, their outputs concatenated and
    mixed per point, and a mean-pooled global feature; with ``global_context`` the
    global feature is concatenated to every point's and mixed once more.

    Args:
        channels: output channels of each edge convolution (the first takes the
            centred point itself as its one input channel).
        out_channels: ``C_p`` of the mixed per-point (and global) feature.
        neighbors: ``K``.
        global_context: add the global-concatenation layer.
    """

    def __init__(
        self,
        channels: Sequence[int],
        out_channels: int,
        neighbors: int,
        global_context: bool = False,
    ) -> None:
        super().__init__()
        if not channels:
            raise InputError("VNEdgeEncoder needs at least one edge convolution")
        ins = [1, *channels[:-1]]
        self.convs = nn.ModuleList(
            [VNEdgeConv(a, b, cross=(i == 0)) for i, (a, b) in enumerate(zip(ins, channels))]
        )
        self.mix = VNLinearLeakyReLU(sum(channels), out_channels, batch_norm=False)
        # [f_n, mean_m f_m] -> f_n: the DGCNN segmentation head's global concatenation,
        # in vector neurons (a mean of equivariant vectors is equivariant)
        self.context = (
            VNLinearLeakyReLU(2 * out_channels, out_channels, batch_norm=False)
            if global_context
            else None
        )
        self.k = neighbors
        self.out_channels = out_channels

    def forward(self, points: torch.Tensor) -> VNEdgeLevels:
        """``points (B, N, 3)`` (centred, normalised) -> :class:`VNEdgeLevels`.

        >>> enc = VNEdgeEncoder((8, 8), 16, 6)
        >>> out = enc(torch.randn(2, 30, 3))
        >>> out.point_features.shape, out.global_features.shape
        (torch.Size([2, 16, 3, 30]), torch.Size([2, 16, 3]))
        """
        nbr = knn(points, self.k)
        f = points.transpose(1, 2)[:, None]  # (B, 1, 3, N)
        outs = []
        for i, conv in enumerate(self.convs):
            f = conv(f, nbr, points if i == 0 else None)
            outs.append(f)
        pf = self.mix(torch.cat(outs, dim=1))
        if self.context is not None:
            g = pf.mean(-1, keepdim=True).expand_as(pf)
            pf = self.context(torch.cat([pf, g], dim=1))
        return VNEdgeLevels(pf, pf.mean(-1))
