"""Settings of the generic training loop (:func:`pipspose.training.trainer.train`); no
torch here, so the CLI parsers can read them."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pipspose.configs.serial import ConfigMixin
from pipspose.errors import InputError

__all__ = ["TrainerConfig"]


@dataclass
class TrainerConfig(ConfigMixin):
    """Settings of the generic loop (stage-specific settings live in the stage)."""

    max_steps: int = 100
    """Number of optimiser steps."""
    lr: float = 1e-3
    """Adam learning rate (the paper uses 1e-3)."""
    weight_decay: float = 0.0
    """Adam weight decay."""
    grad_clip: float | None = 10.0
    """Clip the global gradient norm at this value (None: no clipping)."""
    log_every: int = 10
    """Log scalars every this many steps."""
    ckpt_every: int = 50
    """Write a checkpoint every this many steps (and always at the end)."""
    seed: int = 0
    """Seed of the model initialisation and of every batch."""
    progress: bool = True
    """Show a progress bar (rank 0 only)."""
    tensorboard: bool = True
    """Write TensorBoard event files beside the CSV log."""
    lr_schedule: str = "constant"
    """``"constant"`` or ``"cosine"`` (from ``lr`` down to ``min_lr_ratio * lr`` at
    ``max_steps``). A pure function of the step, so a resumed run gets the same rates."""
    warmup_steps: int = 0
    """Linear learning-rate warm-up from ``lr / warmup_steps`` over the first steps."""
    min_lr_ratio: float = 0.05
    """Final learning rate of the cosine schedule, as a fraction of ``lr``."""
    ckpt_every_s: float = 0.0
    """Also write a checkpoint when this many seconds of wall clock passed since the
    last one (0: by step count only), so an interrupt loses at most this much work."""
    val_every: int = 0
    """Run the stage's ``validate(model)`` (when it has one) every this many steps and
    at the end, logging its values as ``val/<name>`` (0: never)."""
    ema_decay: float = 0.0
    """Keep an exponential moving average of the weights with this decay per step
    (0: off; e.g. 0.998 averages over ~500 steps, warmed up as ``min(decay, (1 + t) /
    (10 + t))``). With it, the checkpoint's ``model`` is the average (what inference
    loads), the raw weights are kept for resuming, and validation logs both
    (``val/...`` the average, ``val_raw/...`` the raw weights)."""

    snapshot_every: int = 0
    """Also keep the inference weights every this many steps as
    ``<stage>/snapshots/step_<NNNNNN>.pt`` (a checkpoint without optimiser or RNG state,
    with the stage's process CPU seconds so far in ``extra["cpu_s"]``): what a learning
    curve at test time, or accuracy at equal training time, is read from (0: none)."""

    LATER_KEYS = {"ema_decay": 0.0, "snapshot_every": 0}

    def __post_init__(self) -> None:
        if self.lr_schedule not in ("constant", "cosine"):
            raise InputError(
                f"lr_schedule must be 'constant' or 'cosine', got {self.lr_schedule!r}"
            )
        if min(self.warmup_steps, self.ckpt_every_s, self.val_every, self.snapshot_every) < 0:
            raise InputError(
                "warmup_steps, ckpt_every_s, val_every and snapshot_every must be >= 0"
            )
        if not 0 <= self.ema_decay < 1:
            raise InputError(f"ema_decay must be in [0, 1), got {self.ema_decay}")

    def lr_at(self, step: int) -> float:
        """The learning rate of optimiser step ``step`` (0-based).

        >>> cfg = TrainerConfig(max_steps=100, lr=1.0, lr_schedule="cosine", warmup_steps=10)
        >>> cfg.lr_at(0), round(cfg.lr_at(10), 3), round(cfg.lr_at(99), 3)
        (0.1, 1.0, 0.05)
        """
        scale = 1.0
        if self.warmup_steps > 0 and step < self.warmup_steps:
            scale = (step + 1) / self.warmup_steps
        elif self.lr_schedule == "cosine":
            span = max(self.max_steps - 1 - self.warmup_steps, 1)
            frac = min(max(step - self.warmup_steps, 0) / span, 1.0)
            scale = self.min_lr_ratio + (1 - self.min_lr_ratio) * 0.5 * (
                1 + math.cos(math.pi * frac)
            )
        return self.lr * scale
