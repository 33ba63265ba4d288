"""``evaluation.nocs_map_report``: the table names its settings and excluded classes,
the JSON record is strict JSON (NaN -> null) and carries the same headline values."""

from __future__ import annotations

import json

from scipy.spatial.transform import Rotation

from pipspose.evaluation.nocs_map import compute_nocs_map
from pipspose.evaluation.nocs_map_report import format_table, result_to_json
from tests.evaluation.test_nocs_map import LAPTOP, SC, image, pose


def _result():
    R = Rotation.from_euler("xyz", [20, 30, 40], degrees=True).as_matrix()
    a = pose(R, (0.0, 0.0, 1.0))
    return compute_nocs_map([image([(LAPTOP, a, SC)], [(LAPTOP, a, SC, 0.9)])],
                            iou_variant="corrected")  # fmt: skip


def test_table_names_settings_and_exclusions() -> None:
    r = _result()
    text = format_table(r)
    assert "IoU variant: corrected" in text and "grid: spd" in text
    laptop = next(ln for ln in text.splitlines() if ln.startswith("laptop"))
    assert "1.0000" in laptop and laptop.split()[-2:] == ["1", "1"]
    assert "excluded from the mean (no ground truth): bottle" in text


def test_json_is_strict_and_matches_headline() -> None:
    r = _result()
    rec = result_to_json(r, "res.json")
    text = json.dumps(rec, allow_nan=False)  # raises on a NaN left in
    back = json.loads(text)
    assert back["settings"]["results"] == "res.json"
    assert back["headline"]["laptop"] == r.headline()["laptop"]
    assert back["num_gt"]["laptop"] == 1 and back["num_gt"]["mug"] == 0
    assert back["iou_ap"]["bottle"][0] is None  # no GT: NaN -> null
