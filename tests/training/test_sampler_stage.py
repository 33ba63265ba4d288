"""Tests of the sampler stage (PIPS-C + PIPS-S losses through the generic trainer)."""

from __future__ import annotations

import csv

import pytest
import torch
from torch import nn

from pipspose.configs import field_preset
from pipspose.errors import InputError
from pipspose.geometry.rotations import random_rotations
from pipspose.models.heads import FieldOutput
from pipspose.models.sampler import SamplerOutput, sampler_preset
from pipspose.training.data import TrainingSet
from pipspose.training.pseudo_gt import PseudoGT, compute_pseudo_gt
from pipspose.training.sampler_stage import (
    SamplerStage,
    evaluate_selection,
    load_sampler,
    pips_losses,
)
from pipspose.training.trainer import TrainerConfig, train


def make_training_set(S: int = 4, N: int = 160, seed: int = 0) -> TrainingSet:
    """Box-shaped objects of diagonal 0.2 m at about 1 m, random rotations."""
    g = torch.Generator().manual_seed(seed)
    R = random_rotations(S, generator=g)
    s = torch.full((S,), 0.2)
    t = torch.tensor([0.0, 0.0, 1.0]) + 0.05 * torch.randn(S, 3, generator=g)
    canon = (torch.rand(S, N, 3, generator=g) - 0.5) * torch.tensor([0.8, 0.4, 0.2])
    pts = s[:, None, None] * canon @ R.transpose(1, 2) + t[:, None]
    return TrainingSet(
        points=pts,
        R=R,
        t=t,
        s=s,
        size=torch.full((S, 3), 0.1),
        sym_rotations=torch.eye(3)[None, None],
        grid_centre=pts.mean(1),
        grid_side=torch.full((S,), 0.4),
        sources=[f"obj{i}" for i in range(S)],
        category="box",
        diagonal=0.2,
    )


class NearTeacher(nn.Module):
    """Fake teacher: uncertainty grows with the distance to the nearest observed point
    and is elongated along the camera's z axis."""

    def __init__(self) -> None:
        super().__init__()
        self.cfg = field_preset("tiny")
        self.dummy = nn.Parameter(torch.zeros(()))

    def forward(self, points: torch.Tensor, queries: torch.Tensor) -> FieldOutput:
        d = torch.cdist(queries, points).amin(-1)  # (B, Q)
        var = (1e-4 + d**2)[..., None] * torch.tensor([1.0, 1.0, 4.0])
        cov = torch.diag_embed(var)
        return FieldOutput(queries * 0 + self.dummy, cov, None, None, None, None)


@pytest.fixture(scope="module")
def setup() -> tuple[TrainingSet, PseudoGT]:
    data = make_training_set()
    cfg = sampler_preset("tiny", pgt_queries=1000)
    pgt = compute_pseudo_gt(NearTeacher(), data, cfg, torch.Generator().manual_seed(0), 5)
    return data, pgt


def _quiet(steps: int) -> TrainerConfig:
    return TrainerConfig(max_steps=steps, log_every=1, progress=False, tensorboard=False)


def test_two_iterations_through_trainer(tmp_path, setup) -> None:
    data, pgt = setup
    assert 0 < pgt.meta["voxel_positive_fraction"] < 0.5
    stage = SamplerStage(sampler_preset("tiny"), data, pgt, batch_size=2, warmup_steps=1)
    res = train(stage, _quiet(2), tmp_path)
    assert res.steps == 2 and res.checkpoint is not None
    for k in ("loss", "ce", "sparsity", "stability", "n_c", "n_s", "ratio", "min_eig"):
        assert k in res.last_losses
    with (tmp_path / "sampler" / "log.csv").open() as f:
        names = {row["name"] for row in csv.DictReader(f)}
    assert {"ce", "sparsity", "stability", "n_s"} <= names
    net = load_sampler(res.checkpoint)
    assert net.cfg.grid_diagonal == pytest.approx(0.2)
    out = net(data.points[:1], pgt.grid_centre[:1], pgt.grid_side[:1])
    ref = res.model.eval()(data.points[:1], pgt.grid_centre[:1], pgt.grid_side[:1])
    assert torch.equal(out.logits_c, ref.logits_c)


