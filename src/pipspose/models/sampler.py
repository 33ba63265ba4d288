"""The PIPS estimation network (paper Sec. "Network architecture", Fig. pips_pipeline):
PIPS-C predicts which voxel centres of an ``h^3`` grid are certain query points, PIPS-S
gates a sparse, geometrically stable subset of them.

* **PIPS-C**: a 3D-GCN encoder (:class:`pipspose.nn.gcn3d.GCN3DEncoder`, optional RGB
  per point) on the cloud ``P``; the three encoder levels are interpolated back to the
  input points, projected, and mean-scattered into the grid; occupancy and the voxel's
  position in the grid are appended; a small 3D U-Net (ConvONet-style decoder) and a
  1x1x1 conv give two-class logits ``o_v`` per voxel (Eq. loss1).
* **PIPS-S**: the U-Net features of voxels with ``o_v = 0`` (hard PIPS-C decision,
  detached) are zeroed, two 3x3x3 convs + ReLU, softmax pooling over the PIPS-C voxels to
  a global feature, concatenation with every voxel's feature, a gate MLP (1x1x1 convs),
  then ``tanh`` + Gumbel noise with straight-through hard decisions (Eqs. gating1,
  gating2, :func:`pipspose.losses.sampler.straight_through_gate`).

Grid: centred at the cloud mean ``c``, side ``2 x`` the object's diagonal (instance
level) or the category mean diagonal recorded from the training set in
:attr:`SamplerConfig.grid_diagonal` (category level; with NOCS normalisation an
object's diagonal in metres is its scale ``s``). :func:`grid_for_points` builds it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from pipspose.configs.sampler_presets import (
    GATE_RULES,
    SAMPLER_PRESETS,
    SamplerConfig,
    sampler_preset,
)
from pipspose.errors import DegenerateInputError, InputError
from pipspose.losses.sampler import expected_size_gate, straight_through_gate
from pipspose.models.voxel import UNet3D, point_to_voxel, scatter_to_grid, voxel_centres
from pipspose.nn.gcn3d import GCN3DEncoder
from pipspose.nn.propagation import interpolate, interpolation_weights

__all__ = [
    "SAMPLER_PRESETS",
    "PipsNet",
    "SamplerConfig",
    "SamplerOutput",
    "Selection",
    "grid_for_points",
    "sampler_preset",
    "select_points",
    "softmax_pool",
]


class Grid(NamedTuple):
    """An ``h^3`` grid: ``centre (B, 3)`` and ``side (B,)``."""

    centre: torch.Tensor
    side: torch.Tensor


def grid_for_points(
    points: torch.Tensor, cfg: SamplerConfig, diagonal: torch.Tensor | None = None
) -> Grid:
    """The grid of each cloud: centred at its mean, side ``side_factor x diagonal``.

    Args:
        points: ``(B, N, 3)``.
        cfg: gives ``side_factor`` and, when ``diagonal`` is None, ``grid_diagonal``.
        diagonal: ``(B,)`` each object's diagonal in metres (instance level), or None
            for the recorded category mean.
    Returns:
        :class:`Grid` ``(B, 3)``, ``(B,)``.

    >>> g = grid_for_points(torch.ones(1, 4, 3), SamplerConfig(grid_diagonal=0.3))
    >>> g.centre.tolist(), round(float(g.side), 6)
    ([[1.0, 1.0, 1.0]], 0.6)
    """
    if diagonal is None:
        if cfg.grid_diagonal <= 0:
            raise InputError(
                "this sampler is instance level (grid_diagonal = 0): pass each object's "
                "diagonal (its scale s in metres)"
            )
        diagonal = points.new_full(points.shape[:1], cfg.grid_diagonal)
    return Grid(points.mean(dim=1), cfg.side_factor * diagonal.to(points.dtype))


def softmax_pool(features: torch.Tensor, logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Softmax pooling: the attention-weighted sum of the features of the masked-in
    voxels (a global feature that the gate can compare every voxel against).

    Args:
        features: ``(B, C, V)``.
        logits: ``(B, V)`` attention logits.
        mask: ``(B, V)`` bool, voxels that may contribute (an all-False row pools
            uniformly; its gates are masked out anyway).
    Returns:
        ``(B, C)``.

    >>> f = torch.tensor([[[1.0, 5.0, 9.0]]])
    >>> softmax_pool(f, torch.zeros(1, 3), torch.tensor([[True, True, False]]))
    tensor([[3.]])
    """
    att = torch.softmax(logits.masked_fill(~mask, -1e4), dim=-1)
    return (features * att[:, None, :]).sum(-1)


