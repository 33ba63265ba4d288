"""``scripts/errors_by_elevation.py``: the elevation of a known camera, the flip
angle, and the per-band table from an eval JSON."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).parents[2] / "scripts" / "errors_by_elevation.py"
spec = importlib.util.spec_from_file_location("errors_by_elevation", _PATH)
assert spec is not None and spec.loader is not None
ebe = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ebe)


def pose_at(elev_deg: float, scale: float = 1.0) -> np.ndarray:
    """An object 2 m in front of the camera whose up axis leans to the camera."""
    e = math.radians(elev_deg)
    x = np.array([1.0, 0.0, 0.0])
    y = np.array([0.0, -math.cos(e), -math.sin(e)])
    M = np.eye(4)
    M[:3, :3] = scale * np.stack([x, y, np.cross(x, y)], axis=1)
    M[:3, 3] = (0.0, 0.0, 2.0)
    return M


@pytest.mark.parametrize("elev", [-20.0, 0.0, 35.0, 80.0])
def test_elevation_of_a_known_camera(elev: float) -> None:
    assert ebe.elevation_deg(pose_at(elev, scale=0.7)) == pytest.approx(elev, abs=1e-9)


def test_flip_and_axis_errors() -> None:
    G = pose_at(30.0)
    flip = G.copy()
    flip[:3, :3] = G[:3, :3] @ np.diag([-1.0, 1.0, -1.0])  # half-turn about the up axis
    assert ebe.rotation_error_deg(flip, G, axis_only=False) == pytest.approx(180.0)
    assert ebe.rotation_error_deg(flip, G, axis_only=True) == pytest.approx(0.0, abs=1e-6)


def table_lines(tmp_path: Path, capsys: pytest.CaptureFixture[str], objs: list[dict],
                *args: str) -> list[str]:  # fmt: skip
    """The script's table for these objects, one string per line."""
    path = tmp_path / "eval.json"
    path.write_text(json.dumps({"objects": objs}))
    assert ebe.main([str(path), *args]) == 0
    return capsys.readouterr().out.splitlines()


def test_band_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    objs = []
    for elev, ok in ((-15.0, False), (-12.0, True), (30.0, True)):
        G = pose_at(elev)
        P = G.copy()
        if not ok:
            P[:3, :3] = G[:3, :3] @ np.diag([-1.0, 1.0, -1.0])
        objs.append({"split": "s", "category": "mug", "M_gt": G.tolist(), "M_pred": P.tolist(),
                     "coord_rms": 0.5 if not ok else 0.01})  # fmt: skip
    lines = table_lines(tmp_path, capsys, objs, "--split", "s")
    assert "| mug | [-90, -10) | 2 | 0.50 | 1 | 0.0 | 0.255 |" in lines
    assert "| mug | [10, 60) | 1 | 1.00 | 0 | 0.0 | 0.010 |" in lines


def test_handle_table_reads_each_frames_flag_and_scores_hidden_as_symmetric(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    G = pose_at(30.0)
    turned = G.copy()
    turned[:3, :3] = G[:3, :3] @ np.diag([-1.0, 1.0, -1.0])  # half-turn about y
    turned[:3, 3] += (0.0, 0.0, 0.08)  # 8 cm off
    objs = []
    for k, (hv, P) in enumerate(((1, turned), (0, turned), (0, G))):
        frame = tmp_path / f"{k:04d}"
        frame.with_name(frame.name + "_gt.json").write_text(
            json.dumps({"inst_ids": [3], "gt_handle_visibility": [hv]})
        )
        objs.append({"split": "test_noise", "category": "mug", "source": f"{frame}#inst3",
                     "M_gt": G.tolist(), "M_pred": P.tolist(), "coord_rms": 0.1 * k})  # fmt: skip
    lines = table_lines(tmp_path, capsys, objs, "--by", "handle")
    assert "| mug | test_noise, visible | 1 | 0.00 | 1 | 8.0 | 0.000 |" in lines
    # hidden: the half-turn about y costs no rotation, the 8 cm still count
    assert "| mug | test_noise, hidden | 2 | 0.50 | 0 | 4.0 | 0.150 |" in lines
