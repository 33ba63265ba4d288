"""``pipspose eval bop``: end to end on the fixture dataset, with the real mesh renderer."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipspose.cli import main
from tests.evaluation.data.bop_fixture import build_dataset

FROZEN_CSV = Path(__file__).parent / "data" / "bop_results_frozen.csv"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_dataset(tmp_path_factory.mktemp("bopcli") / "tiny", with_targets=False)


def test_eval_bop_prints_and_writes_json(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "scores" / "bop.json"
    targets = tmp_path / "targets.json"
    targets.write_text(
        json.dumps(
            [
                {"scene_id": 1, "im_id": 0, "obj_id": 1, "inst_count": 1},
                {"scene_id": 1, "im_id": 0, "obj_id": 2, "inst_count": 1},
                {"scene_id": 1, "im_id": 1, "obj_id": 1, "inst_count": 1},
                {"scene_id": 1, "im_id": 1, "obj_id": 2, "inst_count": 2},
            ]
        )
    )
    argv = ["eval", "bop", "--dataset", str(dataset), "--results", str(FROZEN_CSV)]
    assert main([*argv, "--targets", str(targets), "--json-out", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.splitlines()[0].startswith("AR ") and "AR_MSSD 0.6600" in text
    res = json.loads(out.read_text())
    # MSSD and MSPD do not render: the frozen numbers hold exactly. VSD renders the PLY
    # meshes (a 32-sided cylinder, not the analytic one), so it is only close to 0.778.
    assert res["AR_MSSD"] == pytest.approx(0.66, abs=1e-15)
    assert res["AR_MSPD"] == pytest.approx(0.78, abs=1e-15)
    assert abs(res["AR_VSD"] - 0.778) < 0.03
    assert res["AR"] == pytest.approx((res["AR_VSD"] + 0.66 + 0.78) / 3)
    assert len(res["recalls_vsd"]) == 10 and len(res["recalls_vsd"][0]) == 10
    assert res["n_targets"] == 5 and res["mspd_thresholds_px"][-1] == 50.0
    assert [p.name for p in out.parent.iterdir()] == ["bop.json"]  # atomic, no temp left
    # Without --targets (and without test_targets_bop19.json) the targets come from
    # scene_gt_info (visib_fract >= 0.1): the same five.
    assert main(argv) == 0
    assert "targets 5 " in capsys.readouterr().out


def test_user_errors_exit_2_with_one_line(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n1,0,1,0.5,1 0 0,0 0 1,1\n")
    assert main(["eval", "bop", "--dataset", str(dataset), "--results", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "line 2, column R: has 3 numbers, expected 9" in err[0]
    empty = tmp_path / "empty_dataset"
    empty.mkdir()
    assert main(["eval", "bop", "--dataset", str(empty), "--results", str(FROZEN_CSV)]) == 2
    err = capsys.readouterr().err
    assert f"{empty / 'test'}: no BOP scenes" in err and "found an empty folder" in err
