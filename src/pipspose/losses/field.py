"""Canonical-coordinate regression loss of the implicit field (the paper trains the
field "with the mean squared error loss function"), symmetry-aware."""

from __future__ import annotations

import torch

from pipspose.errors import InputError


def _symmetric_targets(target: torch.Tensor, sym_rotations: torch.Tensor | None) -> torch.Tensor:
    """``(B, Q, 3)`` targets -> ``(B, S, Q, 3)`` targets under each symmetry rotation."""
    if sym_rotations is None:
        return target[:, None]
    if sym_rotations.dim() == 3:
        sym_rotations = sym_rotations.expand(target.shape[0], -1, -1, -1)
    if sym_rotations.dim() != 4 or sym_rotations.shape[-2:] != (3, 3):
        raise InputError(
            f"sym_rotations must have shape (S, 3, 3) or (B, S, 3, 3), got {tuple(sym_rotations.shape)}"
        )
    return torch.einsum("bsij,bqj->bsqi", sym_rotations.to(target), target)


def coordinate_mse(
    pred: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor | None = None,
    sym_rotations: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean squared canonical-coordinate error per object, minimised over the object's
    symmetry rotations (a symmetric object's canonical coordinates are defined only up
    to them; the minimum picks the consistent one, as NOCS training does).

    Args:
        pred: ``(B, Q, 3)`` predicted canonical coordinates.
        target: ``(B, Q, 3)`` ground truth ``R^T (q - t) / s``.
        mask: ``(B, Q)`` bool or float weights of valid queries, or None.
        sym_rotations: ``(S, 3, 3)`` or ``(B, S, 3, 3)`` rotations of the canonical frame
            (identity included), or None.
    Returns:
        ``(B,)`` per-object loss (sum over xyz, mean over valid queries).

    >>> p = torch.zeros(1, 4, 3); float(coordinate_mse(p, p + 1.0)[0])
    3.0
    """
    if pred.shape != target.shape or pred.dim() != 3 or pred.shape[-1] != 3:
        raise InputError(
            f"pred and target must both be (B, Q, 3), got {tuple(pred.shape)} and {tuple(target.shape)}"
        )
    targets = _symmetric_targets(target, sym_rotations)  # (B, S, Q, 3)
    sq = ((pred[:, None] - targets) ** 2).sum(-1)  # (B, S, Q)
    if mask is None:
        w = torch.ones_like(sq[:, 0])
    else:
        if mask.shape != pred.shape[:2]:
            raise InputError(
                f"mask must be (B, Q) = {tuple(pred.shape[:2])}, got {tuple(mask.shape)}"
            )
        w = mask.to(sq.dtype)
    per_sym = (sq * w[:, None]).sum(-1) / w.sum(-1, keepdim=True).clamp_min(1.0)
    return per_sym.min(dim=1).values


def symmetric_target(
    pred: torch.Tensor, target: torch.Tensor, sym_rotations: torch.Tensor
) -> torch.Tensor:
    """The target under the symmetry rotation that minimises the mean squared
    coordinate error of each object (chosen without gradient).

    Args:
        pred, target: ``(B, Q, 3)``.
        sym_rotations: ``(B or 1, M, 3, 3)``.
    Returns:
        ``(B, Q, 3)``.

    >>> from pipspose.geometry.symmetry import rotation_about_y
    >>> Rs = torch.as_tensor(rotation_about_y(torch.tensor([0.0, 3.14159265]).numpy()))
    >>> x = torch.tensor([[[1.0, 0.0, 0.0]]])
    >>> symmetric_target(-x, x, Rs[None].float()).round().tolist()
    [[[-1.0, 0.0, 0.0]]]
    """
    rot = sym_rotations.to(target).expand(target.shape[0], -1, -1, -1)
    cand = torch.einsum("bmij,bqj->bmqi", rot, target)  # (B, M, Q, 3)
    with torch.no_grad():
        best = ((pred.detach()[:, None] - cand) ** 2).sum(-1).mean(-1).argmin(dim=1)
    return cand[torch.arange(target.shape[0], device=target.device), best]
