"""FPS and random subsampling: coverage against a brute-force reference, seeds, padding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipspose.data.pointsample import farthest_point_indices, random_indices, subsample_indices
from pipspose.errors import InputError


def fps_reference(pts: np.ndarray, first: int, n: int) -> list[int]:
    """Obviously correct greedy FPS: recompute every distance from scratch."""
    chosen = [first]
    while len(chosen) < n:
        d = [min(np.linalg.norm(p - pts[c]) for c in chosen) for p in pts]
        chosen.append(int(np.argmax(d)))
    return chosen


def test_fps_matches_reference(generator: torch.Generator) -> None:
    pts = torch.rand(60, 3, generator=generator, dtype=torch.float64)
    g = torch.Generator().manual_seed(5)
    first = int(torch.randint(0, 60, (1,), generator=torch.Generator().manual_seed(5)))
    idx = farthest_point_indices(pts, 12, g).tolist()
    assert idx == fps_reference(pts.numpy(), first, 12)


def test_numpy_fast_path_equals_torch_loop(generator: torch.Generator) -> None:
    from pipspose.data.pointsample import _fps_numpy, _fps_torch

    pts = torch.rand(500, 3, generator=generator)
    a = _fps_torch(pts, 7, 100)
    b = _fps_numpy(pts.numpy().astype("float64"), 7, 100)
    assert a.tolist() == b.tolist()


def test_fps_covers_better_than_random(generator: torch.Generator) -> None:
    pts = torch.rand(2000, 3, generator=generator)

    def coverage(idx: torch.Tensor) -> float:
        return float(torch.cdist(pts, pts[idx]).min(dim=1).values.max())

    fps = farthest_point_indices(pts, 64, generator)
    rnd = random_indices(2000, 64, generator)
    assert len(set(fps.tolist())) == 64
    assert coverage(fps) < 0.7 * coverage(rnd)


def test_padding_and_numpy_and_seed() -> None:
    pts = np.random.default_rng(0).normal(size=(5, 3))
    for method in ("fps", "random"):
        a = subsample_indices(pts, 9, method, torch.Generator().manual_seed(1))
        b = subsample_indices(pts, 9, method, torch.Generator().manual_seed(1))
        assert isinstance(a, np.ndarray) and a.shape == (9,)
        assert np.array_equal(a, b) and set(a[:5].tolist()) == set(range(5))
    idx = subsample_indices(torch.from_numpy(pts), 3, "random", torch.Generator())
    assert isinstance(idx, torch.Tensor)


@pytest.mark.parametrize(
    "args, message",
    [
        ((np.zeros((0, 3)), 4, "fps"), "empty"),
        ((np.zeros((4, 2)), 4, "fps"), r"shape \(N, 3\)"),
        ((np.zeros((4, 3)), 0, "random"), "positive int"),
        ((np.zeros((4, 3)), 2, "grid"), "'fps' or 'random'"),
    ],
)
def test_bad_input(args: tuple, message: str) -> None:
    with pytest.raises(InputError, match=message):
        subsample_indices(*args, torch.Generator())


def test_random_indices_distinct() -> None:
    idx = random_indices(10, 10, torch.Generator().manual_seed(0)).tolist()
    assert sorted(idx) == list(range(10))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_numpy_fps_loop_picks_what_the_numba_kernel_picks(seed: int) -> None:
    """The first calls of a process use the numpy loop (no numba start-up), later ones
    the kernel: both must pick the same indices, ties (repeated points) included."""
    from pipspose.data.pointsample import _fps_kernel, _fps_loop

    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(700, 3))
    pts[350:] = pts[:350]  # every point twice: ties at every pick
    a = _fps_loop(pts, 5, 300)
    b = _fps_kernel()(np.ascontiguousarray(pts), 5, 300)
    assert np.array_equal(a, b)
