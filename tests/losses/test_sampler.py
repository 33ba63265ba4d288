import math

import pytest
import torch

from pipspose.errors import InputError
from pipspose.geometry.rotations import random_rotations
from pipspose.losses.sampler import (
    expected_size_gate,
    sparsity_kl,
    stability_loss,
    stability_matrix,
    straight_through_gate,
    voxel_cross_entropy,
)


def _iso(n: int, std: float = 0.05, dtype=torch.float64):
    return torch.full((1, n, 3), std, dtype=dtype), torch.eye(3, dtype=dtype).expand(1, n, 3, 3)


def _loss(points: torch.Tensor, std=None, axes=None, w=None) -> float:
    n = points.shape[1]
    s, a = _iso(n)
    std = s if std is None else std
    axes = a if axes is None else axes
    w = torch.ones(1, n, dtype=points.dtype) if w is None else w
    return float(stability_loss(stability_matrix(points, std, axes, w))[0])


def test_stability_ranks_degenerate_sets_below_spread_set(generator):
    n = 64
    spread = torch.rand(1, n, 3, generator=generator, dtype=torch.float64) - 0.5
    planar = spread.clone()
    planar[..., 2] = 0.0
    line = torch.zeros_like(spread)
    line[..., 0] = spread[..., 0]
    l_spread, l_planar, l_line = _loss(spread), _loss(planar), _loss(line)
    assert l_spread < l_planar < l_line
    assert l_spread < 6 / math.e + 0.3  # close to the optimum of a trace-6 matrix
    # A single point constrains only translation: three zero eigenvalues (rotation).
    assert _loss(spread[:, :1]) > 3.0


def test_stability_is_invariant_to_units_count_and_rotation(generator):
    n = 40
    pts = torch.rand(1, n, 3, generator=generator, dtype=torch.float64)
    std = torch.rand(1, n, 3, generator=generator, dtype=torch.float64) * 0.05 + 0.01
    axes = random_rotations(n, generator, dtype=torch.float64)[None]
    w = torch.ones(1, n, dtype=torch.float64)
    base = _loss(pts, std, axes, w)
    assert _loss(pts * 1000, std * 1000, axes, w) == pytest.approx(base, rel=1e-10)  # m -> mm
    dup = torch.cat([pts, pts], 1), torch.cat([std, std], 1), torch.cat([axes, axes], 1)
    assert _loss(*dup, torch.ones(1, 2 * n, dtype=torch.float64)) == pytest.approx(base, rel=1e-10)
    R = random_rotations(1, generator, dtype=torch.float64)[0]
    rot = (pts @ R.T + 3.0, std, R @ axes)
    assert _loss(*rot, w) == pytest.approx(base, rel=1e-9)


def test_anisotropic_uncertainty_can_make_a_set_unstable(generator):
    # A spread set whose points are all very uncertain along z cannot pin translation in z.
    n = 64
    pts = torch.rand(1, n, 3, generator=generator, dtype=torch.float64) - 0.5
    std_iso = torch.full((1, n, 3), 0.05, dtype=torch.float64)
    std_z = std_iso.clone()
    std_z[..., 2] = 5.0
    axes = torch.eye(3, dtype=torch.float64).expand(1, n, 3, 3)
    assert _loss(pts, std_iso, axes) < _loss(pts, std_z, axes)


def test_stability_gradient_is_useful(generator):
    # Gates on a planar set plus a few off-plane points: the gradient must favour
    # (raise) the off-plane points' gates.
    n = 48
    pts = torch.rand(1, n, 3, generator=generator, dtype=torch.float64) - 0.5
    pts[:, :40, 2] = 0.0
    w = torch.full((1, n), 0.5, dtype=torch.float64, requires_grad=True)
    std, axes = _iso(n)
    loss = stability_loss(stability_matrix(pts, std, axes, w)).sum()
    loss.backward()
    g = w.grad[0]
    assert torch.isfinite(g).all()
    assert g[40:].mean() < g[:40].mean()  # descending the loss raises off-plane gates
    assert g.abs().max() > 1e-3


def test_stability_bad_shapes():
    with pytest.raises(InputError, match="points"):
        stability_matrix(
            torch.zeros(1, 4, 2),
            torch.ones(1, 4, 3),
            torch.eye(3).expand(1, 4, 3, 3),
            torch.ones(1, 4),
        )
    with pytest.raises(InputError, match="weights"):
        stability_matrix(
            torch.zeros(1, 4, 3),
            torch.ones(1, 4, 3),
            torch.eye(3).expand(1, 4, 3, 3),
            torch.ones(4),
        )


def test_sparsity_kl_values_and_gradient():
    cand = torch.ones(1, 10)
    assert float(sparsity_kl(torch.full((1, 10), 0.1), cand, 0.1)[0]) == pytest.approx(
        0.0, abs=1e-7
    )
    g = torch.full((1, 10), 0.5, requires_grad=True)
    loss = sparsity_kl(g, cand, 0.1)
    want = 0.1 * math.log(0.1 / 0.5) + 0.9 * math.log(0.9 / 0.5)
    assert float(loss.detach()[0]) == pytest.approx(want, rel=1e-6)
    loss.sum().backward()
    assert (g.grad > 0).all()  # too many selected: the loss pushes gates down
    # Non-candidates do not count.
    cand2 = torch.tensor([[1.0] * 5 + [0.0] * 5])
    gates = torch.tensor([[1.0, 0, 0, 0, 0] + [1.0] * 5])
    assert float(sparsity_kl(gates, cand2, 0.2)[0]) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(InputError, match="rho"):
        sparsity_kl(gates, cand2, 1.5)


