"""Tests of the PIPS mechanics report (``pipspose inspect``) on a ``--max-steps 2`` run of
the mini dataset: keys and ranges, and the stability comparison on real voxel subsets
with the teacher's Sigma from the run's pseudo ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from pipspose.analysis.mechanics import (
    MechanicsConfig,
    format_mechanics,
    run_mechanics,
    summarize_records,
)
from pipspose.cli import main
from pipspose.errors import DataFormatError, InputError
from pipspose.runs.train import run_training
from pipspose.training.data import load_training_set
from pipspose.training.pseudo_gt import load_pseudo_gt
from pipspose.training.sampler_stage import load_sampler
from pipspose.training.selection import random_subset_masks, selection_records, subset_stability
from tests.training.conftest import make_mini_dataset, small_run_config

SPLIT = "test_holdout_pose"


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    data = make_mini_dataset(tmp_path_factory.mktemp("mech_data"))
    out = tmp_path_factory.mktemp("mech_run") / "run"
    run_training(small_run_config(data, categories=("laptop",)), "all", out, progress=False)
    return out


def _train_set(run: Path):  # the run's training objects, loaded as in training
    from pipspose.configs.run_presets import RunConfig

    rc = RunConfig.from_dict(json.loads((run / "run_config.json").read_text()))
    return load_training_set(
        rc.data, rc.train_split, "laptop", rc.n_points, torch.Generator().manual_seed(rc.seed)
    )


def test_run_mechanics_keys_and_ranges(run: Path, capsys: pytest.CaptureFixture) -> None:
    out = run.parent / "mech.json"
    assert main(["inspect", str(run), "--split", SPLIT, "--json-out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "pseudo GT positive" in printed and "train" in printed and SPLIT in printed
    res = json.loads(out.read_text())
    assert res["rho"] == 0.1 and res["num_random"] == 20
    e = res["categories"]["laptop"]
    p = e["pseudo_gt"]
    assert p["objects"] == 4
    for k in ("query_positive_fraction", "voxel_positive_fraction"):
        assert 0.0 <= p[k] <= 1.0
    assert set(e["splits"]) == {"train", SPLIT, "test"}
    for name, s in e["splits"].items():
        assert s["objects"] >= 1, name
        voxels = json.loads((run / "run_config.json").read_text())["sampler"]["h"] ** 3
        assert 0 <= s["n_s_mean"] <= s["n_c_mean"] <= voxels
        assert s["n_c_std"] >= 0 and s["n_s_std"] >= 0
        assert s["ratio_mean"] is None or 0.0 <= s["ratio_mean"] <= 1.0
        assert s["ratio_tolerance"] == pytest.approx([0.05, 0.15])
        assert 0.0 <= s["c_accuracy"] <= 1.0
        assert s["fallback_pips_c"] + s["fallback_top_c"] <= s["objects"]
        st = s["stability"]
        assert 0 <= st["objects_compared"] <= s["objects"]
        for k in ("min_eig_selected_mean", "min_eig_random_mean"):
            assert st[k] is None or -1e-6 <= st[k] <= 1 + 1e-6
    assert e["splits"]["test"]["objects"] == e["splits"][SPLIT]["objects"]
    assert 0.0 <= e["splits"][SPLIT]["pseudo_gt_voxel_positive_fraction"] <= 1.0


def _grid_masks(h: int) -> dict[str, torch.Tensor]:
    i, j, k = torch.meshgrid(torch.arange(h), torch.arange(h), torch.arange(h), indexing="ij")
    i, j, k = i.flatten(), j.flatten(), k.flatten()  # flat index = (i * h + j) * h + k
    return {
        "collinear": (i == h // 2) & (j == h // 2),
        "planar": k == h // 2,  # one layer of voxels: h^2 points in a plane
        "spread": (i + j + k) % h == 0,  # h^2 points through the whole cube
    }


def test_planar_and_collinear_subsets_score_worse_than_spread(run: Path) -> None:
    pgt = load_pseudo_gt(run / "laptop" / "pseudo_gt.pt")
    h = pgt.meta["h"]
    m = _grid_masks(h)
    assert int(m["planar"].sum()) == int(m["spread"].sum()) == h * h
    S = len(pgt)
    eig, loss = {}, {}
    for name, mask in m.items():  # every object, its own voxels and the teacher's Sigma
        eig[name], loss[name] = subset_stability(
            pgt.stab_points, pgt.std, pgt.axes, mask.expand(S, -1)
        )
    assert (eig["collinear"] < 1e-3).all()  # rotation about the line is free
    assert (eig["planar"] < eig["spread"]).all() and (loss["planar"] > loss["spread"]).all()
    assert (loss["collinear"] > loss["planar"]).all()
    assert (eig["spread"] <= 1 + 1e-5).all() and (loss["spread"] >= 6 / torch.e - 1e-5).all()


def test_random_subset_masks() -> None:
    cand = torch.zeros(64, dtype=torch.bool)
    cand[::3] = True
    masks = random_subset_masks(cand, 5, 20, torch.Generator().manual_seed(0))
    assert masks.shape == (20, 64) and (masks.sum(-1) == 5).all()
    assert not (masks & ~cand).any()
    assert len({tuple(r.nonzero()[:, 0].tolist()) for r in masks}) > 10
    with pytest.raises(InputError, match="subset size 30"):
        random_subset_masks(cand, 30, 1, torch.Generator())


def test_records_of_forced_selections(run: Path) -> None:
    pgt = load_pseudo_gt(run / "laptop" / "pseudo_gt.pt")
    data = _train_set(run)
    net = load_sampler(run / "laptop" / "sampler" / "checkpoint.pt")
    with torch.no_grad():
        net.head_c.bias.copy_(torch.tensor([0.0, 50.0]))  # every voxel in P_C
        net.gate[-1].bias.fill_(50.0)  # and in P_S
    r = selection_records(net, data, pgt, torch.Generator().manual_seed(0), num_random=3)
    V = net.cfg.h**3  # every voxel of the grid
    assert (r["n_c"] == V).all() and (r["n_s"] == V).all() and (r["source"] == 0).all()
    # a random subset of all of P_C is P_C itself: equal stability
    assert torch.allclose(r["eig_sel"], r["eig_rand"], rtol=1e-4)
    assert torch.allclose(r["loss_sel"], r["loss_rand"], rtol=1e-4)
    s = summarize_records(r, rho=0.1, tol=0.5)
    assert s["ratio_mean"] == 1.0 and s["ratio_within_tolerance"] is False
    assert s["stability"]["objects_compared"] == len(data)
    with torch.no_grad():
        net.gate[-1].bias.fill_(-50.0)  # nothing selected: no comparison, fallbacks
    r = selection_records(net, data, pgt, torch.Generator().manual_seed(0), num_random=3)
    s = summarize_records(r, rho=0.1, tol=0.5)
    assert s["n_s_mean"] == 0.0 and s["fallback_pips_c"] == len(data)
    assert s["stability"]["objects_compared"] == 0
    assert s["stability"]["min_eig_selected_mean"] is None
    assert "train" in format_mechanics(
        {
            "ratio_tolerance": 0.5,
            "rho": 0.1,
            "h": 8,
            "num_random": 3,
            "categories": {
                "laptop": {
                    "pseudo_gt": {
                        "query_positive_fraction": 0.1,
                        "voxel_positive_fraction": 0.1,
                        "positive_voxels_per_object_mean": 1.0,
                        "positive_voxels_per_object_std": 0.0,
                        "omega": 0.5,
                        "omega_mode": "median",
                    },
                    "splits": {"train": s},
                }
            },
        }
    )


def test_refusals(run: Path, tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match="no run_config.json"):
        run_mechanics(tmp_path)
    with pytest.raises(InputError, match="num_random"):
        MechanicsConfig(num_random=0)
