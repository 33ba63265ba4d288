"""``--set KEY=VALUE``: every setting of a run config by a dotted path, parsed by its
annotated type, validated by the config, documented by the field docstrings."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipspose.cli import main
from pipspose.configs.field_presets import FieldConfig
from pipspose.configs.overrides import apply_overrides, parse_value, setting_rows
from pipspose.configs.run_presets import RUN_PRESETS, RunConfig, run_preset
from pipspose.errors import InputError


def test_nested_settings_of_every_type() -> None:
    cfg = apply_overrides(
        run_preset("cpu"),
        [
            "field.group=O",
            "student.max_steps=4000",
            "sampler.rho=0.2",
            "query_mix=0.4,0.3",
            "field.channels=8,16,16,32",
            "rotation_augment=yes",
            "teacher.grad_clip=none",
        ],
    )
    assert cfg.field.group == "O" and cfg.student.max_steps == 4000
    assert cfg.sampler.rho == 0.2 and cfg.query_mix == (0.4, 0.3)
    assert cfg.field.channels == (8, 16, 16, 32) and cfg.rotation_augment is True
    assert cfg.teacher.grad_clip is None
    # everything else is the preset's, and the result still round-trips
    assert cfg.replace(rotation_augment=False).teacher.max_steps == 8000
    assert RunConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("field.gruop=O", "no such setting; did you mean field.group"),
        ("n_points=abc", "expected a value of type int"),
        ("field.group=Z", "group must be one of"),
        ("noequals", "expects KEY=VALUE"),
        ("query_mix=0.1", "expected a value of type tuple"),
        ("rotation_augment=maybe", "expected a value of type bool"),
    ],
)
def test_bad_settings_say_what_is_wrong(item: str, message: str) -> None:
    with pytest.raises(InputError, match=message):
        apply_overrides(run_preset("tiny"), [item])


def test_every_leaf_setting_is_listed_with_its_docstring() -> None:
    rows = {r[0]: r for r in setting_rows(run_preset("cpu"))}
    assert rows["field.neighbors"][1:3] == ("int", "20")
    assert rows["field.neighbors"][3].startswith("K, the kNN receptive field")
    assert "student.max_steps" in rows and "sampler.rho" in rows
    # every RunConfig and FieldConfig field has a docstring
    missing = [k for k, r in rows.items() if not r[3]]
    assert missing == [], missing
    assert {k.split(".", 1)[1] for k in rows if k.startswith("field.")} == {
        f for f in FieldConfig.__dataclass_fields__
    }


def test_parse_value_optional_and_tuples() -> None:
    assert parse_value(int | None, "none", "k") is None
    assert parse_value(int | None, "3", "k") == 3
    assert parse_value(tuple[str, ...], "mug,bottle", "k") == ("mug", "bottle")


def test_train_settings_and_set_reach_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", "settings", "--preset", "tiny", "--set", "field.group=O"]) == 0
    out = capsys.readouterr().out
    assert any(line.split()[:3] == ["field.group", "str", "'O'"] for line in out.splitlines())
    seen: list[RunConfig] = []

    def fake(cfg: RunConfig, *a: object, **k: object) -> list[dict]:
        seen.append(cfg)
        return []

    monkeypatch.setattr("pipspose.runs.train.run_training", fake)
    argv = ["train", "teacher", "--preset", "tiny", "--data", str(tmp_path), "--out",
            str(tmp_path / "run"), "--set", "field.group=O", "--set", "teacher.max_steps=7"]  # fmt: skip
    assert main(argv) == 0
    assert seen[0].field.group == "O" and seen[0].teacher.max_steps == 7
    assert seen[0].student == RUN_PRESETS["tiny"].student
    assert main(["train", "teacher", "--preset", "tiny"]) == 2
    assert "needs --data and --out" in capsys.readouterr().err


def test_parse_settings_of_a_flat_dataclass() -> None:
    from pipspose.configs.overrides import parse_settings
    from pipspose.pose.estimator import EstimatorConfig

    got = parse_settings(EstimatorConfig, ["ransac_threshold=0.05", "queries=observed",
                                           "ransac_threshold=0.2"], "x")  # fmt: skip
    assert got == {"ransac_threshold": 0.2, "queries": "observed"}
    with pytest.raises(InputError, match="did you mean refine_iters"):
        parse_settings(EstimatorConfig, ["refine_iter=3"], "x")
    with pytest.raises(InputError, match="KEY=VALUE"):
        parse_settings(EstimatorConfig, ["refine_iters"], "x")
