"""The finite rotation groups the SO(3) convolution can use, by name, with their orders
(the elements themselves are built by :func:`pipspose.geometry.rotations.rotation_group`)."""

from __future__ import annotations

__all__ = ["GROUP_ORDERS"]

GROUP_ORDERS = {"C1": 1, "T": 12, "O": 24, "I": 60}
