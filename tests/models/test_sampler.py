"""Tests of the PIPS estimation network (PIPS-C + PIPS-S) and its config."""

from __future__ import annotations

import pytest
import torch

from pipspose.errors import DataFormatError, DegenerateInputError, InputError
from pipspose.losses.sampler import sparsity_kl, straight_through_gate
from pipspose.models.sampler import (
    SAMPLER_PRESETS,
    PipsNet,
    SamplerConfig,
    SamplerOutput,
    grid_for_points,
    sampler_preset,
    select_points,
    softmax_pool,
)
from pipspose.training.checkpoint import save_checkpoint
from pipspose.training.sampler_stage import load_sampler

B, N = 2, 160


def _small(**changes: object) -> SamplerConfig:
    return sampler_preset("tiny", **changes)  # type: ignore[arg-type]


def _inputs(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(B, N, 3, generator=g) * 0.1 + torch.tensor([0.0, 0.0, 1.0])
    grid = grid_for_points(pts, _small(), diagonal=torch.full((B,), 0.4))
    return pts, grid.centre, grid.side


@pytest.fixture(scope="module")
def net() -> PipsNet:
    torch.manual_seed(0)
    return PipsNet(_small())


def test_forward_shapes_and_gate_values(net: PipsNet) -> None:
    pts, c, s = _inputs()
    net.train()
    out = net(pts, c, s, generator=torch.Generator().manual_seed(1))
    V = 8**3
    assert out.logits_c.shape == (B, 2, V)
    assert out.pos_c.shape == (B, V) and out.pos_c.dtype == torch.bool
    assert out.gate_soft.shape == out.gate_hard.shape == (B, V)
    assert out.centres.shape == (B, V, 3)
    assert set(out.gate_hard.unique().tolist()) <= {0.0, 1.0}
    assert ((out.gate_soft >= 0) & (out.gate_soft < 1)).all()
    # gates live only on P_C, and P_C is the PIPS-C arg-max
    assert (out.gate_hard[~out.pos_c] == 0).all() and (out.gate_soft[~out.pos_c] == 0).all()
    assert torch.equal(out.pos_c, out.logits_c.argmax(1) == 1)
    assert torch.allclose(out.centres.mean(1), c, atol=1e-5)


def test_noise_only_in_training(net: PipsNet) -> None:
    pts, c, s = _inputs()
    net.eval()
    a = net(pts, c, s, generator=torch.Generator().manual_seed(1))
    b = net(pts, c, s, generator=torch.Generator().manual_seed(2))
    assert torch.equal(a.gate_soft, b.gate_soft)
    net.train()
    a = net(pts, c, s, generator=torch.Generator().manual_seed(1))
    b = net(pts, c, s, generator=torch.Generator().manual_seed(1))
    d = net(pts, c, s, generator=torch.Generator().manual_seed(2))
    assert torch.equal(a.gate_soft, b.gate_soft)
    ablate = PipsNet(_small(use_pips_c=False)).train()  # all voxels are candidates
    a = ablate(pts, c, s, generator=torch.Generator().manual_seed(1))
    d = ablate(pts, c, s, generator=torch.Generator().manual_seed(2))
    assert not torch.equal(a.gate_soft, d.gate_soft)


def test_straight_through_gradient_reaches_gate_mlp_only() -> None:
    torch.manual_seed(0)
    net = PipsNet(_small(use_pips_c=False)).train()
    pts, c, s = _inputs()
    out = net(pts, c, s, generator=torch.Generator().manual_seed(3))
    # the hard gates are in {0, 1}, yet have the soft gates' gradient
    (out.gate_hard * torch.linspace(-1, 1, out.gate_hard.shape[1])).sum().backward()
    gate_w = net.gate[0].weight.grad
    assert gate_w is not None and gate_w.abs().sum() > 0
    # without PIPS-C the encoder learns from the PIPS-S losses
    enc = net.encoder.convs[0].weight.grad
    assert enc is not None and enc.abs().sum() > 0


def test_detached_pips_c_features() -> None:
    torch.manual_seed(0)
    net = PipsNet(_small(use_pips_c=True, detach_c_features=True)).train()
    pts, c, s = _inputs()
    net.zero_grad()
    out = net(pts, c, s, generator=torch.Generator().manual_seed(3))
    if not out.pos_c.any():  # untrained heads may predict no positive: force some
        with torch.no_grad():
            net.head_c.bias.copy_(torch.tensor([0.0, 5.0]))
        out = net(pts, c, s, generator=torch.Generator().manual_seed(3))
    (out.gate_soft.sum() + out.gate_hard.sum()).backward()
    assert net.gate[0].weight.grad is not None and net.gate[0].weight.grad.abs().sum() > 0
    assert net.encoder.convs[0].weight.grad is None  # PIPS-S losses stop at PIPS-C


def test_gate_init_fires_at_rate_rho() -> None:
    torch.manual_seed(0)
    net = PipsNet(_small(use_pips_c=False, rho=0.2)).train()
    pts, c, s = _inputs()
    rates = [
        float(net(pts, c, s, generator=torch.Generator().manual_seed(k)).gate_hard.detach().mean())
        for k in range(3)
    ]
    assert abs(sum(rates) / 3 - 0.2) < 0.03


def test_eval_gate_keeps_the_training_sparsity_where_the_threshold_selects_nothing() -> None:
    """At initialisation the gate fires at rate rho only through the noise (every logit
    is sigma^-1(rho) < 0): the noiseless threshold selects no voxel, the default
    expected-size rule about rho |P_C|, the voxels the gate ranks highest. The collapse
    was measured on a trained `cpu` sampler (107 of 120 objects, docs/decisions.md)."""
    torch.manual_seed(0)
    net = PipsNet(_small(use_pips_c=False, rho=0.2)).eval()
    pts, c, s = _inputs()
    thr = net(pts, c, s, gate_rule="threshold")
    exp = net(pts, c, s)
    V = 8**3
    assert int(thr.gate_hard.sum()) <= 0.01 * B * V
    share = exp.gate_hard.sum(-1) / V
    assert ((share > 0.1) & (share < 0.3)).all()
    assert torch.equal(exp.gate_soft, thr.gate_soft)  # only the hard decision differs
    assert (thr.gate_hard <= exp.gate_hard).all()  # everything over 0 is in the top k
    with pytest.raises(InputError, match="gate_rule"):
        net(pts, c, s, gate_rule="argmax")
    # training mode samples l + s eta > 0 whatever the rule
    net.train()
    a = net(pts, c, s, generator=torch.Generator().manual_seed(3), gate_rule="threshold")
    b = net(pts, c, s, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a.gate_hard, b.gate_hard)


def test_sparsity_converges_to_rho_on_fixed_features() -> None:
    """The gate MLP alone, on fixed random voxel features, trained with Eq. (sparsity)
    from a gate that fires half the time: the realised #P_S / #P_C approaches rho."""
    torch.manual_seed(0)
    rho = 0.1
    gate = PipsNet(_small(rho=0.5)).gate  # starts at g = 0.5
    feats = torch.randn(4, gate[0].in_channels, 512)
    cand = torch.rand(4, 512) < 0.6
    opt = torch.optim.Adam(gate.parameters(), lr=0.05)
    g = torch.Generator().manual_seed(0)
    ratio = lambda hard: float(((hard.detach() * cand).sum(-1) / cand.sum(-1)).mean())  # noqa: E731
    hard, _ = straight_through_gate(gate(feats)[:, 0], g)
    start = ratio(hard)
    for _ in range(60):
        hard, _ = straight_through_gate(gate(feats)[:, 0], g)
        loss = sparsity_kl(hard, cand, rho).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        final = sum(ratio(straight_through_gate(gate(feats)[:, 0], g)[0]) for _ in range(10)) / 10
    assert abs(start - 0.5) < 0.1
    assert abs(final - rho) < 0.03, (start, final)


def test_softmax_pool_masks_and_weights() -> None:
    f = torch.tensor([[[1.0, 2.0, 30.0, 4.0]]])
    m = torch.tensor([[True, True, False, True]])
    assert torch.allclose(softmax_pool(f, torch.zeros(1, 4), m), torch.tensor([[7.0 / 3]]))
    peaked = softmax_pool(f, torch.tensor([[0.0, 50.0, 100.0, 0.0]]), m)
    assert torch.allclose(peaked, torch.tensor([[2.0]]))


def _fake_output(n_s: int, n_c: int, V: int = 10) -> SamplerOutput:
    pos_c = torch.zeros(1, V, dtype=torch.bool)
    pos_c[0, :n_c] = True
    hard = torch.zeros(1, V)
    hard[0, :n_s] = 1.0
    logits = torch.zeros(1, 2, V)
    logits[0, 1] = torch.arange(V, dtype=torch.float32)  # most confident: the last
    return SamplerOutput(logits, pos_c, hard * 0.9, hard, torch.arange(3.0 * V).reshape(1, V, 3))


def test_select_points_and_fallbacks() -> None:
    sel = select_points(_fake_output(4, 6))[0]
    assert sel.source == "pips_s" and sel.p_s.shape == (4, 3) and sel.p_c.shape == (6, 3)
    assert torch.equal(sel.queries, sel.p_s)
    sel = select_points(_fake_output(2, 6))[0]
    assert sel.source == "pips_c" and torch.equal(sel.queries, sel.p_c)
    sel = select_points(_fake_output(0, 2))[0]
    assert sel.source == "top_c" and sel.queries.shape == (3, 3)
    assert sel.queries[0].tolist() == [27.0, 28.0, 29.0]
    assert len(select_points(_fake_output(4, 6), min_points=5)) == 1


def test_config_round_trip_presets_and_errors() -> None:
    for name, cfg in SAMPLER_PRESETS.items():
        assert SamplerConfig.from_dict(cfg.to_dict()) == cfg, name
        PipsNet(cfg)  # every preset builds
    with pytest.raises(InputError, match="rho"):
        SamplerConfig(rho=1.0)
    with pytest.raises(InputError, match="omega_mode"):
        SamplerConfig(omega_mode="mean")
    with pytest.raises(InputError, match="divisible"):
        SamplerConfig(h=6, unet_channels=(4, 8, 8))
    with pytest.raises(InputError, match="unknown SamplerConfig keys"):
        SamplerConfig.from_dict({"bogus": 1})
    with pytest.raises(InputError, match="unknown sampler preset"):
        sampler_preset("huge")


def test_forward_bad_input(net: PipsNet) -> None:
    pts, c, s = _inputs()
    with pytest.raises(DegenerateInputError, match="N >= 129"):
        net(pts[:, :100], c, s)
    with pytest.raises(InputError, match="grid_centre"):
        net(pts, c[:1], s)
    with pytest.raises(InputError, match="points"):
        net(pts[..., :2], c, s)
    bad = pts.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        net(bad, c, s)
    with pytest.raises(InputError, match="rgb_feats"):
        net(pts, c, s, rgb_feats=torch.zeros(B, N, 4))
    with pytest.raises(InputError, match="instance level"):
        grid_for_points(pts, _small())


def test_rgb_features() -> None:
    net = PipsNet(_small(rgb_dim=4)).eval()
    pts, c, s = _inputs()
    out = net(pts, c, s, rgb_feats=torch.randn(B, N, 4))
    assert out.logits_c.shape == (B, 2, 512)


def test_load_sampler_round_trip_and_refusals(tmp_path, net: PipsNet) -> None:
    cfg = _small()
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(
        path, model=net.state_dict(), step=3, config={"stage": {"sampler": cfg.to_dict()}}
    )
    loaded = load_sampler(path)
    pts, c, s = _inputs()
    assert not loaded.training
    assert torch.equal(loaded(pts, c, s).logits_c, net.eval()(pts, c, s).logits_c)
    save_checkpoint(tmp_path / "f.pt", model={}, step=1, config={"stage": {"kind": "field"}})
    with pytest.raises(DataFormatError, match="not a sampler checkpoint"):
        load_sampler(tmp_path / "f.pt")
    save_checkpoint(
        tmp_path / "g.pt", model=net.state_dict(), step=1,
        config={"stage": {"sampler": cfg.replace(s_channels=8).to_dict()}},
    )  # fmt: skip
    with pytest.raises(DataFormatError, match="do not fit"):
        load_sampler(tmp_path / "g.pt")
    with pytest.raises(DataFormatError, match="not found"):
        load_sampler(tmp_path / "missing.pt")
