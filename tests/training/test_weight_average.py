"""The trainer's weight average (``TrainerConfig.ema_decay``): the checkpoint's model is
the average of the raw weights (recomputed here by hand), the raw weights are kept for
resuming (an interrupted run resumes to the same bits), validation logs both, and a
run without averaging writes what it always wrote."""

from __future__ import annotations

import csv
from dataclasses import dataclass

import pytest
import torch

from pipspose.errors import InputError
from pipspose.testing.toy_stage import ToyStage
from pipspose.training.checkpoint import load_checkpoint
from pipspose.training.trainer import RAW_WEIGHTS_KEY, TrainerConfig, WeightAverage, train


def _cfg(**kw) -> TrainerConfig:
    base = dict(max_steps=12, lr=0.05, log_every=2, ckpt_every=4, seed=3, progress=False,
                tensorboard=False, ema_decay=0.8)  # fmt: skip
    base.update(kw)
    return TrainerConfig(**base)


def _flat(sd: dict) -> torch.Tensor:
    return torch.cat([v.flatten() for v in sd.values()])


def test_checkpoint_holds_the_average_of_the_raw_weights(tmp_path) -> None:
    seen: list[torch.Tensor] = []

    @dataclass
    class Spy(ToyStage):
        def loss_dict(self, model, batch, generator):
            seen.append(_flat(model.state_dict()).clone())  # weights before this step
            return super().loss_dict(model, batch, generator)

    res = train(Spy(), _cfg(), tmp_path)
    ck = load_checkpoint(tmp_path / "toy" / "checkpoint.pt")
    raw_final = _flat(ck.extra[RAW_WEIGHTS_KEY])
    after = [*seen[1:], raw_final]  # the weights after each of the 12 steps
    avg = seen[0]
    for t, w in enumerate(after, start=1):
        d = min(0.8, t / (9 + t))
        avg = d * avg + (1 - d) * w
    assert torch.allclose(_flat(ck.model), avg, atol=1e-6)
    assert not torch.allclose(_flat(ck.model), raw_final)
    assert torch.equal(_flat(res.model.state_dict()), _flat(ck.model))
    assert ck.extra["ema_updates"] == 12


def test_resume_is_bit_identical(tmp_path) -> None:
    train(ToyStage(), _cfg(), tmp_path / "a")
    train(ToyStage(), _cfg(max_steps=6), tmp_path / "b")
    train(ToyStage(), _cfg(), tmp_path / "b")
    a = load_checkpoint(tmp_path / "a" / "toy" / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "b" / "toy" / "checkpoint.pt")
    assert torch.equal(_flat(a.model), _flat(b.model))
    assert torch.equal(_flat(a.extra[RAW_WEIGHTS_KEY]), _flat(b.extra[RAW_WEIGHTS_KEY]))


def test_validation_logs_average_and_raw(tmp_path) -> None:
    @dataclass
    class Val(ToyStage):
        def validate(self, model):
            return {"w0": float(model.weight.flatten()[0])}

    train(Val(), _cfg(val_every=6), tmp_path)
    rows = list(csv.DictReader(open(tmp_path / "toy" / "log.csv")))
    names = {r["name"] for r in rows}
    assert {"val/w0", "val_raw/w0"} <= names
    ck = load_checkpoint(tmp_path / "toy" / "checkpoint.pt")
    last = {r["name"]: float(r["value"]) for r in rows if r["step"] == "12"}
    assert last["val/w0"] == pytest.approx(float(ck.model["weight"].flatten()[0]), abs=1e-6)
    raw = float(ck.extra[RAW_WEIGHTS_KEY]["weight"].flatten()[0])
    assert last["val_raw/w0"] == pytest.approx(raw, abs=1e-6)


def test_off_by_default_and_checked() -> None:
    assert TrainerConfig().ema_decay == 0.0
    assert "ema_decay" not in TrainerConfig().to_dict()  # older run folders compare equal
    with pytest.raises(InputError, match="ema_decay"):
        TrainerConfig(ema_decay=1.0)
    with pytest.raises(InputError, match="decay"):
        WeightAverage(torch.nn.Linear(1, 1), 0.0)


def test_without_average_the_checkpoint_is_the_raw_model(tmp_path) -> None:
    res = train(ToyStage(), _cfg(ema_decay=0.0), tmp_path)
    ck = load_checkpoint(tmp_path / "toy" / "checkpoint.pt")
    assert RAW_WEIGHTS_KEY not in ck.extra
    assert torch.equal(_flat(ck.model), _flat(res.model.state_dict()))


def test_the_average_validates_in_eval_mode(tmp_path) -> None:
    """Validating the average must not run batch norm on batch statistics or move its
    running statistics (it did before the fix: the average stayed in train mode)."""

    @dataclass
    class BnStage(ToyStage):
        def build_model(self) -> torch.nn.Module:
            return torch.nn.Sequential(torch.nn.Linear(self.width, 3), torch.nn.BatchNorm1d(3),
                                       torch.nn.Linear(3, 1))  # fmt: skip

        def validate(self, model):
            before = model[1].running_mean.clone()
            x = torch.randn(5, self.width, generator=torch.Generator().manual_seed(0)) * 50
            model(x)
            return {"moved": float((model[1].running_mean - before).abs().max()),
                    "training": float(model.training)}  # fmt: skip

    train(BnStage(), _cfg(val_every=6), tmp_path)
    rows = list(csv.DictReader(open(tmp_path / "toy" / "log.csv")))
    vals = {r["name"]: float(r["value"]) for r in rows if r["name"].startswith("val")}
    assert vals["val/moved"] == 0.0 and vals["val/training"] == 0.0
    assert vals["val_raw/moved"] == 0.0 and vals["val_raw/training"] == 0.0
