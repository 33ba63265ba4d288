import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pipspose.errors import DegenerateInputError, InputError
from pipspose.geometry.ransac import ransac_similarity
from pipspose.geometry.rotations import geodesic_angle, random_rotations
from pipspose.geometry.similarity import SimilarityTransform

F64 = torch.float64


def _problem(N: int, outlier_ratio: float, g: torch.Generator, noise: float = 0.002, dtype=F64):
    """Object of 1 m diagonal-ish size at 1-2 m, inlier noise ``noise`` m, outliers spread
    over a 40 cm ball around the object (so they are near but wrong)."""
    R = random_rotations(1, g, dtype=dtype)[0]
    t = torch.tensor([0.0, 0.0, 1.5], dtype=dtype) + 0.2 * torch.randn(3, generator=g, dtype=dtype)
    s = torch.empty((), dtype=dtype).uniform_(0.1, 0.5, generator=g)
    T = SimilarityTransform(R, t, s)
    src = torch.rand(N, 3, generator=g, dtype=dtype) - 0.5
    dst = T.apply(src) + noise * torch.randn(N, 3, generator=g, dtype=dtype)
    n_out = int(round(outlier_ratio * N))
    perm = torch.randperm(N, generator=g)
    out = perm[:n_out]
    dst[out] = t + 0.2 * torch.randn(n_out, 3, generator=g, dtype=dtype)
    is_out = torch.zeros(N, dtype=torch.bool)
    is_out[out] = True
    return T, src, dst, is_out


def _check_recovered(res, T, is_out, rot_deg=1.0, trans_m=0.005):
    assert geodesic_angle(res.transform.R, T.R).rad2deg().item() < rot_deg
    assert (res.transform.t - T.t).norm().item() < trans_m
    assert abs(res.transform.s.item() / T.s.item() - 1) < 0.02
    # Nearly every true inlier is found; a few outliers may land within 1 cm by chance.
    recall = (res.inliers & ~is_out).sum().item() / (~is_out).sum().item()
    assert recall > 0.95
    assert (res.inliers & is_out).sum().item() <= 0.05 * is_out.sum().item() + 2


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_ransac_recovers_with_half_outliers(seed):
    g = torch.Generator().manual_seed(seed)
    T, src, dst, is_out = _problem(300, 0.5, g)
    res = ransac_similarity(src, dst, torch.Generator().manual_seed(seed), iters=256)
    _check_recovered(res, T, is_out)
    assert res.num_inliers == int(res.inliers.sum())
    assert res.score == pytest.approx(res.num_inliers / 300)
    assert res.rmse < 0.01


def test_ransac_recovers_with_70_percent_outliers(generator):
    # P(all-inlier sample) = 0.3^3 = 2.7%: 1024 hypotheses leave a 1e-12 failure chance.
    for _ in range(5):
        T, src, dst, is_out = _problem(500, 0.7, generator)
        res = ransac_similarity(src, dst, generator, iters=1024)
        _check_recovered(res, T, is_out)


def test_ransac_float32_and_without_scale(generator):
    T, src, dst, is_out = _problem(300, 0.5, generator, dtype=torch.float32)
    res = ransac_similarity(src, dst, generator)
    assert res.transform.R.dtype == torch.float32
    _check_recovered(res, T, is_out)
    T1 = SimilarityTransform(T.R, T.t, torch.ones((), dtype=torch.float32))
    dst1 = T1.apply(src)
    dst1[is_out] += 0.5
    res1 = ransac_similarity(src, dst1, generator, with_scale=False)
    assert res1.transform.s.item() == 1.0
    assert torch.equal(res1.inliers, ~is_out)


def test_ransac_same_seed_same_result(generator):
    T, src, dst, _ = _problem(400, 0.6, generator)
    a = ransac_similarity(src, dst, torch.Generator().manual_seed(7), iters=64)
    b = ransac_similarity(src, dst, torch.Generator().manual_seed(7), iters=64)
    assert torch.equal(a.inliers, b.inliers)
    for x, y in zip(a.transform, b.transform):
        assert torch.equal(x, y)


