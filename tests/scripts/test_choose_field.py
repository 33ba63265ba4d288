"""``scripts/choose_field.py``: the validation rule and the file it writes."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

from pipspose.pretrained import FIELD_CHOICE, default_field
from pipspose.testing.mini_run import make_mini_data
from tests.pretrained.test_pretrained import _teacher_run

_PATH = Path(__file__).parents[2] / "scripts" / "choose_field.py"
spec = importlib.util.spec_from_file_location("choose_field", _PATH)
assert spec is not None and spec.loader is not None
cf = importlib.util.module_from_spec(spec)
spec.loader.exec_module(cf)


def test_ties_go_to_the_student_and_a_worse_student_loses() -> None:
    tie = cf.decide({"acc_5deg5cm": 0.5}, {"acc_5deg5cm": 0.5}, "student", "D")
    assert tie["field"] == "student" and ">=" in tie["reason"]
    worse = cf.decide({"acc_5deg5cm": 0.4}, {"acc_5deg5cm": 0.5}, "student", "D")
    assert worse["field"] == "teacher" and worse["validation"]["student"]["acc_5deg5cm"] == 0.4


def test_main_scores_both_fields_and_writes_the_choice(tmp_path: Path) -> None:
    data = make_mini_data(tmp_path / "val")
    run = _teacher_run(tmp_path / "run", cats=("mug",))
    shutil.copytree(run / "mug" / "teacher", run / "mug" / "student")  # same weights: a tie
    assert cf.main([str(run), str(data), "mug"]) == 0
    rec = json.loads((run / "mug" / FIELD_CHOICE).read_text())
    s, t = (rec["validation"][k]["acc_5deg5cm"] for k in ("student", "teacher"))
    assert s == t and rec["field"] == "student" and str(data) in rec["reason"]
    assert default_field(run, "mug") == "student"
