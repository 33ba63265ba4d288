"""RANSAC over minimal 3-point similarity fits.

The robust first stage of the paper's pose fit (DESIGN "Pose fit"): hypotheses from
3 random correspondences, all fitted at once by the batched closed form of
:func:`pipspose.geometry.similarity.umeyama`, scored by their inlier count, then the
best one is refitted on its inliers (weighted when weights are given) and the inlier
set re-estimated until it stops changing (a small local optimisation, LO-RANSAC style).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from pipspose.errors import DegenerateInputError, InputError
from pipspose.geometry.similarity import (
    SimilarityTransform,
    _check_pairs,
    umeyama,
    umeyama_batched,
)

__all__ = ["RansacResult", "ransac_similarity"]


class RansacResult(NamedTuple):
    """Result of :func:`ransac_similarity`.

    Attributes:
        transform: the refitted :class:`SimilarityTransform` (no batch dims).
        inliers: ``(N,)`` bool, points whose residual under ``transform`` is below the
            threshold (and whose weight is positive).
        num_inliers: ``int(inliers.sum())``.
        score: ``num_inliers`` / number of candidate points (those with positive weight).
        rmse: root-mean-square residual of the inliers under ``transform``, ``dst`` units.
    """

    transform: SimilarityTransform
    inliers: torch.Tensor
    num_inliers: int
    score: float
    rmse: float


def _residuals(T: SimilarityTransform, src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """``|dst - T(src)|`` for ``T`` of batch shape ``*``: ``(*, N)``."""
    return (T.apply(src) - dst).norm(dim=-1)


def ransac_similarity(
    src: torch.Tensor,
    dst: torch.Tensor,
    generator: torch.Generator,
    iters: int = 256,
    inlier_threshold: float = 0.01,
    with_scale: bool = True,
    weights: torch.Tensor | None = None,
    min_inlier_ratio: float = 0.0,
    refine_rounds: int = 3,
) -> RansacResult:
    """Robust similarity ``dst ~ s R src + t`` from correspondences with outliers.

    Minimal samples are 3 distinct points drawn uniformly among those with positive
    weight; collinear or coincident samples (the tolerance of
    :mod:`pipspose.geometry.similarity`) are skipped. The best hypothesis has the most
    inliers (residual ``< inlier_threshold``); ties go to the smaller sum of inlier
    residuals. Deterministic for a given ``generator`` state; the samples are drawn on
    the generator's device, so a CPU generator gives the same hypotheses for points on
    any device.

    Args:
        src: ``(N, 3)`` source points (canonical coordinates).
        dst: ``(N, 3)`` target points (camera frame, metres).
        generator: source of the random samples (on ``src``'s device).
        iters: number of hypotheses.
        inlier_threshold: residual bound, in ``dst`` units (metres).
        with_scale: fit a scale; otherwise ``s = 1``.
        weights: ``(N,)`` ``>= 0``; zero excludes a point, positive weights enter the
            final weighted refit.
        min_inlier_ratio: raise unless the best hypothesis explains at least this
            fraction of the candidate points.
        refine_rounds: refit-on-inliers rounds after the hypothesis search; a round
            whose inliers are collinear (no unique refit) ends the refinement and the
            previous transform is kept.
    Returns:
        :class:`RansacResult`.
    Raises:
        InputError: bad shapes, NaN/inf, bad options.
        DegenerateInputError: fewer than 3 candidate points, every sample degenerate,
            no hypothesis with 3 inliers, or too few inliers for ``min_inlier_ratio``.

    >>> g = torch.Generator().manual_seed(0)
    >>> src = torch.randn(50, 3, generator=g, dtype=torch.float64)
    >>> dst = 0.5 * src + 1.0
    >>> dst[:10] += 5.0  # outliers
    >>> res = ransac_similarity(src, dst, g, iters=64)
    >>> res.num_inliers, round(float(res.transform.s), 6)
    (40, 0.5)
    """
    src, dst, w = _check_pairs(src, dst, weights)
    if src.dim() != 2:
        raise InputError(f"src must have shape (N, 3), got {tuple(src.shape)}")
    if not isinstance(generator, torch.Generator):
        raise InputError(f"generator must be a torch.Generator, got {type(generator).__name__}")
    if iters < 1:
        raise InputError(f"iters must be >= 1, got {iters}")
    if not inlier_threshold > 0:
        raise InputError(f"inlier_threshold must be > 0 (metres), got {inlier_threshold}")
    if not 0.0 <= min_inlier_ratio <= 1.0:
        raise InputError(f"min_inlier_ratio must be in [0, 1], got {min_inlier_ratio}")
    if refine_rounds < 0:
        raise InputError(f"refine_rounds must be >= 0, got {refine_rounds}")
    candidate = (
        torch.ones(src.shape[0], dtype=torch.bool, device=src.device) if w is None else w > 0
    )
    n_cand = int(candidate.sum())
    if n_cand < 3:
        raise DegenerateInputError(
            f"RANSAC needs >= 3 points with positive weight, got {n_cand} of {src.shape[0]}"
        )

    # The minimal samples are drawn on the generator's device and moved to the points':
    # a CPU generator gives the same hypotheses whether the points are on a CPU or a GPU.
    probs = candidate.to(generator.device, src.dtype).expand(iters, -1)
    idx = torch.multinomial(probs, 3, replacement=False, generator=generator)  # (iters, 3)
    idx = idx.to(src.device)
    ones = torch.ones(iters, 3, dtype=src.dtype, device=src.device)
    fit = umeyama_batched(src[idx], dst[idx], ones, with_scale)
    valid = ~(fit.src_degenerate | fit.cross_degenerate)
    if with_scale:
        valid &= fit.transform.s > 0
    if not bool(valid.any()):
        raise DegenerateInputError(
            f"all {iters} RANSAC samples are degenerate (collinear or coincident src or "
            "dst points); the points do not determine a rotation"
        )
    res = _residuals(fit.transform, src, dst)  # (iters, N)
    inl = (res < inlier_threshold) & candidate & valid[:, None]
    count = inl.sum(-1)
    best_count = int(count.max())
    if best_count < 3:
        raise DegenerateInputError(
            f"no RANSAC hypothesis has >= 3 inliers at inlier_threshold={inlier_threshold} "
            f"(best: {best_count} of {n_cand}); the threshold may be too small for the "
            "noise, or the correspondences are mostly wrong"
        )
    if best_count < min_inlier_ratio * n_cand:
        raise DegenerateInputError(
            f"best RANSAC hypothesis has {best_count} inliers of {n_cand} "
            f"(ratio {best_count / n_cand:.3f}) < min_inlier_ratio={min_inlier_ratio}"
        )
    inlier_res = torch.where(inl, res, torch.zeros_like(res)).sum(-1)
    tie_break = torch.where(count == best_count, inlier_res, torch.full_like(inlier_res, torch.inf))
    best = int(torch.argmin(tie_break))
    T = SimilarityTransform(fit.transform.R[best], fit.transform.t[best], fit.transform.s[best])
    inliers = inl[best]

    for _ in range(refine_rounds):
        w_in = inliers.to(src.dtype) if w is None else torch.where(inliers, w, torch.zeros_like(w))
        try:
            T_new = umeyama(src, dst, w_in, with_scale=with_scale)
        except DegenerateInputError:
            break
        new_inliers = (_residuals(T_new, src, dst) < inlier_threshold) & candidate
        if int(new_inliers.sum()) < 3:
            break
        T = T_new
        if bool((new_inliers == inliers).all()):
            break
        inliers = new_inliers
    final_res = _residuals(T, src, dst)
    inliers = (final_res < inlier_threshold) & candidate
    num = int(inliers.sum())
    rmse = float(final_res[inliers].square().mean().sqrt()) if num > 0 else float("inf")
    return RansacResult(T, inliers, num, num / n_cand, rmse)
