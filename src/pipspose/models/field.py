"""The SO(3)-equivariant convolutional implicit network (paper Fig. so3_pipeline):
point cloud + query points -> canonical coordinates and their uncertainty.

Data flow for a cloud ``P`` and queries ``Phi`` (both in the camera frame):

1. Centre at the cloud mean ``c`` and divide by the cloud's RMS radius ``r`` (both
   computed from ``P``; queries use the same ``c`` and ``r``).
2. Encoder, five conv layers and two farthest-point downsamplings, three levels:
   ``so3``: SO(3) surface conv and SO(3) graph conv at N, VN max-pool to N / r, two
   graph convs, pool to N / r^2, one graph conv (paper Eqs. conv, A, sim), VN
   features ``(B, C, 3, N_l)``; ``gcn3d``: the same layout with plain 3D-GCN layers
   and scalar features (the non-equivariant ablation).
3. Feature propagation to the queries (inverse-distance kNN at every level plus the
   query's relative position as vector channels, VN-MLP), then the VN invariant layer.
4. Optional RGB fusion: per-point RGB features interpolated to the queries with the
   level-0 weights and concatenated *after* the invariant layer; they are invariant
   scalars, so they cannot break equivariance.
5. Heads (:mod:`pipspose.models.heads`): canonical coordinates, optional SDF, and the
   anisotropic (Eq. adv2) or scalar (Eq. adv) uncertainty.

Symmetry of the outputs: every head reads invariant features, so rotating ``P`` and
``Phi`` together by ``g`` leaves all outputs unchanged: exactly for ``g`` in the
configured group G (the so3 conv is exact there, the VN layers and the index sets are
exact for any rotation), approximately for other rotations. That is what the target
needs: the canonical coordinate ``x = R^T (q - t) / s`` and its covariance (in the
canonical frame) do not change when the camera moves. Translation: exact (step 1).
Scale: the encoder only sees unit directions and the propagation sees positions in
units of ``r``, so scaling ``P`` and ``Phi`` together leaves the outputs unchanged up to
the propagation's distance epsilon (and so does the target: ``s`` absorbs the scale).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch
from torch import nn

from pipspose.configs.field_presets import FieldConfig
from pipspose.errors import DegenerateInputError, InputError
from pipspose.models.heads import FieldHeads, FieldOutput
from pipspose.nn.gcn3d import GCN3DEncoder
from pipspose.nn.pointops import farthest_point_sampling, gather_features, gather_points, knn
from pipspose.nn.propagation import (
    FeaturePropagation,
    VNFeaturePropagation,
    interpolate,
)
from pipspose.nn.so3_conv import SO3GraphConv, SO3SurfaceConv
from pipspose.nn.vn import VNBatchNorm, VNInvariant, vn_max_pool
from pipspose.nn.vn_edge import VNEdgeEncoder

__all__ = [
    "EncoderLevels",
    "FieldOutput",
    "ImplicitField",
    "NormalizedInput",
    "SO3Encoder",
    "normalize_input",
    "vn_neighborhood_max_pool",
]


class NormalizedInput(NamedTuple):
    """Cloud and queries in the field's working frame, and the map back."""

    points: torch.Tensor
    """``(B, N, 3)`` ``(P - c) / r``."""
    queries: torch.Tensor
    """``(B, Q, 3)`` ``(Phi - c) / r``."""
    center: torch.Tensor
    """``(B, 1, 3)`` the cloud mean ``c``."""
    radius: torch.Tensor
    """``(B, 1, 1)`` the cloud's RMS distance to ``c``."""


class EncoderLevels(NamedTuple):
    """Multi-scale encoder output, finest level first."""

    points: tuple[torch.Tensor, ...]
    """Per level ``(B, N_l, 3)``."""
    features: tuple[torch.Tensor, ...]
    """Per level ``(B, C_l, 3, N_l)`` (so3) or ``(B, C_l, N_l)`` (gcn3d)."""