class SamplerOutput(NamedTuple):
    """Output of :class:`PipsNet` for a batch of ``B`` grids of ``V = h^3`` voxels."""

    logits_c: torch.Tensor
    """``(B, 2, V)`` PIPS-C class logits (0 = negative)."""
    pos_c: torch.Tensor
    """``(B, V)`` bool, ``P_C``: PIPS-C positive (all True without PIPS-C)."""
    gate_soft: torch.Tensor
    """``(B, V)`` soft gates in (0, 1), zero outside ``P_C``."""
    gate_hard: torch.Tensor
    """``(B, V)`` straight-through hard gates in {0, 1}, zero outside ``P_C``."""
    centres: torch.Tensor
    """``(B, V, 3)`` voxel centres, camera frame."""


class PipsNet(nn.Module):
    """PIPS-C + PIPS-S: ``points (B, N, 3)`` and a grid -> :class:`SamplerOutput`.

    Args:
        cfg: :class:`SamplerConfig`.
    """

    def __init__(self, cfg: SamplerConfig) -> None:
        super().__init__()
        if not isinstance(cfg, SamplerConfig):
            raise InputError(f"cfg must be a SamplerConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self.encoder = GCN3DEncoder(
            cfg.channels, cfg.num_support, cfg.neighbors, cfg.pool_ratio, in_features=cfg.rgb_dim
        )
        self.project = nn.Conv1d(sum(self.encoder.out_channels), cfg.grid_channels, 1)
        # + occupancy (1) + position in the grid (3): the GCN features are translation
        # and scale invariant, so without these a voxel would not know where it is.
        self.unet = UNet3D(cfg.grid_channels + 4, cfg.unet_channels)
        cu, cs = self.unet.out_channels, cfg.s_channels
        self.head_c = nn.Conv3d(cu, 2, 1)
        self.convs_s = nn.Sequential(
            nn.Conv3d(cu, cs, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv3d(cs, cs, 3, padding=1),
            nn.ReLU(inplace=True),
        )
        self.attention = nn.Conv1d(cs, 1, 1)
        self.gate = nn.Sequential(
            nn.Conv1d(2 * cs, cfg.gate_hidden, 1),
            nn.ReLU(inplace=True),
            nn.Conv1d(cfg.gate_hidden, 1, 1),
        )
        # With logistic noise the hard gate fires with probability sigmoid(logit): start
        # every voxel at logit(rho), where the sparsity loss is already minimal, so early
        # training is driven by stability rather than by the count.
        last = self.gate[-1]
        if isinstance(last, nn.Conv1d) and last.bias is not None:
            with torch.no_grad():
                last.weight.mul_(0.1)
                last.bias.fill_(math.log(cfg.rho / (1 - cfg.rho)))

    def _check(
        self,
        points: torch.Tensor,
        centre: torch.Tensor,
        side: torch.Tensor,
        rgb: torch.Tensor | None,
    ) -> None:
        if not isinstance(points, torch.Tensor) or points.dim() != 3 or points.shape[-1] != 3:
            got = tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__
            raise InputError(f"points must have shape (B, N, 3), got {got}")
        if not torch.isfinite(points).all():
            raise InputError("points contains NaN or infinite coordinates")
        B, N, _ = points.shape
        if N < self.cfg.min_points():
            raise DegenerateInputError(
                f"points has N={N}; the PIPS encoder (K={self.cfg.neighbors}, "
                f"r={self.cfg.pool_ratio}) needs N >= {self.cfg.min_points()}"
            )
        if centre.shape != (B, 3) or side.shape != (B,):
            raise InputError(
                f"grid_centre (B={B}, 3) and grid_side (B={B},) expected, got "
                f"{tuple(centre.shape)} and {tuple(side.shape)}"
            )
        if (rgb is None) != (self.cfg.rgb_dim == 0):
            raise InputError(
                f"rgb_feats (B, N, {self.cfg.rgb_dim}) must be given exactly when rgb_dim > 0"
            )
        if rgb is not None and tuple(rgb.shape) != (B, N, self.cfg.rgb_dim):
            raise InputError(
                f"rgb_feats must have shape (B={B}, N={N}, {self.cfg.rgb_dim}), got {tuple(rgb.shape)}"
            )

    def forward(
        self,
        points: torch.Tensor,
        grid_centre: torch.Tensor,
        grid_side: torch.Tensor,
        generator: torch.Generator | None = None,
        rgb_feats: torch.Tensor | None = None,
        noise_scale: float | None = None,
        gate_rule: str = "expected",
    ) -> SamplerOutput:
        """PIPS-C logits and PIPS-S gates of every voxel.

        Args:
            points: ``(B, N, 3)`` observed cloud, camera frame, metres.
            grid_centre: ``(B, 3)`` grid centres (the cloud means, see
                :func:`grid_for_points`).
            grid_side: ``(B,)`` grid sides.
            generator: source of the Gumbel noise (training mode only).
            rgb_feats: ``(B, N, C_rgb)`` or None (``rgb_dim = 0``).
            noise_scale: Gumbel noise scale for this call (the trainer anneals it);
                None: ``cfg.noise_scale``.
            gate_rule: the hard PIPS-S decision in eval mode: ``"expected"`` (default;
                the top ``round(sum sigma(l / s))`` of ``P_C``, the training-time
                selection's expected size, :func:`expected_size_gate`) or
                ``"threshold"`` (``l > 0``, the noiseless Gumbel-softmax argmax, which
                selects nothing when the noise did all the selecting in training).
                Training mode always samples ``l + s eta > 0``.
        Returns:
            :class:`SamplerOutput` with ``V = h^3``.

        >>> net = PipsNet(sampler_preset("tiny")).eval()
        >>> out = net(torch.randn(2, 256, 3), torch.zeros(2, 3), torch.full((2,), 4.0))
        >>> out.logits_c.shape, out.gate_hard.shape, out.centres.shape
        (torch.Size([2, 2, 512]), torch.Size([2, 512]), torch.Size([2, 512, 3]))
        """
        cfg = self.cfg
        if gate_rule not in GATE_RULES:
            raise InputError(f"gate_rule must be one of {list(GATE_RULES)}, got {gate_rule!r}")
        self._check(points, grid_centre, grid_side, rgb_feats)
        B, N, _ = points.shape
        h, V = cfg.h, cfg.h**3
        enc = self.encoder(points, None if rgb_feats is None else rgb_feats.transpose(1, 2))
        feats = [enc.features[0]]
        for lp, lf in zip(enc.points[1:], enc.features[1:]):
            feats.append(interpolate(lf, interpolation_weights(points, lp, 3)))
        pf = self.project(torch.cat(feats, dim=1))  # (B, C_g, N)
        vi = point_to_voxel(points, grid_centre, grid_side, h)
        grid = scatter_to_grid(pf, vi.index, h, valid=vi.inside)
        count = points.new_zeros(B, V + 1).scatter_add(
            1, torch.where(vi.inside, vi.index, V), torch.ones_like(points[..., 0])
        )
        occ = torch.log1p(count[:, :V]).reshape(B, 1, h, h, h)
        ticks = (torch.arange(h, dtype=points.dtype, device=points.device) + 0.5) / h * 2 - 1
        pos = torch.stack(torch.meshgrid(ticks, ticks, ticks, indexing="ij"))
        grid = torch.cat([grid, occ, pos[None].expand(B, 3, h, h, h)], dim=1)
        fc = self.unet(grid)  # (B, C_u, h, h, h)
        logits_c = self.head_c(fc).flatten(2)  # Eq. (loss1) logits, (B, 2, V)
        if cfg.use_pips_c:
            pos_c = (logits_c[:, 1] > logits_c[:, 0]).detach()
            fin = fc.detach() if cfg.detach_c_features else fc
        else:
            pos_c = torch.ones(B, V, dtype=torch.bool, device=points.device)
            fin = fc
        masked = fin * pos_c.reshape(B, 1, h, h, h).to(fin.dtype)  # zero where o_v = 0
        fs = self.convs_s(masked).flatten(2)  # (B, C_s, V)
        glob = softmax_pool(fs, self.attention(fs)[:, 0], pos_c)
        joint = torch.cat([fs, glob[..., None].expand_as(fs)], dim=1)
        gate_logits = self.gate(joint)[:, 0]  # (B, V)
        hard, soft = straight_through_gate(
            gate_logits,
            generator,
            noise_scale=cfg.noise_scale if noise_scale is None else noise_scale,
            training=self.training,
        )  # Eqs. (gating1, gating2)
        # hard + soft - soft.detach() rounds some 1s to 1 - 6e-8; re-add the zero-valued
        # gradient path to the exact decision so gate_hard is exactly in {0, 1}.
        if self.training or gate_rule == "threshold":
            decision = soft > 0.5
        else:
            decision = expected_size_gate(gate_logits, pos_c, cfg.noise_scale)
        hard = decision.to(soft.dtype) + (hard - hard.detach())
        m = pos_c.to(hard.dtype)
        return SamplerOutput(
            logits_c=logits_c,
            pos_c=pos_c,
            gate_soft=soft * m,
            gate_hard=hard * m,
            centres=voxel_centres(grid_centre, grid_side, h),
        )


class Selection(NamedTuple):
    """The query points of one object chosen by :func:`select_points`."""

    p_c: torch.Tensor
    """``(n_c, 3)`` PIPS-C points (voxel centres with ``o_v = 1``)."""
    p_s: torch.Tensor
    """``(n_s, 3)`` PIPS-S points (gate 1 among ``P_C``)."""
    queries: torch.Tensor
    """``(n_q, 3)`` the points to query the field with (``P_S``, or a fallback)."""
    source: str
    """``"pips_s"``; ``"pips_c"`` when ``n_s < min_points`` (fell back to ``P_C``);
    ``"top_c"`` when also ``n_c < min_points`` (the ``min_points`` voxels most
    confidently positive under PIPS-C)."""


def select_points(output: SamplerOutput, min_points: int = 3) -> list[Selection]:
    """Split a batch output into per-object point sets, falling back (and saying so in
    :attr:`Selection.source`) when PIPS-S keeps fewer than ``min_points``.

    Args:
        output: :class:`SamplerOutput` of ``B`` objects.
        min_points: the fewest query points a pose fit needs (3 for a similarity).
    Returns:
        ``B`` :class:`Selection` s.

    >>> out = SamplerOutput(torch.zeros(1, 2, 4), torch.tensor([[True, True, True, False]]),
    ...     torch.zeros(1, 4), torch.tensor([[1.0, 0, 0, 0]]), torch.eye(4, 3)[None])
    >>> sel = select_points(out)[0]
    >>> sel.source, tuple(sel.p_s.shape), tuple(sel.queries.shape)
    ('pips_c', (1, 3), (3, 3))
    """
    out: list[Selection] = []
    for b in range(output.centres.shape[0]):
        c = output.centres[b]
        pc = output.pos_c[b]
        ps = pc & (output.gate_hard[b] > 0.5)
        p_c, p_s = c[pc], c[ps]
        if p_s.shape[0] >= min_points:
            out.append(Selection(p_c, p_s, p_s, "pips_s"))
        elif p_c.shape[0] >= min_points:
            out.append(Selection(p_c, p_s, p_c, "pips_c"))
        else:
            margin = output.logits_c[b, 1] - output.logits_c[b, 0]
            top = margin.topk(min(min_points, margin.shape[0])).indices
            out.append(Selection(p_c, p_s, c[top], "top_c"))
    return out
