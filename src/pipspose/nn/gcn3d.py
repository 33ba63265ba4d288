"""The plain (non-equivariant) 3D graph convolution network of Lin et al. 2020
("Convolution in the Cloud", 3D-GCN): the ablation backbone of the implicit field and
the encoder of PIPS-C.

A kernel has ``U`` learned support directions ``k_u`` and, in a graph conv, a centre
weight ``w_0`` and one weight ``w_u`` per support. For a point ``n`` with neighbours
``m`` (kNN, self excluded) and unit directions ``d_mn = (p_m - p_n) / |p_m - p_n|``:

* surface conv: ``s(n) = sum_u max_m relu(<d_mn, k_u / |k_u|>)``,
* graph conv:   ``f'(n) = <f(n), w_0> + sum_u max_m relu(<d_mn, k_u / |k_u|>) <f(m), w_u>``,
* pooling: farthest point sampling (deterministic) and a max over each kept point's
  ``K`` nearest points of the finer level.

Only unit directions enter, so every layer is invariant to translation and scale of
the cloud, but not to rotation (the support directions are fixed in the input frame):
the ablation trains it with rotation augmentation.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from pipspose.errors import InputError
from pipspose.nn.pointops import farthest_point_sampling, gather_features, gather_points, knn

__all__ = [
    "GCN3DEncoder",
    "GCN3DGraphConv",
    "GCN3DOutput",
    "GCN3DSurfaceConv",
    "PoolOutput",
    "gcn3d_graph_conv",
    "gcn3d_max_pool",
    "gcn3d_surface_conv",
    "neighbor_directions",
]

#: Guards the normalisation of a zero neighbour offset (duplicate points).
EPS = 1e-12


class PoolOutput(NamedTuple):
    """Result of :func:`gcn3d_max_pool`."""

    points: torch.Tensor
    """``(B, M, 3)`` the kept points."""
    features: torch.Tensor
    """``(B, C, M)`` their pooled features."""
    index: torch.Tensor  # type: ignore[assignment]  # a NamedTuple field shadowing tuple.index
    """``(B, M)`` long, indices of the kept points in the finer level."""


class GCN3DOutput(NamedTuple):
    """Multi-scale output of :class:`GCN3DEncoder`: three levels, finest first."""

    points: tuple[torch.Tensor, ...]
    """Level points ``(B, N_l, 3)``; level 0 is the input cloud."""
    features: tuple[torch.Tensor, ...]
    """Level features ``(B, C_l, N_l)``."""


def neighbor_directions(points: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
    """Unit directions from every point to each of its neighbours.

    Args:
        points: ``(B, N, 3)``.
        neighbors: ``(B, N, K)`` long.
    Returns:
        ``(B, N, K, 3)``; a zero offset (duplicate point) gives the zero vector.

    >>> p = torch.tensor([[[0.0, 0, 0], [2.0, 0, 0]]])
    >>> neighbor_directions(p, torch.tensor([[[1], [0]]])).flatten().tolist()
    [1.0, 0.0, 0.0, -1.0, 0.0, 0.0]
    """
    offset = gather_points(points, neighbors) - points[:, :, None, :]
    return offset / offset.norm(dim=-1, keepdim=True).clamp_min(EPS)


def _support_theta(directions: torch.Tensor, support: torch.Tensor) -> torch.Tensor:
    # relu(cos) between each neighbour direction and each (normalised) support direction.
    unit = support / support.norm(dim=0, keepdim=True).clamp_min(EPS)
    return torch.relu(directions @ unit)


def gcn3d_surface_conv(
    points: torch.Tensor, neighbors: torch.Tensor, support: torch.Tensor, num_support: int
) -> torch.Tensor:
    """3D-GCN surface convolution (no input features).

    Args:
        points: ``(B, N, 3)``.
        neighbors: ``(B, N, K)`` long, kNN indices (self excluded).
        support: ``(3, U * C)``, support directions (any length), support-major.
        num_support: ``U``.
    Returns:
        ``(B, C, N)``, each entry in ``[0, U]``.

    >>> p = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]]])
    >>> gcn3d_surface_conv(p, torch.tensor([[[1], [0]]]), torch.tensor([[1.0], [0], [0]]), 1)
    tensor([[[1., 0.]]])
    """
    B, N, _ = points.shape
    theta = _support_theta(neighbor_directions(points, neighbors), support)  # (B, N, K, U*C)
    per_support = theta.max(dim=2).values.reshape(B, N, num_support, -1)
    return per_support.sum(dim=2).transpose(1, 2)


def gcn3d_graph_conv(
    points: torch.Tensor,
    features: torch.Tensor,
    neighbors: torch.Tensor,
    support: torch.Tensor,
    weight: torch.Tensor,
    bias: torch.Tensor,
    num_support: int,
) -> torch.Tensor:
    """3D-GCN graph convolution.

    Args:
        points: ``(B, N, 3)``.
        features: ``(B, C, N)``.
        neighbors: ``(B, N, K)`` long.
        support: ``(3, U * C')`` support directions.
        weight: ``(C, (U + 1) * C')``: centre weight first, then the supports.
        bias: ``((U + 1) * C',)``.
        num_support: ``U``.
    Returns:
        ``(B, C', N)``.

    >>> p = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]]])
    >>> f = torch.tensor([[[1.0, 2.0]]])
    >>> w = torch.tensor([[0.5, 1.0]])
    >>> s = torch.tensor([[1.0], [0], [0]])
    >>> gcn3d_graph_conv(p, f, torch.tensor([[[1], [0]]]), s, w, torch.zeros(2), 1)
    tensor([[[2.5000, 1.0000]]])
    """
    B, N, _ = points.shape
    theta = _support_theta(neighbor_directions(points, neighbors), support)  # (B, N, K, U*C')
    mixed = features.transpose(1, 2) @ weight + bias  # (B, N, (U+1) C')
    c_out = weight.shape[1] // (num_support + 1)
    centre, per_point = mixed[..., :c_out], mixed[..., c_out:]
    # The feature term depends on m only: mix once per point, then gather (K x fewer FLOPs).
    neighbor_feats = gather_points(per_point, neighbors)  # (B, N, K, U*C')
    act = (theta * neighbor_feats).max(dim=2).values.reshape(B, N, num_support, c_out)
    return (centre + act.sum(dim=2)).transpose(1, 2)


def gcn3d_max_pool(points: torch.Tensor, features: torch.Tensor, m: int, k: int) -> PoolOutput:
    """Downsample by farthest point sampling and max-pool each kept point's ``k``
    nearest points (itself included).

    Args:
        points: ``(B, N, 3)``.
        features: ``(B, C, N)``.
        m: points kept, ``M``.
        k: pooling neighbourhood.
    Returns:
        :class:`PoolOutput` with ``(B, M, 3)``, ``(B, C, M)``, ``(B, M)``.

    >>> p = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [3.0, 0, 0]]])
    >>> gcn3d_max_pool(p, torch.tensor([[[5.0, 0.0, 1.0]]]), 2, 2).features
    tensor([[[1., 5.]]])
    """
    idx = farthest_point_sampling(points, m)
    kept = gather_points(points, idx)
    nbr = knn(points, k, query=kept)  # (B, M, k), the kept point itself is nearest
    pooled = gather_features(features, nbr).max(dim=-1).values
    return PoolOutput(kept, pooled, idx)


def _uniform(shape: tuple[int, ...], fan: int) -> nn.Parameter:
    bound = 1.0 / math.sqrt(fan)
    return nn.Parameter(torch.empty(shape).uniform_(-bound, bound))


class GCN3DSurfaceConv(nn.Module):
    """Surface convolution with ``C`` kernels of ``U`` supports:
    ``points (B, N, 3), neighbors (B, N, K) -> (B, C, N)``."""

    def __init__(self, c_out: int, num_support: int) -> None:
        super().__init__()
        self.num_support = num_support
        self.support = _uniform((3, num_support * c_out), num_support * c_out)

    def forward(self, points: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
        """``(B, N, 3), (B, N, K) -> (B, C, N)``.

        >>> p = torch.randn(2, 16, 3)
        >>> GCN3DSurfaceConv(8, 3)(p, knn(p, 4)).shape
        torch.Size([2, 8, 16])
        """
        return gcn3d_surface_conv(points, neighbors, self.support, self.num_support)


class GCN3DGraphConv(nn.Module):
    """Graph convolution ``points (B, N, 3), features (B, C, N), neighbors (B, N, K)
    -> (B, C', N)``."""

    def __init__(self, c_in: int, c_out: int, num_support: int) -> None:
        super().__init__()
        self.num_support = num_support
        fan = c_out * (num_support + 1)
        self.support = _uniform((3, num_support * c_out), num_support * c_out)
        self.weight = _uniform((c_in, fan), fan)
        self.bias = _uniform((fan,), fan)

    def forward(
        self, points: torch.Tensor, features: torch.Tensor, neighbors: torch.Tensor
    ) -> torch.Tensor:
        """``(B, N, 3), (B, C, N), (B, N, K) -> (B, C', N)``.

        >>> p = torch.randn(2, 16, 3)
        >>> GCN3DGraphConv(4, 8, 3)(p, torch.randn(2, 4, 16), knn(p, 4)).shape
        torch.Size([2, 8, 16])
        """
        if features.dim() != 3 or features.shape[1] != self.weight.shape[0]:
            raise InputError(
                f"features must be (B, {self.weight.shape[0]}, N), got {tuple(features.shape)}"
            )
        return gcn3d_graph_conv(
            points, features, neighbors, self.support, self.weight, self.bias, self.num_support
        )


class GCN3DEncoder(nn.Module):
    """Five 3D-GCN conv layers and two poolings (3D-GCN's segmentation encoder):
    surface conv and graph conv at ``N``, pool to ``ceil(N / r)``, two graph convs,
    pool to ``ceil(N / r^2)``, one graph conv; batch norm + ReLU after every conv.

    Args:
        channels: five output widths.
        num_support: ``U``.
        neighbors: ``K`` for every conv and pooling.
        pool_ratio: ``r``.
        in_features: channels of optional per-point input features (e.g. RGB), joined
            to the surface conv's output; 0 for none.
    """

    def __init__(
        self,
        channels: tuple[int, ...],
        num_support: int,
        neighbors: int,
        pool_ratio: int,
        in_features: int = 0,
    ) -> None:
        super().__init__()
        if len(channels) != 5:
            raise InputError(f"channels must hold 5 widths, got {channels}")
        c0, c1, c2, c3, c4 = (int(c) for c in channels)
        self.neighbors = neighbors
        self.pool_ratio = pool_ratio
        self.in_features = in_features
        self.surface = GCN3DSurfaceConv(c0, num_support)
        self.convs = nn.ModuleList(
            [
                GCN3DGraphConv(c0 + in_features, c1, num_support),
                GCN3DGraphConv(c1, c2, num_support),
                GCN3DGraphConv(c2, c3, num_support),
                GCN3DGraphConv(c3, c4, num_support),
            ]
        )
        self.norms = nn.ModuleList([nn.BatchNorm1d(c) for c in (c0, c1, c2, c3, c4)])
        self.out_channels = (c1, c3, c4)

    def forward(
        self, points: torch.Tensor, point_features: torch.Tensor | None = None
    ) -> GCN3DOutput:
        """Encode a cloud at three scales.

        Args:
            points: ``(B, N, 3)``, N > K r^2 so every level keeps K + 1 points.
            point_features: ``(B, C_in, N)`` or ``None`` (as configured).
        Returns:
            :class:`GCN3DOutput`: points ``(B, N_l, 3)`` and features ``(B, C_l, N_l)``
            for ``N_l = N, ceil(N / r), ceil(N / r^2)`` and ``C_l = C_1, C_3, C_4``.

        >>> enc = GCN3DEncoder((8, 8, 16, 16, 32), num_support=3, neighbors=4, pool_ratio=2)
        >>> out = enc(torch.randn(2, 64, 3))
        >>> [tuple(f.shape) for f in out.features]
        [(2, 8, 64), (2, 16, 32), (2, 32, 16)]
        """
        if points.dim() != 3 or points.shape[-1] != 3:
            raise InputError(f"points must have shape (B, N, 3), got {tuple(points.shape)}")
        B, N, _ = points.shape
        if (point_features is None) != (self.in_features == 0):
            raise InputError(
                f"point_features must be given with {self.in_features} channels exactly when "
                f"the encoder is built with in_features > 0; got "
                f"{None if point_features is None else tuple(point_features.shape)}"
            )
        if point_features is not None and tuple(point_features.shape) != (B, self.in_features, N):
            raise InputError(
                f"point_features must have shape (B={B}, C={self.in_features}, N={N}), "
                f"got {tuple(point_features.shape)}"
            )
        k, r = self.neighbors, self.pool_ratio
        act = lambda i, x: torch.relu(self.norms[i](x))
        nbr0 = knn(points, k)
        x = act(0, self.surface(points, nbr0))
        if point_features is not None:
            x = torch.cat([x, point_features], dim=1)
        f0 = act(1, self.convs[0](points, x, nbr0))
        pool1 = gcn3d_max_pool(points, f0, -(-N // r), k)
        p1 = pool1.points
        nbr1 = knn(p1, k)
        x = act(2, self.convs[1](p1, pool1.features, nbr1))
        f1 = act(3, self.convs[2](p1, x, nbr1))
        pool2 = gcn3d_max_pool(p1, f1, -(-p1.shape[1] // r), k)
        p2 = pool2.points
        f2 = act(4, self.convs[3](p2, pool2.features, knn(p2, k)))
        return GCN3DOutput((points, p1, p2), (f0, f1, f2))
