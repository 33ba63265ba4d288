"""BOP19 results CSV: lossless round trip, toolkit-compatible parsing, precise errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pipspose.errors import DataFormatError
from pipspose.evaluation.bop_results import (
    BOP_RESULTS_HEADER,
    BopEstimate,
    average_time_per_image,
    read_bop_results,
    write_bop_results,
)
from pipspose.geometry.rotations import random_rotations

ROW_R = "1 0 0 0 1 0 0 0 1"


def _estimates(n: int) -> list[BopEstimate]:
    R = random_rotations(n, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    rng = np.random.default_rng(3)
    return [
        BopEstimate(
            2,
            i // 2,
            1 + i % 3,
            float(rng.random()),
            R[i].numpy(),
            rng.normal(size=3) * 100 + [0, 0, 800],
            0.125 * (i // 2),
        )
        for i in range(n)
    ]


def test_round_trip_is_bit_exact(tmp_path: Path) -> None:
    ests = _estimates(9)
    p = tmp_path / "m_lmo-test.csv"
    write_bop_results(p, ests)
    assert p.read_text().splitlines()[0] == BOP_RESULTS_HEADER
    back = read_bop_results(p)
    assert len(back) == 9
    for a, b in zip(ests, back):
        assert (a.scene_id, a.im_id, a.obj_id, a.score, a.time) == (
            b.scene_id,
            b.im_id,
            b.obj_id,
            b.score,
            b.time,
        )
        np.testing.assert_array_equal(a.R, b.R)  # repr() round-trips float64 exactly
        np.testing.assert_array_equal(a.t, b.t)


def test_toolkit_style_file_without_header_and_with_blank_lines(tmp_path: Path) -> None:
    p = tmp_path / "r.csv"
    p.write_text(f"1,2,3,0.5,{ROW_R},1.5 -2 700.25,-1\n\n1,2,4,1e-3,{ROW_R},0 0 1,-1\n")
    r = read_bop_results(p)
    assert [(e.obj_id, e.score) for e in r] == [(3, 0.5), (4, 0.001)]
    np.testing.assert_array_equal(r[0].t, [1.5, -2.0, 700.25])
    assert average_time_per_image(r) == -1.0  # negative time = unknown


def test_average_time_counts_each_image_once() -> None:
    e = _estimates(6)  # images 0, 1, 2 with times 0, 0.125, 0.25 (two estimates each)
    assert average_time_per_image(e) == pytest.approx(0.125)


@pytest.mark.parametrize(
    ("row", "message"),
    [
        (f"1,2,3,0.5,{ROW_R},0 0 1", "line 3: has 6 comma-separated columns, expected 7"),
        (f"1,x,3,0.5,{ROW_R},0 0 1,1", "line 3, column im_id: expected an integer, got 'x'"),
        ("1,2,3,0.5,1 0 0 0 1 0 0 0,0 0 1,1", "line 3, column R: has 8 numbers, expected 9"),
        (f"1,2,3,0.5,{ROW_R},0 0,1", "line 3, column t: has 2 numbers, expected 3"),
        (f"1,2,3,high,{ROW_R},0 0 1,1", "line 3, column score: expected numbers, got 'high'"),
        (f"1,2,3,0.5,{ROW_R},0 nan 1,1", "line 3, column t: NaN or inf"),
        ("1,2,3,0.5,2 0 0 0 1 0 0 0 1,0 0 1,1", "line 3, column R: not a rotation"),
        (f"1,2,3,0.5,{ROW_R},0 0 1,7", "line 3, column time: 7.0 differs from 1.0"),
    ],
)
def test_malformed_rows_name_file_line_and_column(tmp_path: Path, row: str, message: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(f"{BOP_RESULTS_HEADER}\n1,2,9,0.9,{ROW_R},0 0 1,1\n{row}\n")
    with pytest.raises(DataFormatError) as info:
        read_bop_results(p)
    assert str(info.value).startswith(str(p))
    assert message in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match="results file not found"):
        read_bop_results(tmp_path / "none.csv")
