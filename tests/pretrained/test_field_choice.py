"""``field_choice.json``: which field a command uses per category when none is named
(the shipped run: the PIPS-S student only where validation says it is as accurate)."""

from __future__ import annotations

import json
import shutil

import pytest

from pipspose.errors import DataFormatError
from pipspose.pose.estimator import PoseEstimator
from pipspose.pretrained import FIELD_CHOICE, default_field, export_run, field_choice
from pipspose.runs.evaluate import load_estimators
from tests.pretrained.test_pretrained import _teacher_run


def _two_field_run(tmp_path):
    """Two categories, each with a teacher and a dense-strategy "student" field."""
    run = _teacher_run(tmp_path / "run", cats=("mug", "bottle"))
    for c in ("mug", "bottle"):
        shutil.copytree(run / c / "teacher", run / c / "student")
    return run


def test_the_choice_file_picks_the_field_per_category(tmp_path) -> None:
    run = _two_field_run(tmp_path)
    assert default_field(run) == "student" and default_field(run, "mug") == "student"
    (run / "mug" / FIELD_CHOICE).write_text(json.dumps({"field": "teacher", "reason": "r"}))
    assert default_field(run, "mug") == "teacher" and default_field(run, "bottle") == "student"
    assert field_choice(run, "mug")["reason"] == "r" and field_choice(run, "bottle") is None
    assert PoseEstimator.from_run(run, category="mug").field_name == "teacher"
    assert PoseEstimator.from_run(run, category="mug", student="student").field_name == "student"
    ests = load_estimators(run, None, "cpu", None)
    assert {c: e.field_name for c, e in ests.items()} == {"bottle": "student", "mug": "teacher"}
    assert {e.field_name for e in load_estimators(run, None, "cpu", "student").values()} == {
        "student"
    }
    out = tmp_path / "exported"
    export_run(run, out, ["mug", "bottle"], ["teacher", "student"])
    assert default_field(out, "mug") == "teacher"  # the choice travels with the weights


@pytest.mark.parametrize(
    "text, match",
    [("{not json", "unreadable field choice"), ('{"reason": "x"}', "unreadable field choice"),
     ('{"field": "field_dense"}', "'field_dense' is not a trained field")],
)  # fmt: skip
def test_a_bad_choice_file_names_itself(tmp_path, text, match) -> None:
    run = _two_field_run(tmp_path)
    (run / "mug" / FIELD_CHOICE).write_text(text)
    with pytest.raises(DataFormatError, match=match) as err:
        default_field(run, "mug")
    assert FIELD_CHOICE in str(err.value)
