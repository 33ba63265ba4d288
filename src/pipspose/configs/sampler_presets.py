"""Sizes and settings of the PIPS estimation network (:mod:`pipspose.models.sampler`)
and its named presets; no torch here, so the CLI parsers can read them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pipspose.configs.serial import ConfigMixin
from pipspose.errors import InputError

__all__ = ["GATE_RULES", "SAMPLER_PRESETS", "SamplerConfig", "sampler_preset"]

#: How PIPS-S turns gate scores into a subset (:mod:`pipspose.losses.sampler`).
GATE_RULES = ("expected", "threshold")


@dataclass(frozen=True)
class SamplerConfig(ConfigMixin):
    """Sizes and settings of the PIPS estimation network and of its pseudo ground
    truth (paper Secs. "Pseudo ground truth" and "Network architecture")."""

    num_points: int = 256
    """N, the input points the preset is sized for."""
    channels: tuple[int, int, int, int, int] = (16, 16, 32, 32, 64)
    """Widths of the five 3D-GCN encoder layers of PIPS-C."""
    num_support: int = 3
    """U, support directions of every 3D-GCN kernel."""
    neighbors: int = 8
    """K, the kNN receptive field of the encoder."""
    pool_ratio: int = 4
    """r, the encoder's downsampling ratio per pooling."""
    rgb_dim: int = 0
    """Channels of per-point RGB features given to ``forward`` (0: none)."""
    h: int = 8
    """Voxels per grid side (the paper's ``h``; ``V = h^3``)."""
    grid_channels: int = 32
    """Channels of the point features scattered into the grid."""
    unet_channels: tuple[int, ...] = (32, 64)
    """Widths of the 3D U-Net levels, finest first (``h`` divisible by
    ``2^(levels-1)``)."""
    s_channels: int = 32
    """Channels of the two PIPS-S 3D convs."""
    gate_hidden: int = 32
    """Hidden width of the gate MLP."""
    rho: float = 0.1
    """Target sparsity ``#P_S / #P_C`` (Eq. sparsity; the paper uses 0.1)."""
    noise_scale: float = 1.0
    """Scale of the Gumbel (logistic) noise added to the gate logits in training."""
    use_pips_c: bool = True
    """False: the "PIPS-S without PIPS-C" ablation (gates over all voxels, no PIPS-C
    mask and no cross-entropy)."""
    detach_c_features: bool = True
    """Stop the PIPS-S losses at the PIPS-C features, so sparsity and stability cannot
    bend the certainty classifier (ignored when ``use_pips_c`` is False)."""
    pos_weight: float = 1.0
    """Weight of the positive class in the voxel cross-entropy (Eq. loss1)."""
    sparsity_weight: float = 1.0
    """Weight of the sparsity loss in Eq. (loss2)."""
    stability_weight: float = 1.0
    """Weight of the stability loss in Eq. (loss2)."""
    side_factor: float = 2.0
    """Grid side as a multiple of the diagonal (the paper: 2)."""
    grid_diagonal: float = 0.0
    """Category mean diagonal in metres, recorded from the training set (category
    level); 0: instance level, every object's own diagonal is given at inference."""
    omega: float = 0.5
    """Pseudo-GT threshold: a query is positive when its uncertainty measure is below
    omega (the paper: 0.5)."""
    omega_mode: str = "median"
    """What omega thresholds: ``"median"``: ``tr(S S^T)`` divided by the object's
    median over its dense queries (unit-free, robust to how long the teacher trained);
    ``"raw"``: ``tr(S S^T)`` itself, in canonical units (box diagonal 1);
    ``"quantile"``: the ``omega`` fraction (``0 < omega < 1``) of each object's queries
    with the smallest trace, whatever the teacher's calibration."""
    pgt_queries: int = 4096
    """Dense random queries per object when labelling (the teacher's query count)."""
    pgt_batch: int = 8
    """Objects per teacher forward pass when labelling."""

    def __post_init__(self) -> None:
        if len(self.channels) != 5 or any(int(c) < 1 for c in self.channels):
            raise InputError(f"channels must hold 5 positive widths, got {self.channels}")
        for name in ("num_points", "num_support", "neighbors", "h", "grid_channels"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("s_channels", "gate_hidden", "pgt_queries", "pgt_batch"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.pool_ratio < 2 or self.rgb_dim < 0:
            raise InputError(
                f"pool_ratio must be >= 2 and rgb_dim >= 0, got {self.pool_ratio}, {self.rgb_dim}"
            )
        if not self.unet_channels or self.h % (2 ** (len(self.unet_channels) - 1)) != 0:
            raise InputError(
                f"h={self.h} must be divisible by 2^(len(unet_channels) - 1) for "
                f"unet_channels={self.unet_channels}"
            )
        if not 0 < self.rho < 1:
            raise InputError(f"rho must be in (0, 1), got {self.rho}")
        if self.omega_mode not in ("median", "raw", "quantile"):
            raise InputError(
                f"omega_mode must be 'median', 'raw' or 'quantile', got {self.omega_mode!r}"
            )
        if not self.omega > 0:
            raise InputError(f"omega must be > 0, got {self.omega}")
        if self.omega_mode == "quantile" and not self.omega < 1:
            raise InputError(f"omega_mode='quantile' needs 0 < omega < 1, got {self.omega}")
        if not (self.side_factor > 0 and self.grid_diagonal >= 0 and self.noise_scale >= 0):
            raise InputError(
                "side_factor must be > 0, grid_diagonal >= 0, noise_scale >= 0; got "
                f"{self.side_factor}, {self.grid_diagonal}, {self.noise_scale}"
            )

    def min_points(self) -> int:
        """The fewest input points for which every encoder level keeps ``K + 1`` points.

        >>> SamplerConfig(neighbors=8, pool_ratio=4).min_points()
        129
        """
        return self.neighbors * self.pool_ratio**2 + 1


#: Named presets: ``tiny`` (CPU minutes, tests), ``cpu`` (a laptop), ``paper`` (the
#: paper's 1024 points, h = 8, rho = 0.1, omega = 0.5).
SAMPLER_PRESETS: dict[str, SamplerConfig] = {
    "tiny": SamplerConfig(
        num_points=256,
        channels=(8, 16, 16, 32, 32),
        neighbors=8,
        grid_channels=16,
        unet_channels=(16, 32),
        s_channels=16,
        gate_hidden=16,
        pgt_queries=2048,
    ),
    "cpu": SamplerConfig(num_points=512, neighbors=10, num_support=7),
    "paper": SamplerConfig(
        num_points=1024,
        channels=(64, 64, 128, 128, 256),
        neighbors=10,
        num_support=13,
        grid_channels=64,
        unet_channels=(64, 128, 256),
        s_channels=64,
        gate_hidden=64,
    ),
}


def sampler_preset(name: str, **changes: Any) -> SamplerConfig:
    """The preset ``name`` from :data:`SAMPLER_PRESETS`, optionally with fields changed.

    >>> sampler_preset("paper").h, sampler_preset("tiny", use_pips_c=False).use_pips_c
    (8, False)
    """
    if name not in SAMPLER_PRESETS:
        raise InputError(
            f"unknown sampler preset {name!r}; expected one of {list(SAMPLER_PRESETS)}"
        )
    cfg = SAMPLER_PRESETS[name]
    return cfg.replace(**changes) if changes else cfg
