"""Teacher and student stages: queries of every strategy, symmetry-aware losses,
training steps through the generic trainer, load_field and its refusals."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from pipspose.configs import field_preset
from pipspose.configs.run_presets import run_preset
from pipspose.data.queries import canonical_coordinates
from pipspose.errors import DataFormatError, InputError
from pipspose.geometry.rotations import random_rotations
from pipspose.geometry.symmetry import rotation_about_y
from pipspose.losses.field import coordinate_mse
from pipspose.training.data import TrainingSet, load_training_set
from pipspose.training.stages import (
    STRATEGIES,
    FieldStage,
    PipsQueryCache,
    StudentStage,
    TeacherStage,
    load_field,
    symmetric_target,
)
from pipspose.training.trainer import TrainerConfig, train

TINY = field_preset("tiny")
QUIET = TrainerConfig(max_steps=2, log_every=1, ckpt_every=1, progress=False, tensorboard=False)


@pytest.fixture(scope="module")
def mugs(mini_data: Path) -> TrainingSet:
    return load_training_set(mini_data, "train", "mug", 160, torch.Generator().manual_seed(0))


def _fake_pips(data: TrainingSet, k: int = 5) -> PipsQueryCache:
    pts = data.points[:, :k].clone()
    return PipsQueryCache(
        pts, torch.full((len(data),), k), torch.zeros(len(data), dtype=torch.int64)
    )


def test_symmetric_target_picks_the_closest_rotation() -> None:
    Rs = torch.as_tensor(rotation_about_y(torch.arange(4).numpy() * 3.141592653589793 / 2))
    x = torch.randn(2, 6, 3)
    # Object 0 predicts the target rotated by 90 deg, object 1 by 270 deg.
    pred = torch.stack([x[0] @ Rs[1].float().T, x[1] @ Rs[3].float().T])
    tgt = symmetric_target(pred, x, Rs[None].float())
    assert torch.allclose(tgt, pred, atol=1e-5)
    # Without symmetry the target is unchanged.
    assert torch.equal(symmetric_target(pred, x, torch.eye(3)[None, None]), x)


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_every_strategy_builds_queries_with_exact_targets(strategy: str, mugs: TrainingSet) -> None:
    pips = _fake_pips(mugs) if strategy.startswith("pips") else None
    st = StudentStage(mugs, TINY, strategy=strategy, batch_size=3, num_queries=40, pips=pips)
    b = st.batch(0, torch.Generator().manual_seed(1), 0, 1)
    Q = 160 if strategy == "observed" else 40
    assert b["queries"].shape == (3, Q, 3) and b["points"].shape == (3, 160, 3)
    idx = mugs.pick(3, torch.Generator().manual_seed(1))
    d = mugs.index(idx)
    assert torch.equal(b["points"], d.points)
    assert torch.allclose(
        b["target"], canonical_coordinates(b["queries"], d.R, d.t, d.s), atol=1e-6
    )
    if strategy == "dense":  # inside the cube of side 2 x diagonal around the centre
        off = (b["queries"] - d.grid_centre[:, None]).abs().amax(dim=(1, 2))
        assert bool((off <= d.grid_side / 2 + 1e-6).all())
    if pips is not None:  # PIPS points plus noise of std 0.01 x diagonal
        dist = torch.cdist(b["queries"], d.points[:, :5]).amin(-1)
        assert float(dist.max()) < 6 * 0.01 * mugs.diagonal
    # A pure function of the generator.
    again = st.batch(0, torch.Generator().manual_seed(1), 0, 1)
    assert torch.equal(again["queries"], b["queries"])


def test_rotation_augment_keeps_targets(mugs: TrainingSet) -> None:
    plain = FieldStage(mugs, TINY, "dense", batch_size=2, num_queries=16)
    aug = dataclasses.replace(plain, rotation_augment=True)
    a = plain.batch(0, torch.Generator().manual_seed(2), 0, 1)
    b = aug.batch(0, torch.Generator().manual_seed(2), 0, 1)
    assert torch.equal(a["target"], b["target"])
    assert not torch.allclose(a["points"], b["points"])
    # A rotation: pairwise distances are unchanged.
    assert torch.allclose(
        torch.cdist(a["points"], a["points"]), torch.cdist(b["points"], b["points"]), atol=1e-3
    )


def test_ddp_shares_split_the_global_batch(mugs: TrainingSet) -> None:
    st = FieldStage(mugs, TINY, "dense", batch_size=4, num_queries=8)
    full = st.batch(3, torch.Generator().manual_seed(4), 0, 1)
    parts = [st.batch(3, torch.Generator().manual_seed(4), r, 2) for r in range(2)]
    assert torch.equal(torch.cat([p["queries"] for p in parts]), full["queries"])
    with pytest.raises(InputError, match="divisible"):
        st.batch(0, torch.Generator(), 0, 3)


def test_refusals() -> None:
    data = TrainingSet(
        torch.zeros(1, 4, 3),
        torch.eye(3)[None],
        torch.zeros(1, 3),
        torch.ones(1),
        torch.ones(1, 3),
        torch.eye(3)[None, None],
        torch.zeros(1, 3),
        torch.ones(1),
        ["x"],
    )
    with pytest.raises(InputError, match="needs the cached PIPS points"):
        StudentStage(data, TINY, strategy="pips_s")
    with pytest.raises(InputError, match="strategy must be one of"):
        StudentStage(data, TINY, strategy="grid")
    with pytest.raises(InputError, match="teacher needs uncertainty='anisotropic'"):
        TeacherStage(data, TINY.replace(uncertainty="scalar"))


@pytest.mark.parametrize("uncertainty", ["none", "scalar", "anisotropic"])
def test_losses_match_their_equations(uncertainty: str, mugs: TrainingSet) -> None:
    torch.manual_seed(0)
    cfg = TINY.replace(uncertainty=uncertainty)
    st = StudentStage(mugs, cfg, strategy="near_surface", batch_size=2, num_queries=16)
    model = st.build_model()
    b = st.batch(0, torch.Generator().manual_seed(0), 0, 1)
    out = st.loss_dict(model, b, torch.Generator())
    assert torch.isfinite(out["loss"])
    with torch.no_grad():
        pred = model(b["points"], b["queries"])
    mse = coordinate_mse(pred.coords, b["target"], sym_rotations=b["sym"]).mean()
    assert float(out["coord_mse"].detach()) == pytest.approx(float(mse), rel=1e-4)
    if uncertainty == "none":
        assert float(out["loss"].detach()) == pytest.approx(float(mse), rel=1e-4)
    if uncertainty == "scalar":  # Eq. (adv) by hand: e^2 / sigma^2 + log sigma^2
        e2 = ((pred.coords - symmetric_target(pred.coords, b["target"], b["sym"])) ** 2).sum(-1)
        want = (e2 / pred.sigma**2 + torch.log(pred.sigma**2)).mean()
        assert float(out["loss"].detach()) == pytest.approx(float(want), rel=1e-4)
    out["loss"].backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_teacher_trains_and_reloads(mugs: TrainingSet, tmp_path: Path) -> None:
    st = TeacherStage(mugs, TINY, batch_size=2, num_queries=32)
    res = train(st, QUIET, tmp_path)
    assert res.steps == 2 and all(torch.isfinite(torch.tensor(v)) for v in res.last_losses.values())
    ckpt = tmp_path / "teacher" / "checkpoint.pt"
    field = load_field(ckpt)
    q = torch.randn(1, 10, 3)
    p = mugs.points[:1]
    with torch.no_grad():
        assert torch.allclose(field(p, q).coords, res.model.eval()(p, q).coords, atol=1e-6)
    # The same folder with another stage config: a clear refusal, nothing overwritten.
    other = TeacherStage(mugs, TINY, batch_size=2, num_queries=48)
    with pytest.raises(DataFormatError, match="another config.*num_queries"):
        train(other, QUIET, tmp_path)
    assert load_field(ckpt) is not None
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(ckpt.read_bytes()[:1000])
    with pytest.raises(DataFormatError, match="corrupt or truncated"):
        load_field(bad)


def test_load_field_refuses_a_non_field_checkpoint(tmp_path: Path) -> None:
    from pipspose.testing.toy_stage import ToyStage

    train(ToyStage(), dataclasses.replace(QUIET, max_steps=1), tmp_path)
    with pytest.raises(DataFormatError, match="not an implicit-field checkpoint"):
        load_field(tmp_path / "toy" / "checkpoint.pt")


def test_gcn3d_student_with_fake_pips_trains(mugs: TrainingSet, tmp_path: Path) -> None:
    cfg = TINY.replace(backbone="gcn3d", uncertainty="scalar")
    st = StudentStage(
        mugs,
        cfg,
        strategy="pips_s",
        batch_size=2,
        num_queries=16,
        pips=_fake_pips(mugs),
        rotation_augment=True,
    )
    res = train(st, QUIET, tmp_path)
    assert res.steps == 2 and load_field(tmp_path / "student" / "checkpoint.pt").cfg == cfg


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["tiny", "small", "cpu", "medium", "paper"])
def test_every_preset_trains_two_iterations(preset: str, mini_data: Path, tmp_path: Path) -> None:
    """The preset's networks, at their sizes, on a small batch (nerfstudio-style)."""
    cfg = run_preset(preset)
    n = max(cfg.field.min_points(), 256)
    data = load_training_set(mini_data, "train", "laptop", n, torch.Generator())
    for stage in (
        TeacherStage(data, cfg.field, batch_size=1, num_queries=64),
        StudentStage(data, cfg.student_field(), strategy="dense", batch_size=1, num_queries=64),
    ):
        res = train(stage, QUIET, tmp_path / preset)
        assert res.steps == 2 and torch.isfinite(torch.tensor(res.last_losses["loss"]))


def test_random_rotation_helper_is_a_rotation() -> None:
    R = random_rotations(3, torch.Generator().manual_seed(0))
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(3, 3, 3), atol=1e-5)
