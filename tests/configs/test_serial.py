"""The one serialisation of the config dataclasses (``configs/serial.py``): round trips
through JSON, the later-added keys left out at their defaults, unknown keys refused."""

from __future__ import annotations

import json

import pytest

from pipspose.configs.field_presets import FIELD_PRESETS, FieldConfig
from pipspose.configs.run_presets import RUN_PRESETS, RunConfig
from pipspose.configs.sampler_presets import SAMPLER_PRESETS, SamplerConfig
from pipspose.configs.trainer_config import TrainerConfig
from pipspose.errors import InputError


@pytest.mark.parametrize(
    ("cls", "presets"),
    [(RunConfig, RUN_PRESETS), (FieldConfig, FIELD_PRESETS), (SamplerConfig, SAMPLER_PRESETS)],
)
def test_every_preset_round_trips_through_json(cls: type, presets: dict) -> None:
    for name, cfg in presets.items():
        d = json.loads(json.dumps(cfg.to_dict()))
        assert cls.from_dict(d) == cfg, name
        assert cls.from_dict(d).to_dict() == d, name


def test_later_keys_appear_only_off_their_default() -> None:
    base = FIELD_PRESETS["tiny"]
    assert "input_scale" not in base.to_dict() and "global_context" not in base.to_dict()
    d = base.replace(input_scale=0.5, global_context=True).to_dict()
    assert d["input_scale"] == 0.5 and d["global_context"] is True
    assert FIELD_PRESETS["vn"].to_dict()["global_context"] is True


def test_nested_configs_are_typed_again() -> None:
    d = RUN_PRESETS["cpu"].to_dict()
    assert isinstance(d["field"]["channels"], list) and isinstance(d["teacher"], dict)
    cfg = RunConfig.from_dict(d)
    assert isinstance(cfg.field, FieldConfig) and isinstance(cfg.teacher, TrainerConfig)
    assert cfg.field.channels == tuple(d["field"]["channels"])
    assert cfg.query_mix == tuple(d["query_mix"])


@pytest.mark.parametrize("cls", [RunConfig, FieldConfig, SamplerConfig, TrainerConfig])
def test_unknown_keys_are_refused_by_name(cls: type) -> None:
    with pytest.raises(InputError, match=rf"unknown {cls.__name__} keys \['bogus'\]"):
        cls.from_dict({"bogus": 1})
    with pytest.raises(InputError, match="unknown TrainerConfig keys"):
        RunConfig.from_dict({"teacher": {"max_step": 3}})
