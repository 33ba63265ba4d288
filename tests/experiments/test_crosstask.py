"""``pipspose experiment crosstask`` (:mod:`pipspose.experiments.crosstask`)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import trimesh

from pipspose.data.sdf import chamfer_distance, sample_surface
from pipspose.experiments import crosstask


class _SphereField(torch.nn.Module):
    """SDF of a sphere of radius ``r`` around the cloud mean (canonical = metres here)."""

    def __init__(self, r: float) -> None:
        super().__init__()
        self.r = r
        self.w = torch.nn.Parameter(torch.zeros(1, dtype=torch.float64))

    def forward(self, points, queries, rgb=None):
        c = points.mean(1, keepdim=True)
        return SimpleNamespace(sdf=(queries - c).norm(dim=-1) - self.r + 0 * self.w)


def test_reconstruct_recovers_a_sphere_in_the_camera_frame():
    pytest.importorskip("skimage")
    pts = np.random.default_rng(0).normal(size=(200, 3)) * 0.01 + np.array([0.2, 0.0, 1.5])
    v, f = crosstask.reconstruct(_SphereField(0.3), pts, diagonal=0.5, res=24, level=0.0)
    c = pts.mean(0)
    assert np.abs(np.linalg.norm(v - c, axis=1) - 0.3).max() < 0.01
    # default: the level set half a grid step out
    v2, _ = crosstask.reconstruct(_SphereField(0.3), pts, diagonal=0.5, res=24)
    assert np.linalg.norm(v2 - c, axis=1).mean() == pytest.approx(0.3 + 1 / 23, abs=0.01)
    sph = trimesh.creation.icosphere(3, radius=0.3)
    cd = chamfer_distance(
        sample_surface(v, f, 1000), sample_surface(sph.vertices + c, sph.faces, 1000)
    )
    assert cd < 0.02


def test_read_curve_picks_one_scalar(tmp_path: Path):
    p = tmp_path / "log.csv"
    p.write_text(
        "step,name,value\n5,loss,1.0\n5,eval_sdf_l1,0.3\n10,loss,0.5\n10,eval_sdf_l1,0.2\n"
    )
    assert crosstask.read_curve(p) == ([5, 10], [0.3, 0.2])
    assert crosstask.read_curve(p, "loss") == ([5, 10], [1.0, 0.5])


@pytest.mark.slow
def test_end_to_end_tiny(tmp_path):
    from pipspose.cli import main

    # Two seeds: part (b) of seed 1 once trained on the NOCS data of seed 1 while its base
    # run had seed 0's, and failed (reported as "(b) not run").
    rc = main(["experiment", "crosstask", "--preset", "tiny", "--max-steps", "2", "--seeds",
               "2", "--work", str(tmp_path / "w"), "--out", str(tmp_path / "o")])  # fmt: skip
    assert rc == 0
    md = (tmp_path / "o" / "crosstask.md").read_text()
    assert "PIPS-C" in md and (tmp_path / "o" / "crosstask_curves.png").is_file()
    assert "(b) not run" not in md and "PIPS_CAT" in md
