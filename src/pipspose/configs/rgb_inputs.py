"""The RGB input modes of a run (:mod:`pipspose.nn.colour` builds the features); no
torch here."""

from __future__ import annotations

from pipspose.errors import InputError

__all__ = ["RGB_INPUTS", "rgb_input_dim"]

#: Values of ``RunConfig.rgb``: ``"none"`` (geometry only, every preset) or
#: ``"colour"`` (each point's pixel colour fused into the field).
RGB_INPUTS = ("none", "colour")


def rgb_input_dim(mode: str) -> int:
    """Channels the field's ``rgb_feats`` have for an RGB input mode.

    >>> rgb_input_dim("none"), rgb_input_dim("colour")
    (0, 3)
    """
    if mode not in RGB_INPUTS:
        raise InputError(f"rgb input must be one of {list(RGB_INPUTS)}, got {mode!r}")
    return 0 if mode == "none" else 3
