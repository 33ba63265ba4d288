"""Feature propagation from encoder points to arbitrary query points (the feature
propagation layers of SOCS, Wan et al. 2023, made equivariant as the paper's
architecture section asks: "all the 1D scalar neurons in the feature propagation
layers are represented as 3D vectors").

At each encoder level the features of a query's ``k`` nearest encoder points are
averaged with inverse-distance weights; the levels are concatenated with the query's
relative position (as vector channels: its position relative to the cloud centre and
its offset from the interpolated level-0 position), and a VN-MLP mixes them. The
weights depend on distances only and the positions enter as vectors, so the output
rotates with the input (:class:`VNFeaturePropagation`). :class:`FeaturePropagation`
is the scalar counterpart for the non-equivariant 3D-GCN backbone.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import nn

from pipspose.errors import InputError
from pipspose.nn.pointops import gather_features, gather_points, knn
from pipspose.nn.vn import VNLinearLeakyReLU

__all__ = [
    "FeaturePropagation",
    "Interpolation",
    "PropagationOutput",
    "VNFeaturePropagation",
    "interpolate",
    "interpolation_weights",
]

#: Added to the distance before inverting it, in the units of the points (the field
#: feeds clouds normalised to unit RMS radius), so a query on an encoder point is finite.
DIST_EPS = 1e-8


class Interpolation(NamedTuple):
    """Which encoder points a query averages, and with what weights."""

    index: torch.Tensor  # type: ignore[assignment]  # a NamedTuple field shadowing tuple.index
    """``(B, Q, k)`` long, nearest first."""
    weight: torch.Tensor
    """``(B, Q, k)``, non-negative, summing to 1 over ``k``."""


class PropagationOutput(NamedTuple):
    """Result of the propagation modules."""

    features: torch.Tensor
    """``(B, C, 3, Q)`` (vector) or ``(B, C, Q)`` (scalar) query features."""
    level0: Interpolation
    """The level-0 (input cloud) interpolation, reusable for per-point side features
    such as RGB."""


def interpolation_weights(query: torch.Tensor, points: torch.Tensor, k: int) -> Interpolation:
    """Inverse-distance weights of the ``k`` nearest points of every query.

    Args:
        query: ``(B, Q, 3)``.
        points: ``(B, N, 3)``, ``N >= k``.
        k: neighbours per query.
    Returns:
        :class:`Interpolation` with ``(B, Q, k)`` index and weight.

    >>> p = torch.tensor([[[0.0, 0, 0], [3.0, 0, 0]]])
    >>> interpolation_weights(torch.tensor([[[1.0, 0, 0]]]), p, 2).weight
    tensor([[[0.6667, 0.3333]]])
    """
    index = knn(points, k, query=query)
    d2 = ((gather_points(points, index) - query[:, :, None, :]) ** 2).sum(-1)
    # sqrt(d2 + eps^2), not sqrt(d2): finite gradient for a query on an encoder point.
    inv = 1.0 / ((d2 + DIST_EPS**2).sqrt() + DIST_EPS)
    return Interpolation(index, inv / inv.sum(-1, keepdim=True))


def interpolate(features: torch.Tensor, interp: Interpolation) -> torch.Tensor:
    """Weighted average of per-point features at the queries.

    Args:
        features: ``(B, *F, N)``, e.g. ``(B, C, 3, N)`` or ``(B, C, N)``.
        interp: from :func:`interpolation_weights`.
    Returns:
        ``(B, *F, Q)``.

    >>> f = torch.tensor([[[0.0, 3.0]]])
    >>> i = Interpolation(torch.tensor([[[0, 1]]]), torch.tensor([[[0.5, 0.5]]]))
    >>> interpolate(f, i)
    tensor([[[1.5000]]])
    """
    gathered = gather_features(features, interp.index)  # (B, *F, Q, k)
    w = interp.weight.reshape(
        interp.weight.shape[0], *([1] * (features.dim() - 2)), *interp.weight.shape[1:]
    )
    return (gathered * w).sum(-1)


def _check_levels(
    query: torch.Tensor,
    level_points: Sequence[torch.Tensor],
    level_features: Sequence[torch.Tensor],
    channels: tuple[int, ...],
    vector: bool,
) -> None:
    if query.dim() != 3 or query.shape[-1] != 3:
        raise InputError(f"query must have shape (B, Q, 3), got {tuple(query.shape)}")
    if len(level_points) != len(channels) or len(level_features) != len(channels):
        raise InputError(
            f"expected {len(channels)} encoder levels, got {len(level_points)} point sets "
            f"and {len(level_features)} feature sets"
        )
    B = query.shape[0]
    want = "(B, C, 3, N)" if vector else "(B, C, N)"
    for i, (p, f, c) in enumerate(zip(level_points, level_features, channels)):
        ok = f.dim() == (4 if vector else 3) and (not vector or f.shape[2] == 3)
        if not ok or f.shape[0] != B or f.shape[1] != c or f.shape[-1] != p.shape[1]:
            raise InputError(
                f"level {i} features must be {want} with B={B}, C={c}, N={p.shape[1]}, "
                f"got {tuple(f.shape)}"
            )


class VNFeaturePropagation(nn.Module):
    """Equivariant propagation of multi-level VN features to query points.

    Args:
        level_channels: channels of each encoder level.
        hidden: widths of the VN-MLP (the last is the output width).
        k: neighbours per query and level.
    """

    def __init__(
        self,
        level_channels: Sequence[int],
        hidden: Sequence[int],
        k: int = 3,
        batch_norm: bool = True,
    ) -> None:
        super().__init__()
        self.level_channels = tuple(int(c) for c in level_channels)
        self.k = k
        # + the deepest level's global mean (every query sees the whole object: the
        # canonical coordinate R^T (q - t) / s needs the object's frame, which local
        # features alone do not carry) + the two position vectors.
        widths = [sum(self.level_channels) + self.level_channels[-1] + 2, *hidden]
        self.mlp = nn.Sequential(
            *[
                VNLinearLeakyReLU(a, b, batch_norm=batch_norm)
                for a, b in zip(widths[:-1], widths[1:])
            ]
        )
        self.out_channels = int(widths[-1])

    def forward(
        self,
        query: torch.Tensor,
        level_points: Sequence[torch.Tensor],
        level_features: Sequence[torch.Tensor],
    ) -> PropagationOutput:
        """Features at the queries.

        Args:
            query: ``(B, Q, 3)``, in the frame of the points (centred at the cloud).
            level_points: per level ``(B, N_l, 3)``.
            level_features: per level ``(B, C_l, 3, N_l)``.
        Returns:
            :class:`PropagationOutput` with features ``(B, C, 3, Q)``.

        >>> fp = VNFeaturePropagation([4, 8], hidden=[16], k=2)
        >>> pts = [torch.randn(2, 10, 3), torch.randn(2, 5, 3)]
        >>> feats = [torch.randn(2, 4, 3, 10), torch.randn(2, 8, 3, 5)]
        >>> fp(torch.randn(2, 7, 3), pts, feats).features.shape
        torch.Size([2, 16, 3, 7])
        """
        _check_levels(query, level_points, level_features, self.level_channels, vector=True)
        interps = [interpolation_weights(query, p, self.k) for p in level_points]
        parts = [interpolate(f, i) for f, i in zip(level_features, interps)]
        local = query - interpolate(level_points[0].transpose(1, 2), interps[0]).transpose(1, 2)
        positions = torch.stack([query, local], dim=1).transpose(2, 3)  # (B, 2, 3, Q)
        # VN mean pool over the deepest level: equivariant, the same for every query.
        glob = level_features[-1].mean(-1, keepdim=True).expand(-1, -1, -1, query.shape[1])
        x = torch.cat([*parts, glob, positions], dim=1)
        return PropagationOutput(self.mlp(x), interps[0])


class FeaturePropagation(nn.Module):
    """Scalar propagation (for the non-equivariant backbone): the same interpolation,
    the relative positions as six scalar channels, and a shared MLP with batch norm.

    Args:
        level_channels: channels of each encoder level.
        hidden: MLP widths (the last is the output width).
        k: neighbours per query and level.
    """

    def __init__(self, level_channels: Sequence[int], hidden: Sequence[int], k: int = 3) -> None:
        super().__init__()
        self.level_channels = tuple(int(c) for c in level_channels)
        self.k = k
        widths = [sum(self.level_channels) + self.level_channels[-1] + 6, *hidden]
        layers: list[nn.Module] = []
        for a, b in zip(widths[:-1], widths[1:]):
            layers += [nn.Conv1d(a, b, 1), nn.BatchNorm1d(b), nn.ReLU()]
        self.mlp = nn.Sequential(*layers)
        self.out_channels = int(widths[-1])

    def forward(
        self,
        query: torch.Tensor,
        level_points: Sequence[torch.Tensor],
        level_features: Sequence[torch.Tensor],
    ) -> PropagationOutput:
        """Features at the queries.

        Args:
            query: ``(B, Q, 3)``.
            level_points: per level ``(B, N_l, 3)``.
            level_features: per level ``(B, C_l, N_l)``.
        Returns:
            :class:`PropagationOutput` with features ``(B, C, Q)``.

        >>> fp = FeaturePropagation([4], hidden=[16], k=2)
        >>> out = fp(torch.randn(2, 7, 3), [torch.randn(2, 10, 3)], [torch.randn(2, 4, 10)])
        >>> out.features.shape
        torch.Size([2, 16, 7])
        """
        _check_levels(query, level_points, level_features, self.level_channels, vector=False)
        interps = [interpolation_weights(query, p, self.k) for p in level_points]
        parts = [interpolate(f, i) for f, i in zip(level_features, interps)]
        local = query - interpolate(level_points[0].transpose(1, 2), interps[0]).transpose(1, 2)
        glob = level_features[-1].max(-1, keepdim=True).values.expand(-1, -1, query.shape[1])
        x = torch.cat([*parts, glob, query.transpose(1, 2), local.transpose(1, 2)], dim=1)
        return PropagationOutput(self.mlp(x), interps[0])
