"""The cpu preset's training recipe: point pools redrawn per step, near/inside dense
queries, the fixed input scale, the cosine schedule, wall-clock checkpoints and the
validation curves."""

from __future__ import annotations

import csv
import time
from pathlib import Path

import pytest
import torch

from pipspose.configs import field_preset
from pipspose.configs.run_presets import RunConfig, run_preset
from pipspose.data.queries import canonical_coordinates
from pipspose.errors import InputError
from pipspose.testing.toy_stage import ToyStage
from pipspose.training.augment import CloudAugment
from pipspose.training.data import TrainingSet, load_training_set
from pipspose.training.stages import TeacherStage
from pipspose.training.trainer import TrainerConfig, step_generator, train
from pipspose.training.validation import validation_metrics

VN = field_preset("tiny", backbone="vn", channels=(8, 8, 16), neighbors=6,
                  prop_channels=(16,), head_hidden=(32,))  # fmt: skip


@pytest.fixture(scope="module")
def pooled(mini_data: Path) -> TrainingSet:
    return load_training_set(
        mini_data, "train", "mug", 96, torch.Generator().manual_seed(0), pool_points=192
    )


def test_pool_is_kept_and_points_are_its_farthest_point_subset(pooled: TrainingSet) -> None:
    assert pooled.pool is not None and pooled.pool.shape[1] == 192
    assert pooled.points.shape[1] == 96
    for i in range(len(pooled)):
        pool = {tuple(r) for r in pooled.pool[i].tolist()}
        assert {tuple(r) for r in pooled.points[i].tolist()} <= pool


def test_augmented_batches_redraw_the_points_every_step(pooled: TrainingSet) -> None:
    st = TeacherStage(pooled, VN, batch_size=2, num_queries=32, augment=CloudAugment())
    a = st.batch(0, step_generator(0, 0), 0, 1)["points"]
    b = st.batch(1, step_generator(0, 1), 0, 1)["points"]
    again = st.batch(0, step_generator(0, 0), 0, 1)["points"]
    assert torch.equal(a, again) and a.shape == (2, 96, 3)
    assert not torch.equal(a, b)


def test_query_mix_puts_the_asked_shares_near_and_inside(pooled: TrainingSet) -> None:
    st = TeacherStage(pooled, VN, batch_size=4, num_queries=400, query_mix=(0.5, 0.25))
    g = step_generator(0, 3)
    idx = pooled.pick(4, torch.Generator().manual_seed(1))
    d = pooled.index(idx)
    q, target = st._queries(d, idx, g)
    assert q.shape == (4, 400, 3)
    assert torch.allclose(target, canonical_coordinates(q, d.R, d.t, d.s), atol=1e-5)
    half = (d.size / d.s[:, None])[:, None, :] / 2
    inside = (target.abs() <= half + 1e-5).all(-1).float().mean(1)
    # 25 % drawn inside the box, plus near-surface queries that fall inside it
    assert bool((inside >= 0.25).all()) and bool((inside < 0.9).all())
    uniform = TeacherStage(pooled, VN, batch_size=4, num_queries=400)
    qu, tu = uniform._queries(d, idx, step_generator(0, 3))
    assert float((tu.abs() <= half + 1e-5).all(-1).float().mean()) < float(inside.mean())


def test_bad_recipe_settings_are_refused(pooled: TrainingSet, mini_data: Path) -> None:
    with pytest.raises(InputError, match="query_mix"):
        TeacherStage(pooled, VN, query_mix=(0.8, 0.5))
    fixed = load_training_set(mini_data, "train", "mug", 96, torch.Generator())
    with pytest.raises(InputError, match="pool"):
        TeacherStage(fixed, VN, augment=CloudAugment())
    with pytest.raises(InputError, match="pool_points"):
        run_preset("cpu", pool_points=100)
    with pytest.raises(InputError, match="input_scale"):
        run_preset("cpu", input_scale="box")


def test_cpu_preset_round_trips_and_old_configs_read_as_before() -> None:
    cfg = run_preset("cpu")
    assert RunConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.augment() == CloudAugment(0.6, 0.08, 0.008, handle_symmetry=True)
    old = run_preset("tiny").to_dict()
    for k in ("pool_points", "query_mix", "input_scale", "coord_weight", "val_data",
              "handle_symmetry"):  # fmt: skip
        old.pop(k)
    assert RunConfig.from_dict(old) == run_preset("tiny")  # defaults = the old behaviour
    # a field config written before input_scale existed is the same config
    assert "input_scale" not in field_preset("tiny").to_dict()
    assert field_preset("tiny", input_scale=0.5).to_dict()["input_scale"] == 0.5