@pytest.mark.gpu
def test_ransac_cpu_generator_same_hypotheses_on_the_device(generator, device):
    """Points on the GPU, the samples drawn on a CPU generator: the CPU's inliers and a
    pose equal to float rounding (``pytest -m gpu --device cuda``)."""
    T, src, dst, _ = _problem(400, 0.6, generator)
    a = ransac_similarity(src, dst, torch.Generator().manual_seed(7), iters=64)
    b = ransac_similarity(src.to(device), dst.to(device), torch.Generator().manual_seed(7),
                          iters=64)  # fmt: skip
    assert b.inliers.device.type == device.type
    assert torch.equal(a.inliers, b.inliers.cpu())
    assert geodesic_angle(a.transform.R, b.transform.R.cpu()).item() < 1e-6


def test_ransac_weights_exclude_and_weight_points(generator):
    T, src, dst, is_out = _problem(200, 0.5, generator)
    w = (~is_out).to(F64)
    res = ransac_similarity(src, dst, generator, iters=8, weights=w)
    # Only positive-weight points are sampled: with all outliers at weight 0 even
    # 8 hypotheses find the model, and no zero-weight point is an inlier.
    assert not bool((res.inliers & is_out).any())
    assert res.score == pytest.approx(res.num_inliers / int((~is_out).sum()))
    assert geodesic_angle(res.transform.R, T.R).rad2deg().item() < 1.0


def test_ransac_refit_improves_on_minimal_sample(generator):
    T, src, dst, _ = _problem(300, 0.3, generator, noise=0.003)
    r0 = ransac_similarity(src, dst, torch.Generator().manual_seed(3), refine_rounds=0)
    r3 = ransac_similarity(src, dst, torch.Generator().manual_seed(3), refine_rounds=3)
    err = lambda r: (r.transform.apply(src) - T.apply(src)).norm(dim=-1).mean().item()
    assert err(r3) < err(r0)


def test_ransac_errors(generator):
    src = torch.randn(20, 3, generator=generator, dtype=F64)
    dst = src + 1
    with pytest.raises(DegenerateInputError, match=r"N >= 3 points, got src of shape \(2, 3\)"):
        ransac_similarity(src[:2], dst[:2], generator)
    bad = dst.clone()
    bad[0, 0] = float("nan")
    with pytest.raises(InputError, match="dst contains NaN or inf"):
        ransac_similarity(src, bad, generator)
    line = torch.linspace(0, 1, 20, dtype=F64)[:, None] * torch.tensor([1.0, 2.0, 3.0], dtype=F64)
    with pytest.raises(DegenerateInputError, match="all 16 RANSAC samples are degenerate"):
        ransac_similarity(line, line, generator, iters=16)
    w = torch.zeros(20, dtype=F64)
    w[:2] = 1
    with pytest.raises(DegenerateInputError, match="needs >= 3 points with positive weight, got 2"):
        ransac_similarity(src, dst, generator, weights=w)
    random_dst = torch.randn(20, 3, generator=generator, dtype=F64)
    with pytest.raises(DegenerateInputError, match="no RANSAC hypothesis has >= 3 inliers"):
        ransac_similarity(src, random_dst, generator, inlier_threshold=1e-6)
    T, s2, d2, _ = _problem(100, 0.5, generator)
    with pytest.raises(DegenerateInputError, match=r"inliers of 100 \(ratio 0\.\d+\) < min_in"):
        ransac_similarity(s2, d2, generator, min_inlier_ratio=0.9)
    with pytest.raises(InputError, match="inlier_threshold must be > 0"):
        ransac_similarity(src, dst, generator, inlier_threshold=0.0)
    with pytest.raises(InputError, match="generator must be a torch.Generator"):
        ransac_similarity(src, dst, 0)
    with pytest.raises(InputError, match=r"src must have shape \(N, 3\), got \(2, 20, 3\)"):
        ransac_similarity(torch.stack([src, src]), torch.stack([dst, dst]), generator)
    with pytest.raises(InputError, match="iters must be >= 1"):
        ransac_similarity(src, dst, generator, iters=0)