def _loss(stage: SamplerStage, step: int, model: nn.Module | None = None) -> dict:
    model = model or stage.build_model()
    batch = stage.batch(step, torch.Generator().manual_seed(0), 0, 1)
    return stage.loss_dict(model, batch, torch.Generator().manual_seed(1))


def test_warmup_schedule(setup) -> None:
    data, pgt = setup
    stage = SamplerStage(sampler_preset("tiny"), data, pgt, batch_size=2, warmup_steps=3)
    torch.manual_seed(0)
    model = stage.build_model()
    early, late = _loss(stage, 2, model), _loss(stage, 3, model)
    assert torch.allclose(early["loss"], early["ce"])
    want = late["ce"] + late["sparsity"] + late["stability"]
    assert torch.allclose(late["loss"], want)


def test_losses_reach_gate_and_encoder(setup) -> None:
    data, pgt = setup
    stage = SamplerStage(sampler_preset("tiny"), data, pgt, batch_size=4)
    torch.manual_seed(0)
    model = stage.build_model()
    with torch.no_grad():  # make PIPS-C predict the pseudo-GT-like majority of positives
        model.head_c.bias.copy_(torch.tensor([0.0, 3.0]))
    ld = _loss(stage, 0, model)
    assert ld["n_c"] >= 3
    ld["loss"].backward()
    assert model.gate[0].weight.grad.abs().sum() > 0
    assert model.encoder.convs[0].weight.grad.abs().sum() > 0  # from Eq. (loss1)


def test_stability_gradient_prefers_spread_selection(setup) -> None:
    """pips_losses' stability term, differentiated w.r.t. the gates, asks for a point
    off the line of a collinear selection, and adding it lowers the loss."""
    data, pgt = setup
    cfg = sampler_preset("tiny", sparsity_weight=0.0)  # only Eq. (stability) has a gradient
    b = {k: v[:1] for k, v in pgt.index(torch.tensor([0])).items()}
    # equal Sigma everywhere, so that only the geometry of the selection matters (with
    # unequal Sigma one very certain point can dominate C)
    b["std"] = torch.full_like(b["std"], 0.05)
    b["axes"] = torch.eye(3).expand_as(b["axes"])
    V = cfg.h**3
    sel = torch.zeros(1, V)
    sel[0, [0, 1, 2, 3]] = 1.0  # voxels (0, 0, k): collinear along z
    gate = sel.clone().requires_grad_(True)
    cand = torch.ones(1, V, dtype=torch.bool)
    out = SamplerOutput(torch.zeros(1, 2, V), cand, gate, gate, torch.zeros(1, V, 3))
    ld = pips_losses(cfg, out, b)
    ld["loss"].backward()
    off_line = 8 * 8 * 4 + 8 * 4  # voxel (4, 4, 0)
    assert gate.grad[0, off_line] < 0  # switching it on lowers the loss
    sel[0, off_line] = 1.0
    spread = pips_losses(cfg, out._replace(gate_hard=sel, gate_soft=sel), b)
    assert spread["stability"] < ld["stability"]
    assert spread["min_eig"] > ld["min_eig"]


def test_ablation_without_pips_c(setup) -> None:
    data, pgt = setup
    stage = SamplerStage(sampler_preset("tiny", use_pips_c=False), data, pgt, batch_size=2)
    ld = _loss(stage, 0)
    assert float(ld["ce"]) == 0.0 and float(ld["n_c"]) == 512
    assert 0.05 < float(ld["ratio"]) < 0.2  # the gates start at rate rho = 0.1


def test_stage_refuses_mismatched_pseudo_gt(setup) -> None:
    data, pgt = setup
    with pytest.raises(InputError, match="h=8"):
        SamplerStage(sampler_preset("tiny", h=4, unet_channels=(8,)), data, pgt)
    other = make_training_set(seed=1)
    other.sources = [f"x{i}" for i in range(len(other))]
    with pytest.raises(InputError, match="sources differ"):
        SamplerStage(sampler_preset("tiny"), other, pgt)
    with pytest.raises(InputError, match="divisible by the world size"):
        SamplerStage(sampler_preset("tiny"), data, pgt, batch_size=3).batch(
            0, torch.Generator(), 0, 2
        )