def test_cosine_schedule_is_a_pure_function_of_the_step() -> None:
    cfg = TrainerConfig(max_steps=200, lr=2e-3, lr_schedule="cosine", warmup_steps=20)
    rates = [cfg.lr_at(s) for s in range(200)]
    assert rates[0] == pytest.approx(1e-4) and max(rates) == pytest.approx(2e-3)
    assert all(a >= b - 1e-12 for a, b in zip(rates[20:], rates[21:]))  # decays after warm-up
    assert rates[-1] == pytest.approx(2e-3 * cfg.min_lr_ratio)
    assert TrainerConfig(lr=1e-3).lr_at(57) == 1e-3
    with pytest.raises(InputError):
        TrainerConfig(lr_schedule="step")


def test_resumed_cosine_run_equals_the_uninterrupted_one(tmp_path: Path) -> None:
    kw = dict(lr=0.05, lr_schedule="cosine", warmup_steps=3, log_every=2, ckpt_every=5,
              seed=1, progress=False, tensorboard=False)  # fmt: skip
    cfg = TrainerConfig(max_steps=20, **kw)
    full = train(ToyStage(), cfg, tmp_path / "a")

    def interrupt(step: int, _: dict) -> None:
        if step == 12:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(ToyStage(), cfg, tmp_path / "b", on_step=interrupt)
    res = train(ToyStage(), cfg, tmp_path / "b")
    w = lambda m: torch.cat([p.detach().flatten() for p in m.parameters()])  # noqa: E731
    assert res.resumed_from == 10 and torch.equal(w(full.model), w(res.model))


class _SlowToy(ToyStage):
    def loss_dict(self, model, batch, generator):  # type: ignore[no-untyped-def]
        time.sleep(0.06)
        return super().loss_dict(model, batch, generator)


def test_wall_clock_checkpoints_bound_the_lost_work(tmp_path: Path) -> None:
    saved: list[int] = []
    import pipspose.training.trainer as trainer_mod

    real = trainer_mod.save_checkpoint

    def spy(path, **kw):  # type: ignore[no-untyped-def]
        saved.append(kw["step"])
        real(path, **kw)

    trainer_mod.save_checkpoint = spy
    try:
        cfg = TrainerConfig(max_steps=12, ckpt_every=1000, ckpt_every_s=0.2, progress=False,
                            tensorboard=False, log_every=4)  # fmt: skip
        train(_SlowToy(), cfg, tmp_path)
    finally:
        trainer_mod.save_checkpoint = real
    assert saved[-1] == 12 and len(saved) >= 3  # by the clock, not only at the end


class _PerfectField(torch.nn.Module):
    """Returns the ground-truth canonical coordinates of the data it was built for."""

    def __init__(self, data: TrainingSet, noise: float = 0.0) -> None:
        super().__init__()
        self.data, self.noise = data, noise

    def forward(self, points, queries):  # type: ignore[no-untyped-def]
        # find each batch row's object by its points
        rows = [int((self.data.points - p).abs().sum((1, 2)).argmin()) for p in points]
        d = self.data.index(torch.tensor(rows))
        x = canonical_coordinates(queries, d.R, d.t, d.s)
        g = torch.Generator().manual_seed(0)
        return type("Out", (), {"coords": x + self.noise * torch.randn(x.shape, generator=g)})


def test_validation_of_a_perfect_field_is_exact_and_noise_shows(pooled: TrainingSet) -> None:
    data = pooled
    good = validation_metrics(_PerfectField(data), data)
    assert good["coord_rms"] < 1e-6 and good["5deg5cm"] == 1.0 and good["deg_median"] < 0.1
    noisy = validation_metrics(_PerfectField(data, 0.05), data, pose=False)
    assert noisy["coord_rms"] == pytest.approx(0.05 * 3**0.5, rel=0.15)


def test_teacher_logs_validation_curves(pooled: TrainingSet, tmp_path: Path) -> None:
    st = TeacherStage(pooled, VN.replace(input_scale=0.5), batch_size=2, num_queries=32,
                      augment=CloudAugment(0.5, 0.2, 0.004), query_mix=(0.5, 0.25),
                      val_data={"test_x": pooled})  # fmt: skip
    cfg = TrainerConfig(max_steps=4, val_every=2, log_every=2, ckpt_every=4, progress=False,
                        tensorboard=False)  # fmt: skip
    train(st, cfg, tmp_path)
    rows = list(csv.DictReader((tmp_path / "teacher" / "log.csv").open()))
    names = {r["name"] for r in rows}
    assert {"val/test_x/coord_rms", "val/test_x/5deg5cm", "val/coord_rms", "cpu_s", "lr"} <= names
    steps = sorted({int(r["step"]) for r in rows if r["name"] == "val/coord_rms"})
    assert steps == [2, 4]
