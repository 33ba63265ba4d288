"""Configuration of the implicit field (:class:`pipspose.models.field.ImplicitField`)
and its named presets.

The presets live in one dict, :data:`FIELD_PRESETS`, so the CLI, the trainer and the
tests resolve the same names. A resolved config is a frozen dataclass: save it with
every checkpoint with :meth:`FieldConfig.to_dict` and rebuild it with
:meth:`FieldConfig.from_dict`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pipspose.configs.groups import GROUP_ORDERS
from pipspose.configs.serial import ConfigMixin
from pipspose.errors import InputError

__all__ = ["FIELD_PRESETS", "LATER_KEYS", "FieldConfig", "field_preset"]

#: FieldConfig settings added after checkpoints were first written, with their default
#: (the behaviour every older checkpoint had): :meth:`FieldConfig.to_dict` leaves them
#: out at that value.
LATER_KEYS: dict[str, Any] = {"input_scale": 0.0, "global_context": False}

_BACKBONES = ("so3", "gcn3d", "vn")
_UNCERTAINTIES = ("anisotropic", "scalar", "none")
_SELECTIONS = ("soft", "hard")
_IMPLS = ("fast", "naive")


@dataclass(frozen=True)
class FieldConfig(ConfigMixin):
    """Sizes and switches of the SO(3)-equivariant convolutional implicit network
    (paper Fig. so3_pipeline)."""

    LATER_KEYS = LATER_KEYS

    backbone: str = "so3"
    """Encoder: ``"so3"`` (the paper's SO(3)-equivariant graph convolutions),
    ``"gcn3d"`` (the plain 3D-GCN, the non-equivariant ablation backbone) or ``"vn"``
    (vector-neuron edge convolutions, :mod:`pipspose.nn.vn_edge`: exactly equivariant
    for every rotation, no loop over a group)."""

    num_points: int = 512
    """N, the number of input points the preset is sized for (the model accepts any
    N large enough for the neighbourhoods, see :meth:`min_points`)."""

    channels: tuple[int, ...] = (32, 32, 64, 64, 128)
    """so3 / gcn3d: output channels of the five conv layers (surface conv and graph conv
    at N, two graph convs at N / r, one graph conv at N / r^2). vn: 2-6 entries, the
    edge convolutions' widths and, last, the width of the mixed per-point feature."""

    pool_ratio: int = 4
    """r, the farthest-point downsampling ratio of each of the two pooling layers."""

    neighbors: int = 10
    """K, the kNN receptive field of every conv and pooling layer (self excluded)."""

    num_support: int = 7
    """U, the support directions of every conv kernel."""

    group: str = "I"
    """The finite rotation group the SO(3) convolution maximises over (``"I"``: 60,
    ``"O"``: 24, ``"T"``: 12, ``"C1"``: 1). Ignored by the gcn3d backbone."""

    selection: str = "soft"
    """Max over the group in the SO(3) conv: ``"soft"`` (tau-logsumexp, every group
    element gets a gradient) or ``"hard"`` (arg-max)."""

    tau: float = 0.1
    """Temperature of the soft selection."""

    conv_impl: str = "fast"
    """Implementation of the SO(3) convolutions (:mod:`pipspose.nn.so3_conv`):
    ``"fast"`` (chunked kernel) or ``"naive"`` (the reference; same numbers)."""

    prop_neighbors: int = 3
    """k, encoder points interpolated (inverse-distance weights) at each query and
    each of the three encoder levels."""

    prop_channels: tuple[int, ...] = (64, 64)
    """Widths of the VN-MLP (scalar MLP for gcn3d) after feature propagation."""

    head_hidden: tuple[int, ...] = (128, 128)
    """Widths of the MLP trunk shared by the output heads."""

    uncertainty: str = "anisotropic"
    """Uncertainty head: ``"anisotropic"`` (scale + quaternion, Sigma = R S S^T R^T,
    Eq. adv2), ``"scalar"`` (one sigma per query, Eq. adv) or ``"none"``."""

    sigma_eps: float = 1e-3
    """Floor added after the softplus of every predicted standard deviation, in
    canonical units (the box diagonal is 1), so Sigma is never singular."""

    sdf: bool = False
    """Also predict a signed distance in canonical units (the cross-task experiment)."""

    input_scale: float = 0.0
    """Length (metres) the centred cloud and queries are divided by: 0 uses the cloud's
    own RMS radius (shrinks when the object is occluded, so the field sees another
    scale), > 0 a fixed length, e.g. half the category's mean box diagonal (what the
    training stages set: occlusion then changes nothing but which points are seen)."""

    global_context: bool = False
    """vn only: after the edge convolutions, concatenate the mean-pooled (global) VN
    feature to every point's feature and mix again, so each point's canonical
    coordinate can depend on the whole visible part, not only on its neighbourhood and
    its offset from the centroid (which moves under occlusion and new views)."""

    rgb_dim: int = 0
    """Channels of the per-point RGB features passed to ``forward`` (0: no RGB)."""
    vn_batch_norm: bool = False
    """Norm batch norm (Deng et al.) in the VN encoder, propagation and invariant
    frame. Off by default: measured on the tiny preset, with it in training mode the
    field did not fit even a fixed batch of two objects (coordinate MSE stuck at the
    trivial ~1.0 after 150 Adam steps), without it the MSE fell to 0.03 in 30 steps
    (docs/decisions.md)."""

    def __post_init__(self) -> None:
        _one_of("backbone", self.backbone, _BACKBONES)
        _one_of("uncertainty", self.uncertainty, _UNCERTAINTIES)
        _one_of("selection", self.selection, _SELECTIONS)
        _one_of("conv_impl", self.conv_impl, _IMPLS)
        _one_of("group", self.group, tuple(GROUP_ORDERS))
        lengths = (2, 3, 4, 5, 6) if self.backbone == "vn" else (5,)
        if len(self.channels) not in lengths or any(int(c) < 4 for c in self.channels):
            raise InputError(
                f"channels must be {' or '.join(map(str, lengths))} ints >= 4 for backbone "
                f"{self.backbone!r}, got {self.channels}"
            )
        if not self.input_scale >= 0:
            raise InputError(f"input_scale must be >= 0 metres, got {self.input_scale}")
        for name in ("num_points", "pool_ratio", "neighbors", "num_support", "prop_neighbors"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.pool_ratio < 2:
            raise InputError(f"pool_ratio must be >= 2, got {self.pool_ratio}")
        if not self.prop_channels or any(int(c) < 4 for c in self.prop_channels):
            raise InputError(f"prop_channels must be non-empty ints >= 4, got {self.prop_channels}")
        if not self.head_hidden or any(int(c) < 1 for c in self.head_hidden):
            raise InputError(f"head_hidden must be non-empty positive ints, got {self.head_hidden}")
        if not self.tau > 0:
            raise InputError(f"tau must be > 0, got {self.tau}")
        if not self.sigma_eps > 0:
            raise InputError(f"sigma_eps must be > 0, got {self.sigma_eps}")
        if self.rgb_dim < 0:
            raise InputError(f"rgb_dim must be >= 0, got {self.rgb_dim}")
        if self.min_points() > self.num_points:
            raise InputError(
                f"num_points={self.num_points} is too small for neighbors={self.neighbors} "
                f"and pool_ratio={self.pool_ratio}: need at least {self.min_points()}"
            )

    def level_sizes(self, n: int) -> tuple[int, int, int]:
        """Points at the three encoder levels for ``n`` input points:
        ``(n, ceil(n / r), ceil(n / r^2))``.

        >>> FieldConfig(num_points=512, pool_ratio=4).level_sizes(512)
        (512, 128, 32)
        """
        n1 = -(-n // self.pool_ratio)
        return n, n1, -(-n1 // self.pool_ratio)

    def min_points(self) -> int:
        """The fewest input points for which every level keeps ``K + 1`` points (each
        point needs ``K`` neighbours other than itself).

        >>> FieldConfig(neighbors=10, pool_ratio=4).min_points()
        161
        """
        need = self.neighbors + 1
        if self.backbone == "vn":  # one level, no pooling
            return need
        return (need - 1) * self.pool_ratio * self.pool_ratio + 1


def _one_of(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise InputError(f"{name} must be one of {list(allowed)}, got {value!r}")


#: Named presets. ``tiny``: CPU demos and tests (a forward+backward step at batch 8 in
#: about 0.3 s on 2 cores); ``vn``: the field of the ``cpu`` run preset (vector-neuron
#: edge convolutions); ``medium``: the so3 sizes EQCONV.md plans with (512 -> 128 -> 32
#: points, U = 7, |G| = 60, batch 2 in a few seconds; the ``medium`` run preset, called
#: ``cpu`` before session 12); ``paper``: the paper's sizes (1024 points, K = 10, U = 13,
#: |G| = 60), GPU work.
FIELD_PRESETS: dict[str, FieldConfig] = {
    "tiny": FieldConfig(
        num_points=256,
        channels=(8, 16, 16, 32, 32),
        pool_ratio=4,
        neighbors=8,
        num_support=3,
        group="T",
        prop_channels=(32,),
        head_hidden=(64,),
    ),
    "medium": FieldConfig(
        num_points=512,
        channels=(32, 32, 64, 64, 128),
        pool_ratio=4,
        neighbors=10,
        num_support=7,
        group="I",
        prop_channels=(64, 64),
        head_hidden=(128, 128),
    ),
    # vn: the CPU default (docs/decisions.md, "Backbone"): three VN edge convolutions on
    # one kNN graph (K = 20) and the global-context layer, exactly SO(3)-equivariant,
    # ~106 k parameters, ~0.67 CPU-s per training step at batch 8 x 384 points x 512
    # queries on one core. At ~8 CPU-min on bottle (benchmarks/backbone_budget.py) the
    # pair took occlusion coord_rms from 0.199 (K = 12, no context) to 0.130.
    "vn": FieldConfig(
        backbone="vn",
        num_points=384,
        channels=(16, 32, 32, 64),
        neighbors=20,
        global_context=True,
        prop_channels=(64, 64),
        head_hidden=(128, 128),
    ),
    "paper": FieldConfig(
        num_points=1024,
        channels=(64, 64, 128, 128, 256),
        pool_ratio=4,
        neighbors=10,
        num_support=13,
        group="I",
        prop_channels=(128, 128),
        head_hidden=(256, 256),
    ),
}


def field_preset(name: str, **changes: Any) -> FieldConfig:
    """The preset ``name`` from :data:`FIELD_PRESETS`, optionally with fields changed.

    >>> field_preset("paper").num_support
    13
    >>> field_preset("tiny", backbone="gcn3d").backbone
    'gcn3d'
    """
    if name not in FIELD_PRESETS:
        raise InputError(f"unknown field preset {name!r}; expected one of {list(FIELD_PRESETS)}")
    cfg = FIELD_PRESETS[name]
    return cfg.replace(**changes) if changes else cfg