def test_evaluate_selection_fields(setup) -> None:
    data, pgt = setup
    torch.manual_seed(0)
    model = SamplerStage(sampler_preset("tiny"), data, pgt).build_model()
    with torch.no_grad():
        model.head_c.bias.copy_(torch.tensor([0.0, 3.0]))
        # select everything in P_C: sigma(20) = 1, so even the expected-size
        # inference gate keeps all of P_C (at 3.0 it keeps sigma(3) = 95 %)
        model.gate[-1].bias.fill_(20.0)
    st = evaluate_selection(model, data, pgt, torch.Generator().manual_seed(0), num_random=3)
    assert st.n_c > 3 and st.n_s == st.n_c and st.ratio == 1.0
    assert 0 <= st.c_accuracy <= 1 and st.c_recall > 0.9
    # a random subset of all of P_C is P_C itself: equal eigenvalues
    assert st.objects == len(data)
    assert st.min_eig_selected == pytest.approx(st.min_eig_random, rel=1e-4)


@pytest.mark.slow
def test_measured_sparsity_and_stability(tmp_path) -> None:
    """The docs' mechanics check on a fake teacher: after a short training the realised
    #P_S / #P_C is near rho and P_S is more stable than random subsets of the same size.
    Run with ``-m slow -s`` to see the numbers."""
    data = make_training_set(S=16, N=256)
    cfg = sampler_preset("tiny")
    pgt = compute_pseudo_gt(NearTeacher(), data, cfg, torch.Generator().manual_seed(0), 5)
    stage = SamplerStage(cfg, data, pgt, batch_size=8, warmup_steps=50)
    res = train(
        stage,
        TrainerConfig(max_steps=300, log_every=25, progress=False, tensorboard=False),
        tmp_path,
    )
    st = evaluate_selection(res.model, data, pgt, torch.Generator().manual_seed(0), num_random=50)
    print(f"\npseudo-GT voxel positive fraction {pgt.meta['voxel_positive_fraction']:.3f}")
    print(st)
    assert st.c_accuracy > 0.8
    assert abs(st.ratio - cfg.rho) < 0.1
    assert st.min_eig_selected > st.min_eig_random


@pytest.mark.parametrize("selected", [0, 1, 2])
def test_tiny_selection_keeps_gradients_finite(setup, selected) -> None:
    """An object with many candidates but 0 or 1 selected points has no spread to
    normalise C by: it must leave Eq. (stability) (before, the gate gradient reached
    ~1e24 and the encoder's inf); 2 points enter it."""
    data, pgt = setup
    cfg = sampler_preset("tiny")
    b = {k: v[:2] for k, v in pgt.index(torch.tensor([0, 1])).items()}
    V = cfg.h**3
    sel = torch.zeros(2, V)
    sel[0, :selected] = 1.0
    sel[1, [0, 9, 100, 300]] = 1.0  # a spread selection in the other object
    gate = sel.clone().requires_grad_(True)
    cand = torch.ones(2, V, dtype=torch.bool)
    out = SamplerOutput(torch.zeros(2, 2, V), cand, gate, gate, torch.zeros(2, V, 3))
    ld = pips_losses(cfg, out, b)
    ld["loss"].backward()
    # 2 adjacent points: large (distance / spread) but finite gradients; 0 or 1: small
    assert torch.isfinite(gate.grad).all() and gate.grad.abs().max() < (
        1e3 if selected < 2 else 1e5
    )
    alone = pips_losses(
        cfg,
        out._replace(
            gate_hard=sel[1:], gate_soft=sel[1:], pos_c=cand[1:], logits_c=torch.zeros(1, 2, V)
        ),
        {k: v[1:] for k, v in b.items()},
    )
    if selected < 2:  # left out: the stability term is that of the other object alone
        assert torch.allclose(ld["stability"], alone["stability"])
    else:
        assert not torch.allclose(ld["stability"], alone["stability"])  # 2 points: in