def normalize_input(
    points: torch.Tensor, queries: torch.Tensor, scale: float = 0.0
) -> NormalizedInput:
    """Centre both sets at the cloud mean and scale them by the cloud's RMS radius (or
    by a fixed ``scale`` in metres when it is > 0).

    Args:
        points: ``(B, N, 3)``.
        queries: ``(B, Q, 3)``.
        scale: 0 (the RMS radius) or a fixed length.
    Returns:
        :class:`NormalizedInput`.

    >>> p = torch.tensor([[[1.0, 0, 0], [3.0, 0, 0]]])
    >>> n = normalize_input(p, torch.tensor([[[4.0, 0, 0]]]))
    >>> n.points.tolist(), n.queries.tolist(), n.radius.item()
    ([[[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]], [[[2.0, 0.0, 0.0]]], 1.0)
    """
    center = points.mean(dim=1, keepdim=True)
    centred = points - center
    if scale > 0:
        radius = torch.full_like(centred[:, :1, :1], float(scale))
        return NormalizedInput(centred / radius, (queries - center) / radius, center, radius)
    radius = centred.square().sum(-1).mean(-1)[:, None, None].sqrt()
    tiny = torch.finfo(points.dtype).eps * (1.0 + center.abs().amax(dim=(1, 2), keepdim=True))
    if bool((radius <= tiny).any()):
        bad = (radius <= tiny).flatten().nonzero().flatten().tolist()
        raise DegenerateInputError(
            f"points: the clouds of batch items {bad} have all points at one location "
            "(zero spread); the field needs a non-degenerate cloud"
        )
    return NormalizedInput(centred / radius, (queries - center) / radius, center, radius)


