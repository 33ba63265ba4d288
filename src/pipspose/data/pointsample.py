"""Subsampling an observed point cloud to a fixed size ``N``: farthest-point or random.

Both return indices, so the caller can take the matching pixels, colours or labels.
Plain PyTorch (DESIGN.md: no compiled extensions); numpy inputs are accepted and give
numpy indices. When the cloud has fewer points than asked for, every point is taken
once and the rest are drawn again at random (with the same generator): loaders need a
fixed ``N``, and the repeats carry no new information, so they do not bias a fit.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import torch

from pipspose.errors import InputError

__all__ = ["farthest_point_indices", "random_indices", "subsample_indices"]


def _check(points: torch.Tensor, n: int) -> None:
    if points.dim() != 2 or points.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), got {tuple(points.shape)}")
    if points.shape[0] == 0:
        raise InputError("points is empty: cannot subsample an empty cloud")
    if not isinstance(n, int) or n < 1:
        raise InputError(f"n must be a positive int, got {n!r}")


def _pad(idx: torch.Tensor, total: int, n: int, generator: torch.Generator) -> torch.Tensor:
    if n <= total:
        return idx
    extra = torch.randint(0, total, (n - total,), generator=generator)
    return torch.cat([idx, extra.to(idx.device)])


def farthest_point_indices(
    points: torch.Tensor, n: int, generator: torch.Generator
) -> torch.Tensor:
    """Greedy farthest-point sampling: each pick maximises the distance to the set so far.

    Args:
        points: ``(N, 3)``.
        n: number of indices wanted.
        generator: picks the first point (and the repeats when ``N < n``).
    Returns:
        ``(n,)`` int64 indices, distinct while ``n <= N``.

    >>> pts = torch.tensor([[0.0, 0, 0], [0.01, 0, 0], [5, 0, 0]])
    >>> 2 in farthest_point_indices(pts, 2, torch.Generator().manual_seed(0)).tolist()
    True
    """
    _check(points, n)
    total = points.shape[0]
    k = min(n, total)
    first = int(torch.randint(0, total, (1,), generator=generator))
    if points.device.type == "cpu":
        # Same float64 arithmetic and first-index argmax as the torch loop below, compiled
        # (the loop is sequential, so per-op dispatch would dominate its cost).
        idx = torch.from_numpy(_fps_numpy(points.detach().numpy().astype(np.float64), first, k))
        return _pad(idx, total, n, generator)
    return _pad(_fps_torch(points, first, k), total, n, generator)


def _fps_torch(points: torch.Tensor, first: int, k: int) -> torch.Tensor:
    pts = points.to(torch.float64)
    idx = torch.empty(k, dtype=torch.int64, device=points.device)
    idx[0] = first
    dist = ((pts - pts[first]) ** 2).sum(-1)
    for i in range(1, k):
        nxt = int(torch.argmax(dist))
        idx[i] = nxt
        dist = torch.minimum(dist, ((pts - pts[nxt]) ** 2).sum(-1))
    return idx


#: FPS calls of this process answered by the numpy loop before the numba kernel is
#: loaded: loading it costs ~0.6 s (its on-disk cache), the numpy loop ~10 ms a cloud of
#: 2500 points (the kernel ~2 ms), so one ``pipspose predict`` never pays for numba and
#: a training set's thousands of clouds do, once.
NUMPY_FPS_CALLS = 64
_calls = {"fps": 0}


def _fps_numpy(pts: np.ndarray, first: int, k: int) -> np.ndarray:
    pts = np.ascontiguousarray(pts, dtype=np.float64)
    _calls["fps"] += 1
    if _calls["fps"] > NUMPY_FPS_CALLS:
        return _fps_kernel()(pts, first, k)
    return _fps_loop(pts, first, k)


def _fps_loop(pts: np.ndarray, first: int, k: int) -> np.ndarray:
    """The kernel's arithmetic, vectorised over the points (bit-identical picks)."""
    x, y, z = (np.ascontiguousarray(pts[:, i]) for i in range(3))
    idx = np.empty(k, dtype=np.int64)
    dist = np.full(pts.shape[0], np.inf)
    nxt = first
    for i in range(k):
        idx[i] = nxt
        dx, dy, dz = x - x[nxt], y - y[nxt], z - z[nxt]
        np.minimum(dist, dx * dx + dy * dy + dz * dz, out=dist)
        nxt = int(np.argmax(dist))  # the first maximum, as the kernel's strict >
    return idx


@functools.cache
def _fps_kernel() -> Any:
    """The compiled FPS loop (numba is a core dependency; compiled once, cached on disk)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def fps(pts: np.ndarray, first: int, k: int) -> np.ndarray:  # pragma: no cover - jitted
        n = pts.shape[0]
        idx = np.empty(k, dtype=np.int64)
        dist = np.full(n, np.inf)
        nxt = first
        for i in range(k):
            idx[i] = nxt
            px, py, pz = pts[nxt, 0], pts[nxt, 1], pts[nxt, 2]
            best, arg = -1.0, 0
            for j in range(n):
                dx, dy, dz = pts[j, 0] - px, pts[j, 1] - py, pts[j, 2] - pz
                d = dx * dx + dy * dy + dz * dz
                if d < dist[j]:
                    dist[j] = d
                if dist[j] > best:  # strict: the first maximum wins, as in argmax
                    best, arg = dist[j], j
            nxt = arg
        return idx

    return fps


def random_indices(total: int, n: int, generator: torch.Generator) -> torch.Tensor:
    """``n`` distinct random indices of ``range(total)`` (all of them, then repeats, when
    ``total < n``).

    >>> random_indices(5, 3, torch.Generator().manual_seed(0)).shape
    torch.Size([3])
    """
    if total < 1:
        raise InputError("cannot subsample an empty cloud (total = 0)")
    if not isinstance(n, int) or n < 1:
        raise InputError(f"n must be a positive int, got {n!r}")
    perm = torch.randperm(total, generator=generator)[: min(n, total)]
    return _pad(perm, total, n, generator)


def subsample_indices(
    points: torch.Tensor | np.ndarray, n: int, method: str, generator: torch.Generator
) -> torch.Tensor | np.ndarray:
    """Indices of ``n`` points chosen by ``method`` (``"fps"`` or ``"random"``).

    Args:
        points: ``(N, 3)`` tensor or array.
    Returns:
        ``(n,)`` int64 indices, of the same kind (tensor / array) as ``points``.

    >>> g = torch.Generator().manual_seed(0)
    >>> subsample_indices(np.zeros((10, 3)), 4, "random", g).dtype
    dtype('int64')
    """
    as_numpy = isinstance(points, np.ndarray)
    pts = torch.from_numpy(np.asarray(points)) if as_numpy else points
    if not isinstance(pts, torch.Tensor):
        raise InputError(f"points must be a tensor or array, got {type(points).__name__}")
    if method == "fps":
        idx = farthest_point_indices(pts, n, generator)
    elif method == "random":
        _check(pts, n)
        idx = random_indices(pts.shape[0], n, generator)
    else:
        raise InputError(f"method must be 'fps' or 'random', got {method!r}")
    return idx.cpu().numpy() if as_numpy else idx
