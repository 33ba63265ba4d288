import dataclasses
import json

import pytest

from pipspose.configs import FIELD_PRESETS, FieldConfig, field_preset
from pipspose.errors import InputError


def test_presets_have_the_documented_sizes():
    paper = field_preset("paper")
    assert (paper.num_points, paper.neighbors, paper.num_support, paper.group) == (
        1024,
        10,
        13,
        "I",
    )
    cpu = field_preset("medium")
    assert cpu.level_sizes(cpu.num_points) == (512, 128, 32)
    assert (cpu.num_support, cpu.group) == (7, "I")
    assert set(FIELD_PRESETS) == {"tiny", "vn", "medium", "paper"}
    for cfg in FIELD_PRESETS.values():
        assert cfg.min_points() <= cfg.num_points
        assert cfg.rgb_dim == 0  # RGB is off unless asked for


def test_min_points_keeps_k_plus_one_points_at_the_coarsest_level():
    cfg = FieldConfig(neighbors=10, pool_ratio=4)
    n = cfg.min_points()
    assert cfg.level_sizes(n)[2] == 11
    assert cfg.level_sizes(n - 1)[2] == 10


def test_round_trip_through_json():
    cfg = field_preset("tiny", uncertainty="scalar", sdf=True, rgb_dim=16)
    again = FieldConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg


def test_every_field_has_a_docstring_in_the_source():
    import inspect

    src = inspect.getsource(FieldConfig)
    for f in dataclasses.fields(FieldConfig):
        after = src.split(f"\n    {f.name}:", 1)[1]
        assert after.split("\n", 2)[1].strip().startswith('"""'), f.name


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        (dict(backbone="pointnet"), "backbone"),
        (dict(uncertainty="diag"), "uncertainty"),
        (dict(group="D4"), "group"),
        (dict(channels=(8, 8, 8)), "channels"),
        (dict(pool_ratio=1), "pool_ratio"),
        (dict(tau=0.0), "tau"),
        (dict(sigma_eps=-1.0), "sigma_eps"),
        (dict(rgb_dim=-2), "rgb_dim"),
        (dict(conv_impl="cuda"), "conv_impl"),
        (dict(num_points=100, neighbors=10), "num_points=100 is too small"),
    ],
)
def test_bad_values_are_rejected(changes, match):
    with pytest.raises(InputError, match=match):
        field_preset("medium", **changes)


def test_unknown_names_and_keys():
    with pytest.raises(InputError, match="unknown field preset 'huge'"):
        field_preset("huge")
    with pytest.raises(InputError, match="unknown FieldConfig keys"):
        FieldConfig.from_dict({"chanels": [1, 2]})