def vn_neighborhood_max_pool(
    points: torch.Tensor, features: torch.Tensor, m: int, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Farthest-point downsampling with an equivariant max-pool over each kept point's
    ``k`` nearest points (itself included): per channel, the longest vector.

    The length is invariant, so the winner does not change under a rotation (the
    analogue of 3D-GCN's max-pool for the so3 conv's ``v = s R a``, whose length is
    the invariant activation ``|s|``). A learned projection direction, as in Deng et
    al.'s VN max-pool, would only pick indices and so would never get a gradient.

    Args:
        points: ``(B, N, 3)``.
        features: ``(B, C, 3, N)``.
        m: points kept, ``M``.
        k: pooling neighbourhood.
    Returns:
        ``(B, M, 3)`` kept points and ``(B, C, 3, M)`` pooled features.

    >>> p = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [3.0, 0, 0]]])
    >>> f = torch.tensor([[[[1.0, -2.0, 0.5], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]]])
    >>> vn_neighborhood_max_pool(p, f, 2, 2)[1][0, 0, 0].tolist()
    [-2.0, -2.0]
    """
    idx = farthest_point_sampling(points, m)
    kept = gather_points(points, idx)
    nbr = knn(points, k, query=kept)
    x = gather_features(features, nbr)  # (B, C, 3, M, k)
    B, C = x.shape[:2]
    flat = x.permute(0, 3, 1, 2, 4).reshape(B * m, C, 3, k)
    pooled = vn_max_pool(flat, flat).reshape(B, m, C, 3).permute(0, 2, 3, 1)
    return kept, pooled


class SO3Encoder(nn.Module):
    """Five SO(3)-equivariant conv layers and two poolings, three VN levels.

    Args:
        cfg: the field config (channels, K, U, group, selection, tau, pool ratio).
    """

    def __init__(self, cfg: FieldConfig) -> None:
        super().__init__()
        c0, c1, c2, c3, c4 = cfg.channels
        kw: dict[str, Any] = dict(
            num_support=cfg.num_support,
            group=cfg.group,
            selection=cfg.selection,
            tau=cfg.tau,
            impl=cfg.conv_impl,
        )
        self.k = cfg.neighbors
        self.ratio = cfg.pool_ratio
        self.surface = SO3SurfaceConv(c0, **kw)
        self.convs = nn.ModuleList(
            [SO3GraphConv(a, b, **kw) for a, b in ((c0, c1), (c1, c2), (c2, c3), (c3, c4))]
        )
        # Norm batch norm after every conv: the max over the group is the nonlinearity,
        # the norm keeps activations at a trainable size across five layers.
        self.norms = nn.ModuleList(
            [VNBatchNorm(c) if cfg.vn_batch_norm else nn.Identity() for c in cfg.channels]
        )
        self.out_channels = (c1, c3, c4)

    def forward(self, points: torch.Tensor) -> EncoderLevels:
        """Encode a (normalised) cloud.

        Args:
            points: ``(B, N, 3)``.
        Returns:
            :class:`EncoderLevels` with VN features ``(B, C_l, 3, N_l)``.

        >>> from pipspose.configs import field_preset
        >>> levels = SO3Encoder(field_preset("tiny"))(torch.randn(1, 256, 3))
        >>> [tuple(f.shape) for f in levels.features]
        [(1, 16, 3, 256), (1, 32, 3, 64), (1, 32, 3, 16)]
        """
        k, r = self.k, self.ratio
        nbr0 = knn(points, k)
        x = self.norms[0](self.surface(points, nbr0).vectors)
        f0 = self.norms[1](self.convs[0](points, x, nbr0).vectors)
        p1, x = vn_neighborhood_max_pool(points, f0, -(-points.shape[1] // r), k)
        nbr1 = knn(p1, k)
        x = self.norms[2](self.convs[1](p1, x, nbr1).vectors)
        f1 = self.norms[3](self.convs[2](p1, x, nbr1).vectors)
        p2, x = vn_neighborhood_max_pool(p1, f1, -(-p1.shape[1] // r), k)
        f2 = self.norms[4](self.convs[3](p2, x, knn(p2, k)).vectors)
        return EncoderLevels((points, p1, p2), (f0, f1, f2))


class ImplicitField(nn.Module):
    """The implicit field: ``points (B, N, 3), queries (B, Q, 3) -> FieldOutput``.

    Args:
        cfg: sizes and switches (:class:`pipspose.configs.FieldConfig`).
    """

    def __init__(self, cfg: FieldConfig) -> None:
        super().__init__()
        if not isinstance(cfg, FieldConfig):
            raise InputError(f"cfg must be a FieldConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        hidden = cfg.prop_channels
        self.encoder: nn.Module
        self.propagation: nn.Module
        self.invariant: nn.Module
        if cfg.backbone == "vn":
            self.encoder = VNEdgeEncoder(
                cfg.channels[:-1], cfg.channels[-1], cfg.neighbors, cfg.global_context
            )
            self.propagation = VNFeaturePropagation(
                (cfg.channels[-1],), hidden, cfg.prop_neighbors, cfg.vn_batch_norm
            )
            self.invariant = VNInvariant(
                hidden[-1], normalize_frame=True, batch_norm=cfg.vn_batch_norm
            )
            inv_channels = 3 * hidden[-1]
        elif cfg.backbone == "so3":
            self.encoder = SO3Encoder(cfg)
            self.propagation = VNFeaturePropagation(
                self.encoder.out_channels, hidden, cfg.prop_neighbors, cfg.vn_batch_norm
            )
            self.invariant = VNInvariant(
                hidden[-1], normalize_frame=True, batch_norm=cfg.vn_batch_norm
            )
            inv_channels = 3 * hidden[-1]
        else:
            self.encoder = GCN3DEncoder(
                cfg.channels, cfg.num_support, cfg.neighbors, cfg.pool_ratio
            )
            self.propagation = FeaturePropagation(
                self.encoder.out_channels, hidden, cfg.prop_neighbors
            )
            self.invariant = nn.Identity()
            inv_channels = hidden[-1]
        self.heads = FieldHeads(
            inv_channels + cfg.rgb_dim,
            cfg.head_hidden,
            uncertainty=cfg.uncertainty,
            sdf=cfg.sdf,
            sigma_eps=cfg.sigma_eps,
        )

    def _check(
        self, points: torch.Tensor, queries: torch.Tensor, rgb_feats: torch.Tensor | None
    ) -> None:
        for name, x in (("points", points), ("queries", queries)):
            if not isinstance(x, torch.Tensor):
                raise InputError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
            if x.dim() != 3 or x.shape[-1] != 3:
                raise InputError(f"{name} must have shape (B, *, 3), got {tuple(x.shape)}")
            if not torch.isfinite(x).all():
                bad = int((~torch.isfinite(x)).any(-1).sum())
                raise InputError(f"{name} contains {bad} point(s) with NaN or infinite coordinates")
        B, N, _ = points.shape
        if queries.shape[0] != B or queries.shape[1] < 1:
            raise InputError(
                f"queries must have shape (B={B}, Q>=1, 3) to match points, "
                f"got {tuple(queries.shape)}"
            )
        if not points.is_floating_point() or queries.dtype != points.dtype:
            raise InputError(
                "points and queries must share one floating-point dtype, got "
                f"{points.dtype} and {queries.dtype}"
            )
        if N < self.cfg.min_points():
            raise DegenerateInputError(
                f"points has N={N} points; with neighbors K={self.cfg.neighbors} and "
                f"pool_ratio={self.cfg.pool_ratio} the field needs N >= {self.cfg.min_points()} "
                f"(every level keeps K + 1 points)"
            )
        if self.cfg.rgb_dim == 0 and rgb_feats is not None:
            raise InputError("rgb_feats given but the config has rgb_dim=0 (no RGB fusion)")
        if self.cfg.rgb_dim > 0:
            if rgb_feats is None:
                raise InputError(f"rgb_feats (B, N, {self.cfg.rgb_dim}) is required (rgb_dim > 0)")
            if tuple(rgb_feats.shape) != (B, N, self.cfg.rgb_dim):
                raise InputError(
                    f"rgb_feats must have shape (B={B}, N={N}, C={self.cfg.rgb_dim}), "
                    f"got {tuple(rgb_feats.shape)}"
                )
            if not torch.isfinite(rgb_feats).all():
                raise InputError("rgb_feats contains NaN or infinite values")

    def encode(self, points: torch.Tensor) -> EncoderLevels:
        """Encoder levels of an already normalised cloud ``(B, N, 3)`` (the ``vn``
        backbone has one level: the points and their edge-conv features)."""
        if self.cfg.backbone == "vn":
            return EncoderLevels((points,), (self.encoder(points).point_features,))
        return EncoderLevels(*self.encoder(points))

    def forward(
        self,
        points: torch.Tensor,
        queries: torch.Tensor,
        rgb_feats: torch.Tensor | None = None,
    ) -> FieldOutput:
        """Canonical coordinates (and uncertainty, SDF) at the queries.

        Args:
            points: ``(B, N, 3)`` observed cloud, camera frame, metres; any floating
                dtype (float64 recommended far from the origin: it is centred in its
                own precision, then cast to the model's dtype).
            queries: ``(B, Q, 3)`` query points, camera frame, metres, same dtype.
            rgb_feats: ``(B, N, C_rgb)`` per-point RGB features (``C_rgb =
                cfg.rgb_dim``), or ``None`` when ``rgb_dim = 0``.
        Returns:
            :class:`FieldOutput`: coords ``(B, Q, 3)`` canonical; cov ``(B, Q, 3, 3)``
            (anisotropic, or ``sigma^2 I`` for scalar; ``None`` for ``"none"``); sigma
            ``(B, Q)`` (scalar only); sdf ``(B, Q)`` (``cfg.sdf``); scale_raw ``(B, Q, 3)``
            and quat ``(B, Q, 4)`` (anisotropic only).

        >>> from pipspose.configs import field_preset
        >>> net = ImplicitField(field_preset("tiny"))
        >>> out = net(torch.randn(2, 256, 3), torch.randn(2, 50, 3))
        >>> out.coords.shape, out.cov.shape
        (torch.Size([2, 50, 3]), torch.Size([2, 50, 3, 3]))
        """
        self._check(points, queries, rgb_feats)
        # Centre in the inputs' precision, then cast: a float32 cloud 1 m from the camera
        # is quantised at ~6e-8 m, coarse next to mm point spacing, and the centred
        # coordinates of float64 inputs keep the kNN/FPS decisions stable under rotation.
        norm = normalize_input(points, queries, self.cfg.input_scale)
        dtype = next(self.parameters()).dtype
        levels = self.encode(norm.points.to(dtype))
        prop = self.propagation(norm.queries.to(dtype), levels.points, levels.features)
        feats = self.invariant(prop.features)  # (B, C, Q), invariant
        if rgb_feats is not None:
            rgb = rgb_feats.to(dtype).transpose(1, 2)
            feats = torch.cat([feats, interpolate(rgb, prop.level0)], dim=1)
        return self.heads(feats)
