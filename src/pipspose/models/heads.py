"""Output heads of the implicit field: canonical coordinates, optional SDF, and the
uncertainty of the canonical coordinate (paper Eqs. adv and adv2).

All heads read the same invariant per-query feature, so every output is invariant to
a rotation of the input: the covariance Sigma is the covariance of the *canonical*
coordinate, expressed in the canonical frame, and so does not rotate with the camera
(a pose fit maps it to the camera frame with the estimated rotation, ``R Sigma R^T``).

Anisotropic: ``S = diag(softplus(a) + eps)``, ``R_q = quat_wxyz_to_matrix(q)``,
``Sigma = R_q S S^T R_q^T`` (Eq. adv2). Scalar: ``sigma = softplus(a) + eps`` and
``Sigma = sigma^2 I`` (Eq. adv). The ``eps`` floor keeps Sigma invertible for the loss.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from pipspose.errors import InputError
from pipspose.geometry.rotations import quat_wxyz_to_matrix

__all__ = [
    "CovarianceFactors",
    "FieldHeads",
    "FieldOutput",
    "anisotropic_covariance",
    "covariance_factors",
    "scalar_sigma",
]


class CovarianceFactors(NamedTuple):
    """``Sigma = rotation @ diag(scales)^2 @ rotation^T``."""

    scales: torch.Tensor
    """``(*, 3)`` standard deviations along the principal axes (> 0)."""
    rotation: torch.Tensor
    """``(*, 3, 3)`` principal axes as columns."""


class FieldOutput(NamedTuple):
    """Raw and derived outputs of :class:`FieldHeads` for ``Q`` queries."""

    coords: torch.Tensor
    """``(B, Q, 3)`` canonical coordinates."""
    cov: torch.Tensor | None
    """``(B, Q, 3, 3)`` covariance (anisotropic or ``sigma^2 I``), or ``None``."""
    sigma: torch.Tensor | None
    """``(B, Q)`` scalar standard deviation (scalar variant only)."""
    sdf: torch.Tensor | None
    """``(B, Q)`` signed distance, canonical units."""
    scale_raw: torch.Tensor | None
    """``(B, Q, 3)`` pre-softplus scales (anisotropic only)."""
    quat: torch.Tensor | None
    """``(B, Q, 4)`` unit quaternions ``w, x, y, z`` (anisotropic only)."""


def covariance_factors(
    scale_raw: torch.Tensor, quat: torch.Tensor, eps: float
) -> CovarianceFactors:
    """Principal scales and axes of the anisotropic covariance.

    Args:
        scale_raw: ``(*, 3)`` unconstrained.
        quat: ``(*, 4)`` ``w, x, y, z``, any non-zero norm.
        eps: floor of the scales.
    Returns:
        :class:`CovarianceFactors` ``(*, 3)``, ``(*, 3, 3)``.

    >>> f = covariance_factors(torch.zeros(3), torch.tensor([1.0, 0, 0, 0]), 0.0)
    >>> f.scales
    tensor([0.6931, 0.6931, 0.6931])
    """
    return CovarianceFactors(F.softplus(scale_raw) + eps, quat_wxyz_to_matrix(quat))


def anisotropic_covariance(scale_raw: torch.Tensor, quat: torch.Tensor, eps: float) -> torch.Tensor:
    """``Sigma = R S S^T R^T`` (Eq. adv2) from raw scales and a quaternion.

    Args:
        scale_raw: ``(*, 3)``.
        quat: ``(*, 4)`` ``w, x, y, z``.
        eps: floor of the scales.
    Returns:
        ``(*, 3, 3)`` symmetric positive definite, eigenvalues ``>= eps^2``.

    >>> q = torch.tensor([0.7071068, 0.0, 0.0, 0.7071068])  # 90 degrees about z
    >>> big = torch.tensor([10.0, -20.0, -20.0])  # softplus ~ (10, 0, 0)
    >>> anisotropic_covariance(big, q, 0.0).diagonal().round(decimals=2)  # x-variance -> y
    tensor([  0., 100.,   0.])
    """
    scales, R = covariance_factors(scale_raw, quat, eps)
    return (R * scales[..., None, :].square()) @ R.transpose(-1, -2)


def scalar_sigma(raw: torch.Tensor, eps: float) -> torch.Tensor:
    """``sigma = softplus(raw) + eps`` (Eq. adv's standard deviation).

    Args:
        raw: ``(*)``.
        eps: floor.
    Returns:
        ``(*)``, ``>= eps``.

    >>> scalar_sigma(torch.tensor([0.0]), 0.5)
    tensor([1.1931])
    """
    return F.softplus(raw) + eps


class FieldHeads(nn.Module):
    """Shared MLP trunk and linear heads on invariant per-query features:
    ``(B, C, Q) -> FieldOutput``.

    Args:
        c_in: input channels.
        hidden: trunk widths.
        uncertainty: ``"anisotropic"``, ``"scalar"`` or ``"none"``.
        sdf: add the SDF head.
        sigma_eps: floor of every standard deviation.
    """

    def __init__(
        self,
        c_in: int,
        hidden: Sequence[int],
        uncertainty: str = "anisotropic",
        sdf: bool = False,
        sigma_eps: float = 1e-3,
    ) -> None:
        super().__init__()
        if uncertainty not in ("anisotropic", "scalar", "none"):
            raise InputError(
                f"uncertainty must be 'anisotropic', 'scalar' or 'none', got {uncertainty!r}"
            )
        self.uncertainty = uncertainty
        self.sigma_eps = sigma_eps
        self.c_in = c_in
        widths = [c_in, *hidden]
        layers: list[nn.Module] = []
        for a, b in zip(widths[:-1], widths[1:]):
            layers += [nn.Conv1d(a, b, 1), nn.BatchNorm1d(b), nn.ReLU()]
        self.trunk = nn.Sequential(*layers)
        h = widths[-1]
        self.coords = nn.Conv1d(h, 3, 1)
        self.sdf: nn.Conv1d | None = nn.Conv1d(h, 1, 1) if sdf else None
        n_unc = {"anisotropic": 7, "scalar": 1, "none": 0}[uncertainty]
        self.unc: nn.Conv1d | None = nn.Conv1d(h, n_unc, 1) if n_unc else None
        if self.unc is not None and uncertainty == "anisotropic":
            with torch.no_grad():
                # Start at the identity quaternion: its norm is far from 0, where the
                # quaternion -> matrix map (and its gradient) is undefined.
                bias = self.unc.bias
                assert bias is not None  # Conv1d(bias=True)
                bias[3:] = torch.tensor([1.0, 0.0, 0.0, 0.0])

    def forward(self, x: torch.Tensor) -> FieldOutput:
        """Heads at ``Q`` queries.

        Args:
            x: ``(B, C, Q)`` invariant features.
        Returns:
            :class:`FieldOutput`.

        >>> out = FieldHeads(8, [16])(torch.randn(2, 8, 5))
        >>> out.coords.shape, out.cov.shape, out.quat.shape
        (torch.Size([2, 5, 3]), torch.Size([2, 5, 3, 3]), torch.Size([2, 5, 4]))
        """
        if x.dim() != 3 or x.shape[1] != self.c_in:
            raise InputError(f"x must have shape (B, {self.c_in}, Q), got {tuple(x.shape)}")
        h = self.trunk(x)
        coords = self.coords(h).transpose(1, 2)
        sdf = self.sdf(h)[:, 0] if self.sdf is not None else None
        cov = sigma = scale_raw = quat = None
        if self.unc is not None:
            u = self.unc(h).transpose(1, 2)
            if self.uncertainty == "anisotropic":
                scale_raw = u[..., :3]
                quat = F.normalize(u[..., 3:], dim=-1)
                cov = anisotropic_covariance(scale_raw, quat, self.sigma_eps)
            else:
                sigma = scalar_sigma(u[..., 0], self.sigma_eps)
                eye = torch.eye(3, dtype=x.dtype, device=x.device)
                cov = sigma[..., None, None].square() * eye
        return FieldOutput(coords, cov, sigma, sdf, scale_raw, quat)
