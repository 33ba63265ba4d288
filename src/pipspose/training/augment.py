"""Per-step augmentation of the observed clouds: what the test splits shift.

Each training object keeps a *pool* of observed points (``TrainingSet.pool``, more than
the ``N`` the field reads). Every step draws a fresh cloud from it:

1. **occlusion cut-out** (probability ``occlusion_prob``): a random direction ``u``
   across the line of sight, the points whose projection on ``u`` is largest are
   dropped, keeping a fraction log-uniform in ``[min_visible, 1]`` (an occluder sliding
   in from the side, as in the high-occlusion split, whose objects keep ~15 % of an
   unoccluded view's pixels: log-uniform puts a third of the cuts below 25 %);
2. **depth noise**: every point moves along its ray by ``N(0, sigma^2)``, ``sigma``
   uniform in ``[0, depth_noise]`` metres per object (the noise split's 2.5-8 mm);
3. **resampling**: ``N`` of the kept points at random (with replacement when fewer are
   left), so a point set is never seen twice.

:func:`augment_clouds_indexed` also returns which pool point each output point is, so
the stage can tell whether a mug's cut view kept its handle
(:mod:`pipspose.training.handle_cut`). Everything is a pure function of the step's
generator. Shapes: pool ``(B, P, 3)``,
output ``(B, N, 3)``, camera frame, metres.
"""

from __future__ import annotations

import torch

from pipspose.configs.augment_config import CloudAugment
from pipspose.errors import InputError

__all__ = ["CloudAugment", "augment_clouds", "augment_clouds_indexed"]


def augment_clouds(
    pool: torch.Tensor, n: int, generator: torch.Generator, cfg: CloudAugment
) -> torch.Tensor:
    """A fresh cloud of ``n`` points per object from its pool.

    Args:
        pool: ``(B, P, 3)`` observed points, camera frame (the camera at the origin).
        n: ``N`` points per output cloud.
        generator: the step's generator.
        cfg: :class:`CloudAugment`.
    Returns:
        ``(B, N, 3)``.

    >>> g = torch.Generator().manual_seed(0)
    >>> pool = torch.randn(2, 100, 3) * 0.1 + torch.tensor([0.0, 0.0, 1.5])
    >>> augment_clouds(pool, 40, g, CloudAugment(occlusion_prob=1.0)).shape
    torch.Size([2, 40, 3])
    """
    return augment_clouds_indexed(pool, n, generator, cfg)[0]


def augment_clouds_indexed(
    pool: torch.Tensor, n: int, generator: torch.Generator, cfg: CloudAugment
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`augment_clouds` and the pool index of every output point.

    The same draws in the same order, so both give the same cloud for one generator
    state. Returns ``(B, N, 3)`` points and ``(B, N)`` int64 pool indices (what
    :func:`pipspose.training.handle_cut.handle_survives` reads).

    >>> g = torch.Generator().manual_seed(0)
    >>> pool = torch.randn(2, 100, 3) * 0.1 + torch.tensor([0.0, 0.0, 1.5])
    >>> pts, idx = augment_clouds_indexed(pool, 40, g, CloudAugment())
    >>> bool((torch.gather(pool, 1, idx[..., None].expand(-1, -1, 3)) == pts).all())
    True
    """
    if pool.dim() != 3 or pool.shape[-1] != 3 or pool.shape[1] < 1:
        raise InputError(f"pool must have shape (B, P>=1, 3), got {tuple(pool.shape)}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError(f"n must be a positive int, got {n!r}")
    B, P, _ = pool.shape
    dtype = pool.dtype
    keep = torch.full((B,), P, dtype=torch.int64)
    order = torch.arange(P).expand(B, P)
    if cfg.occlusion_prob > 0:
        ray = pool.mean(1)
        ray = ray / ray.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        u = torch.randn(B, 3, generator=generator, dtype=dtype)
        u = u - (u * ray).sum(-1, keepdim=True) * ray  # across the line of sight
        u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        proj = (pool * u[:, None]).sum(-1)  # (B, P)
        order = proj.argsort(dim=1)  # smallest first: the cut removes the far end
        frac = cfg.min_visible ** torch.rand(B, generator=generator, dtype=dtype)
        cut = torch.rand(B, generator=generator) < cfg.occlusion_prob
        kept = (frac * P).ceil().to(torch.int64).clamp(1, P)
        keep = torch.where(cut, kept, keep)
    # n random ranks below each object's kept count, then the points of those ranks
    u01 = torch.rand(B, n, generator=generator, dtype=torch.float64)
    rank = (u01 * keep[:, None]).floor().to(torch.int64).clamp_max(P - 1)
    if int(keep.min()) >= n:  # without replacement where enough points are left
        score = torch.rand(B, P, generator=generator)
        score = score.masked_fill(torch.arange(P)[None] >= keep[:, None], 2.0)
        rank = score.topk(n, dim=1, largest=False).indices
    idx = torch.gather(order, 1, rank)
    out = torch.gather(pool, 1, idx[..., None].expand(-1, -1, 3))
    if cfg.depth_noise > 0:
        sigma = cfg.depth_noise * torch.rand(B, 1, generator=generator, dtype=dtype)
        eps = torch.randn(B, n, generator=generator, dtype=dtype) * sigma
        dirs = out / out.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        out = out + eps[..., None] * dirs
    return out, idx
