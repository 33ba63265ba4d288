import pytest
import torch

from pipspose.errors import InputError
from pipspose.training.augment import CloudAugment, augment_clouds


def _pool(B=3, P=200, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, P, 3, generator=g, dtype=torch.float64) * 0.2 + torch.tensor(
        [0.1, -0.05, 1.6], dtype=torch.float64
    )


def _rows(x):
    return {tuple(r) for r in x.tolist()}


def test_plain_resampling_draws_distinct_pool_points_and_varies_per_step():
    pool = _pool()
    a = augment_clouds(pool, 100, torch.Generator().manual_seed(1), CloudAugment())
    b = augment_clouds(pool, 100, torch.Generator().manual_seed(2), CloudAugment())
    for i in range(pool.shape[0]):
        assert _rows(a[i]) <= _rows(pool[i])
        assert len(_rows(a[i])) == 100  # without replacement when P >= N
    assert not torch.equal(a, b)


def test_same_generator_same_cloud():
    pool = _pool()
    cfg = CloudAugment(occlusion_prob=0.7, depth_noise=0.005)
    a = augment_clouds(pool, 80, torch.Generator().manual_seed(5), cfg)
    b = augment_clouds(pool, 80, torch.Generator().manual_seed(5), cfg)
    assert torch.equal(a, b)


def test_occlusion_cut_removes_one_side_across_the_line_of_sight():
    pool = _pool(B=8, P=400)
    cfg = CloudAugment(occlusion_prob=1.0, min_visible=0.4)
    out = augment_clouds(pool, 100, torch.Generator().manual_seed(3), cfg)
    for i in range(8):
        kept = _rows(out[i])
        assert kept <= _rows(pool[i])
    # A cut keeps a contiguous half-space: some pool points are never drawn, far more
    # than random resampling of 100 of 400 would leave out on one side. The kept points
    # span a strictly smaller extent along some direction across the ray.
    spread_pool = pool.std(1).norm(dim=-1)
    spread_out = out.std(1).norm(dim=-1)
    assert bool((spread_out < spread_pool).float().mean() >= 0.75)


def test_kept_fraction_is_at_least_min_visible():
    pool = _pool(B=16, P=300)
    cfg = CloudAugment(occlusion_prob=1.0, min_visible=0.5)
    out = augment_clouds(pool, 600, torch.Generator().manual_seed(4), cfg)  # with replacement
    for i in range(16):
        assert len(_rows(out[i])) >= 0.5 * 300 * 0.6  # most of the kept ranks drawn


def test_depth_noise_moves_points_along_their_rays_only():
    pool = _pool(B=2, P=50)
    cfg = CloudAugment(depth_noise=0.01)
    g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    noisy = augment_clouds(pool, 50, g1, cfg)
    clean = augment_clouds(pool, 50, g2, CloudAugment())  # same draws of points first
    dirs = clean / clean.norm(dim=-1, keepdim=True)
    diff = noisy - clean
    across = diff - (diff * dirs).sum(-1, keepdim=True) * dirs
    assert float(across.abs().max()) < 1e-12
    assert 0 < float(diff.norm(dim=-1).max()) < 0.05


@pytest.mark.parametrize(
    "kw", [dict(occlusion_prob=1.5), dict(min_visible=0.0), dict(depth_noise=-1.0)]
)
def test_bad_settings_are_refused(kw):
    with pytest.raises(InputError):
        CloudAugment(**kw)


def test_bad_pool_is_refused():
    with pytest.raises(InputError, match="pool"):
        augment_clouds(torch.zeros(2, 3), 4, torch.Generator(), CloudAugment())
