"""Settings of the training-time cloud augmentation
(:func:`pipspose.training.augment.augment_clouds`); no torch here."""

from __future__ import annotations

from dataclasses import dataclass

from pipspose.errors import InputError

__all__ = ["CloudAugment"]


@dataclass(frozen=True)
class CloudAugment:
    """Settings of :func:`augment_clouds` (all off: plain resampling)."""

    occlusion_prob: float = 0.0
    """Probability of an occlusion cut-out per object and step."""
    min_visible: float = 0.1
    """Smallest fraction of the pool a cut-out keeps."""
    depth_noise: float = 0.0
    """Largest depth-noise standard deviation, metres."""
    handle_symmetry: bool = False
    """Mugs: a view whose cut-out removed the handle is trained with the hidden-handle
    symmetry (the NOCS rule applied to the cut view, :mod:`pipspose.training.handle_cut`);
    ``False``: every view keeps its frame's flag."""

    def __post_init__(self) -> None:
        if not 0 <= self.occlusion_prob <= 1:
            raise InputError(f"occlusion_prob must be in [0, 1], got {self.occlusion_prob}")
        if not 0 < self.min_visible <= 1:
            raise InputError(f"min_visible must be in (0, 1], got {self.min_visible}")
        if not self.depth_noise >= 0:
            raise InputError(f"depth_noise must be >= 0 metres, got {self.depth_noise}")
