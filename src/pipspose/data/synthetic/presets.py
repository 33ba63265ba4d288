"""The synthetic benchmark's sizes, formats, splits and pools: defined in
:mod:`pipspose.configs.synth_presets` (torch-free, beside the other presets)."""

from __future__ import annotations

from pipspose.configs.synth_presets import (
    FORMATS,
    POOL_OF,
    PRESETS,
    SPLITS,
    SYNTH_CATEGORIES,
    SynthPreset,
    _frames,
)

__all__ = ["FORMATS", "POOL_OF", "PRESETS", "SPLITS", "SYNTH_CATEGORIES", "SynthPreset", "_frames"]
