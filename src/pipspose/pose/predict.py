"""The pose fit of the estimator: canonical coordinates at query points -> similarity,
box and pose covariance (paper Sec. "Training and Inference": RANSAC, then "a modified
Umeyama algorithm considering the anisotropic uncertainty").

For every object ``b`` the field gives canonical coordinates ``x_i`` and covariances
``Sigma_i`` at camera-frame queries ``q_i``, and ``q_i ~ s R x_i + t``. The fit is:

1. RANSAC over minimal 3-point similarity fits
   (:func:`pipspose.geometry.ransac.ransac_similarity`), inlier threshold
   ``ransac_threshold * object_scale`` metres (a fraction of the expected diagonal, so
   one setting serves a mug and a sofa).
2. Anisotropic Gauss-Newton refinement on the RANSAC inliers
   (:func:`pipspose.geometry.similarity.anisotropic_refine`), batched over objects
   with 0/1 weights so that padding and outliers drop out.
3. The inverse normal matrix of that fit is the ``(7, 7)`` covariance of
   ``(dr, dt, ds)``; its ``(6, 6)`` block is the pose covariance
   (:func:`pipspose.pose.uncertainty.summarize_covariance`).

Instance level (known model): ``s`` is the model's diagonal and is not fitted; RANSAC
runs on ``s * x_i`` without scale and the refinement keeps ``s``.

Fields without an uncertainty head (``cov is None``) get an isotropic
``Sigma = rmse^2 / (3 s^2) I`` from the RANSAC inlier residuals, so the reported
covariance still has the scale of the observed residuals.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from pipspose.errors import InputError
from pipspose.geometry.ransac import ransac_similarity
from pipspose.geometry.similarity import SimilarityTransform, anisotropic_refine

__all__ = ["FitOutput", "box_extents", "fit_similarities"]


class FitOutput(NamedTuple):
    """Batched result of :func:`fit_similarities` (float64)."""

    transform: SimilarityTransform
    """Batch ``(B,)``: ``R (B, 3, 3)``, ``t (B, 3)``, ``s (B,)``."""
    cov7: torch.Tensor
    """``(B, 7, 7)`` covariance of ``(dr, dt, ds)`` (left rotation increment, radians;
    metres; log-scale); scale row/column zero at instance level."""
    inliers: torch.Tensor
    """``(B, Q)`` bool RANSAC inliers (``False`` on padding)."""
    num_inliers: torch.Tensor
    """``(B,)`` long."""


def fit_similarities(
    coords: torch.Tensor,
    queries: torch.Tensor,
    valid: torch.Tensor,
    cov: torch.Tensor | None,
    generators: list[torch.Generator],
    object_scale: float,
    fixed_scale: bool = False,
    ransac_iters: int = 128,
    ransac_threshold: float = 0.1,
    refine_iters: int = 5,
) -> FitOutput:
    """Fit ``queries ~ s R coords + t`` per object, robustly and uncertainty-weighted.

    Args:
        coords: ``(B, Q, 3)`` canonical coordinates predicted at the queries.
        queries: ``(B, Q, 3)`` camera-frame query points, metres.
        valid: ``(B, Q)`` bool, ``False`` for padding; at least 3 ``True`` per row.
        cov: ``(B, Q, 3, 3)`` covariance of each coordinate (canonical frame), or
            ``None`` (isotropic from the residuals, see the module docstring).
        generators: ``B`` generators, one per object's RANSAC (a CPU generator draws
            the same samples whatever ``coords``' device).
        object_scale: expected object diagonal ``s`` in metres (category mean or the
            model's diagonal); sets the RANSAC threshold, and ``s`` if ``fixed_scale``.
        fixed_scale: instance level: ``s = object_scale``, not fitted.
        ransac_iters: RANSAC hypotheses per object.
        ransac_threshold: inlier residual bound as a fraction of ``object_scale``.
        refine_iters: Gauss-Newton iterations of the refinement.
    Returns:
        :class:`FitOutput`.
    Raises:
        DegenerateInputError: an object's points admit no RANSAC consensus or a
            singular refinement (the message names the batch item).

    >>> g = torch.Generator().manual_seed(0)
    >>> x = torch.randn(1, 20, 3, generator=g, dtype=torch.float64)
    >>> cov = 1e-4 * torch.eye(3, dtype=torch.float64).expand(1, 20, 3, 3)
    >>> fit = fit_similarities(x, 2 * x + 1, torch.ones(1, 20, dtype=torch.bool), cov, [g], 2.0)
    >>> round(float(fit.transform.s[0]), 6), int(fit.num_inliers[0])
    (2.0, 20)
    """
    B, Q = coords.shape[:2]
    if queries.shape != coords.shape or valid.shape != (B, Q):
        raise InputError(
            f"coords and queries (B, Q, 3) and valid (B, Q) expected, got "
            f"{tuple(coords.shape)}, {tuple(queries.shape)}, {tuple(valid.shape)}"
        )
    if len(generators) != B:
        raise InputError(
            f"generators must hold one generator per object ({B}), got {len(generators)}"
        )
    if not object_scale > 0:
        raise InputError(f"object_scale must be > 0 metres, got {object_scale}")
    x = coords.detach().to(torch.float64)
    q = queries.detach().to(torch.float64)
    Rs, ts, ss, inl, rmses = [], [], [], [], []
    for b in range(B):
        idx = torch.nonzero(valid[b]).flatten()
        src = x[b, idx] * object_scale if fixed_scale else x[b, idx]
        try:
            res = ransac_similarity(
                src,
                q[b, idx],
                generators[b],
                iters=ransac_iters,
                inlier_threshold=ransac_threshold * object_scale,
                with_scale=not fixed_scale,
            )
        except InputError as err:
            raise type(err)(f"object {b} of the batch: {err}") from err
        T = res.transform
        s = torch.as_tensor(object_scale, dtype=torch.float64) if fixed_scale else T.s
        Rs.append(T.R)
        ts.append(T.t)
        ss.append(s.reshape(()))
        mask = torch.zeros(Q, dtype=torch.bool, device=x.device)
        mask[idx[res.inliers]] = True
        inl.append(mask)
        rmses.append(res.rmse / float(s))
    init = SimilarityTransform(torch.stack(Rs), torch.stack(ts), torch.stack(ss))
    inliers = torch.stack(inl)
    if cov is None:
        # Per-axis variance of the canonical residual: rmse^2 is the 3-D mean square.
        var = torch.tensor(rmses, dtype=torch.float64, device=x.device).square() / 3
        var = var.clamp_min(torch.finfo(torch.float64).eps)
        cov64 = var[:, None, None, None] * torch.eye(3, dtype=torch.float64).expand(B, Q, 3, 3)
    else:
        cov64 = cov.detach().to(torch.float64)
    try:
        fit = anisotropic_refine(
            x,
            q,
            cov64,
            init,
            iters=refine_iters,
            weights=inliers.to(torch.float64),
            with_scale=not fixed_scale,
        )
    except InputError as err:
        raise type(err)(f"pose refinement: {err}") from err
    return FitOutput(fit.transform, fit.covariance, inliers, inliers.sum(-1))


def box_extents(
    points: torch.Tensor, transform: SimilarityTransform, quantile: float = 0.98
) -> torch.Tensor:
    """Canonical box extents from the observed points mapped by the fitted pose.

    The canonical origin is the box centre, so twice the largest ``|x_k|`` on an axis
    is that axis's extent as soon as one of its two faces is seen; a high quantile
    instead of the maximum keeps depth noise and stray points out.

    Args:
        points: ``(B, N, 3)`` observed points, camera frame.
        transform: batch ``(B,)`` fitted similarity.
        quantile: quantile of ``|x_k|`` taken as the half extent.
    Returns:
        ``(B, 3)`` canonical extents (metres after multiplying by ``s``).

    >>> T = SimilarityTransform(torch.eye(3)[None], torch.zeros(1, 3), torch.ones(1))
    >>> p = torch.tensor([[[0.5, 0.2, -0.1], [-0.5, -0.2, 0.1]]])
    >>> box_extents(p, T, quantile=1.0).tolist()
    [[1.0, 0.4000000059604645, 0.20000000298023224]]
    """
    if not 0 < quantile <= 1:
        raise InputError(f"quantile must be in (0, 1], got {quantile}")
    R, t, s = (v.to(points.dtype) for v in transform)
    x = ((points - t[:, None, :]) @ R) / s[:, None, None]
    return 2 * torch.quantile(x.abs(), quantile, dim=1)