def test_straight_through_gate():
    logits = torch.tensor([-2.0, -0.1, 0.1, 3.0], requires_grad=True)
    hard, soft = straight_through_gate(logits, training=False)
    assert torch.equal(hard.detach(), torch.tensor([0.0, 0.0, 1.0, 1.0]))
    hard.sum().backward()
    want = (1 - torch.tanh(logits.detach()) ** 2) / 2
    assert torch.allclose(logits.grad, want)
    g1 = torch.Generator().manual_seed(1)
    g2 = torch.Generator().manual_seed(1)
    a, _ = straight_through_gate(torch.zeros(1000), g1)
    b, _ = straight_through_gate(torch.zeros(1000), g2)
    assert torch.equal(a, b)
    assert 0.4 < float(a.mean()) < 0.6  # logistic noise around 0 selects about half


def test_voxel_cross_entropy():
    logits = torch.zeros(2, 2, 8)
    labels = torch.zeros(2, 8, dtype=torch.long)
    assert float(voxel_cross_entropy(logits, labels)) == pytest.approx(math.log(2))
    good = torch.stack([torch.full((8,), 5.0), torch.full((8,), -5.0)], 0)[None].repeat(2, 1, 1)
    assert float(voxel_cross_entropy(good, labels)) < 1e-3
    grid = voxel_cross_entropy(
        torch.zeros(1, 2, 2, 2, 2), torch.ones(1, 2, 2, 2, dtype=torch.long), pos_weight=3.0
    )
    assert float(grid) == pytest.approx(math.log(2))
    with pytest.raises(InputError, match="logits"):
        voxel_cross_entropy(torch.zeros(1, 3, 8), labels[:1])


def test_empty_or_single_point_selection_has_finite_gradients():
    """An all-zero gate (nothing selected) or one selected point must not give NaN
    gradients: the sqrt of the spread and the eigen-gradients at repeated eigenvalues
    both did once (found in a tiny training run)."""
    g = torch.Generator().manual_seed(0)
    pts = torch.randn(3, 16, 3, generator=g, dtype=torch.float64)
    std = torch.full((3, 16, 3), 0.05, dtype=torch.float64)
    axes = torch.eye(3, dtype=torch.float64).expand(3, 16, 3, 3).clone()
    w = torch.zeros(3, 16, dtype=torch.float64)
    w[1, 0] = 1.0
    w[2, :5] = 1.0
    w.requires_grad_(True)
    pts.requires_grad_(True)
    loss = stability_loss(stability_matrix(pts, std, axes, w)).sum()
    loss.backward()
    assert torch.isfinite(w.grad).all() and torch.isfinite(pts.grad).all()


def test_stability_loss_equals_the_eigenvalue_form():
    g = torch.Generator().manual_seed(1)
    A = torch.randn(4, 6, 6, generator=g, dtype=torch.float64)
    C = A @ A.transpose(-1, -2) / 6
    ref = torch.exp(-torch.linalg.eigvalsh(C)).sum(-1)
    torch.testing.assert_close(stability_loss(C), ref, rtol=1e-10, atol=1e-12)


def test_expected_size_gate_matches_the_training_selection_size():
    """The top-k set has the size the noisy training gate selects on average, and it
    holds the k largest logits of the candidates."""
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(3, 400, generator=g) - 2.2  # all near sigma^-1(0.1)
    cand = torch.rand(3, 400, generator=g) < 0.7
    for s in (0.5, 1.0, 2.0):
        sel = expected_size_gate(logits, cand, s)
        assert not (sel & ~cand).any()
        k = torch.round((torch.sigmoid(logits / s) * cand).sum(-1))
        assert torch.equal(sel.sum(-1), k.to(torch.int64))
        for b in range(3):
            inside = logits[b][cand[b]]
            chosen = logits[b][sel[b]]
            assert float(chosen.min()) >= float(inside[~torch.isin(inside, chosen)].max())
        # Monte Carlo of the training decision l + s * logistic > 0 (straight_through_gate)
        draws = torch.stack(
            [
                straight_through_gate(logits * 1, torch.Generator().manual_seed(r), s, True)[0]
                for r in range(400)
            ]
        ).detach()
        mc = (draws * cand).sum(-1).mean(0)
        assert torch.allclose(mc, k, atol=2.0)


def test_expected_size_gate_edges():
    logits = torch.tensor([[-5.0, -5.0, 3.0], [1.0, 2.0, 3.0]])
    none = torch.zeros(2, 3, dtype=torch.bool)
    assert not expected_size_gate(logits, none, 1.0).any()  # no candidates, nothing
    all_c = torch.ones(2, 3, dtype=torch.bool)
    # noise 0: the deterministic gate was trained on l > 0 itself
    assert torch.equal(expected_size_gate(logits, all_c, 0.0), logits > 0)
    # ties are broken by position, so the result is reproducible
    flat = torch.zeros(1, 6)
    assert expected_size_gate(flat, torch.ones(1, 6, dtype=torch.bool), 1.0).tolist() == [
        [True, True, True, False, False, False]
    ]
    with pytest.raises(InputError, match="must both be"):
        expected_size_gate(logits, all_c[:, :2], 1.0)
    with pytest.raises(InputError, match="noise_scale"):
        expected_size_gate(logits, all_c, -1.0)
