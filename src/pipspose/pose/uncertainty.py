"""The pose covariance reported with every estimate, and its calibration.

The fit (:func:`pipspose.geometry.similarity.anisotropic_refine`) returns a 7x7
covariance over ``(dr, dt, ds)``: a *left* rotation increment (``R_true = exp(dr^) R``,
radians, camera frame), a translation increment (metres) and a log-scale increment.
The reported 6x6 pose covariance is its rotation-translation block.

Calibration: if the covariance is right, the squared Mahalanobis distance of the true
pose error follows a chi-square law with 6 degrees of freedom, so the fraction of
estimates whose truth lies inside the "1 sigma" region (the 68.27 % quantile of chi2(6),
7.04) is 68.27 %, and 95.45 % inside the "2 sigma" region (12.85). A learned field's
covariance is rarely right out of the box; :func:`fit_calibration` finds the single
factor ``k`` (covariance -> ``k * covariance``) that makes the 1-sigma coverage nominal
on held-out data.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from pipspose.errors import InputError
from pipspose.geometry.rotations import matrix_to_axis_angle

#: Coverage of the 1-sigma and 2-sigma intervals of a 1-D Gaussian.
NOMINAL = {"1sigma": math.erf(1 / math.sqrt(2)), "2sigma": math.erf(2 / math.sqrt(2))}


class PoseCovariance(NamedTuple):
    """Summary of a pose covariance.

    Attributes:
        cov6: ``(*, 6, 6)`` covariance of (rotation [rad], translation [m]).
        rot_std_deg: ``(*, 3)`` standard deviations of the three rotation components.
        trans_std_m: ``(*, 3)`` standard deviations of x, y, z.
        scale_rel_std: ``(*)`` relative standard deviation of the scale (std of log s).
    """

    cov6: torch.Tensor
    rot_std_deg: torch.Tensor
    trans_std_m: torch.Tensor
    scale_rel_std: torch.Tensor


def summarize_covariance(cov7: torch.Tensor) -> PoseCovariance:
    """Split a fit's ``(*, 7, 7)`` covariance into the reported quantities.

    >>> s = summarize_covariance(torch.diag(torch.tensor([1e-4] * 3 + [1e-6] * 3 + [4e-4])))
    >>> [round(float(v), 4) for v in s.rot_std_deg], float(s.scale_rel_std)
    ([0.573, 0.573, 0.573], 0.019999999552965164)
    """
    if cov7.shape[-2:] != (7, 7):
        raise InputError(f"cov7 must have shape (*, 7, 7), got {tuple(cov7.shape)}")
    d = cov7.diagonal(dim1=-2, dim2=-1).clamp_min(0).sqrt()
    return PoseCovariance(
        cov6=cov7[..., :6, :6],
        rot_std_deg=torch.rad2deg(d[..., :3]),
        trans_std_m=d[..., 3:6],
        scale_rel_std=d[..., 6],
    )


def pose_error_vector(
    R_est: torch.Tensor, t_est: torch.Tensor, R_true: torch.Tensor, t_true: torch.Tensor
) -> torch.Tensor:
    """The true pose minus the estimate in the covariance's parameters,
    ``(log(R_true R_est^T), t_true - t_est)``.

    Args:
        R_est, R_true: ``(*, 3, 3)``; t_est, t_true: ``(*, 3)``.
    Returns:
        ``(*, 6)``.
    """
    dr = matrix_to_axis_angle(R_true @ R_est.transpose(-1, -2))
    return torch.cat([dr, t_true - t_est], dim=-1)


def mahalanobis_sq(err: torch.Tensor, cov6: torch.Tensor) -> torch.Tensor:
    """``err^T cov6^-1 err`` for ``(*, 6)`` errors and ``(*, 6, 6)`` covariances."""
    L, info = torch.linalg.cholesky_ex(0.5 * (cov6 + cov6.transpose(-1, -2)))
    if bool((info != 0).any()):
        raise InputError("cov6 is not positive definite for some estimate")
    z = torch.linalg.solve_triangular(L, err[..., None], upper=False)
    return (z[..., 0] ** 2).sum(-1)


class Calibration(NamedTuple):
    """Coverage of the pose covariance on a set of estimates with known truth."""

    count: int  # type: ignore[assignment]  # a NamedTuple field shadowing tuple.count
    coverage_1sigma: float
    coverage_2sigma: float
    nominal_1sigma: float
    nominal_2sigma: float
    median_d2: float
    scale: float
    """The factor ``k`` the covariance was multiplied by before measuring (1 = raw)."""


def coverage(d2: np.ndarray | torch.Tensor, scale: float = 1.0) -> Calibration:
    """Fractions of squared Mahalanobis distances (6 DoF) inside the 1- and 2-sigma
    regions after multiplying the covariance by ``scale``.

    >>> rng = np.random.default_rng(0)
    >>> c = coverage((rng.standard_normal((20000, 6)) ** 2).sum(1))
    >>> round(c.coverage_1sigma, 2), round(c.coverage_2sigma, 2)
    (0.68, 0.95)
    """
    d2 = np.asarray(d2, dtype=np.float64) / scale
    if d2.ndim != 1 or d2.size == 0 or not np.isfinite(d2).all():
        raise InputError(f"d2 must be a non-empty 1-D array of finite values, got shape {d2.shape}")
    from scipy.stats import chi2  # here: scipy.stats costs ~1 s of start-up

    q1 = chi2.ppf(NOMINAL["1sigma"], df=6)
    q2 = chi2.ppf(NOMINAL["2sigma"], df=6)
    return Calibration(
        count=int(d2.size),
        coverage_1sigma=float((d2 <= q1).mean()),
        coverage_2sigma=float((d2 <= q2).mean()),
        nominal_1sigma=NOMINAL["1sigma"],
        nominal_2sigma=NOMINAL["2sigma"],
        median_d2=float(np.median(d2)),
        scale=float(scale),
    )


def fit_calibration(d2: np.ndarray | torch.Tensor) -> float:
    """The factor ``k`` such that ``k * covariance`` has nominal 1-sigma coverage on
    these held-out distances: ``k = quantile_68.27(d2) / chi2_6.ppf(0.6827)``.

    >>> rng = np.random.default_rng(1)
    >>> round(fit_calibration(4 * (rng.standard_normal((20000, 6)) ** 2).sum(1)), 1)
    4.0
    """
    d2 = np.asarray(d2, dtype=np.float64)
    if d2.ndim != 1 or d2.size < 2 or not np.isfinite(d2).all():
        raise InputError(f"need >= 2 finite distances to calibrate, got shape {d2.shape}")
    from scipy.stats import chi2

    return float(np.quantile(d2, NOMINAL["1sigma"]) / chi2.ppf(NOMINAL["1sigma"], df=6))
