"""A student is queried at the P_S points of the sampler it was trained on: the
w/o-PIPS-C ablation's student (strategy ``pips_s_no_c``) loads ``sampler_no_c/``,
every other PIPS student ``sampler/`` (it loaded ``sampler/`` for every student)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pipspose.configs import field_preset
from pipspose.errors import DataFormatError
from pipspose.models.field import ImplicitField
from pipspose.models.sampler import PipsNet, sampler_preset
from pipspose.pose.estimator import PoseEstimator, sampler_path
from pipspose.testing import N_POINTS, make_random_run
from pipspose.training.checkpoint import save_checkpoint


def _add_no_c(run: Path) -> None:
    """``field_pips_s_no_c`` (stage strategy ``pips_s_no_c``) and its own sampler."""
    torch.manual_seed(1)
    fcfg = field_preset("tiny")
    scfg = sampler_preset("tiny", use_pips_c=False).replace(grid_diagonal=1.0)
    data = {"category": "mug", "num_objects": 2, "num_points": N_POINTS, "diagonal": 1.0}
    stage = {"kind": "field", "field": fcfg.to_dict(), "data": data, "strategy": "pips_s_no_c"}
    save_checkpoint(run / "mug" / "field_pips_s_no_c" / "checkpoint.pt",
                    model=ImplicitField(fcfg).state_dict(), step=2, config={"stage": stage})  # fmt: skip
    save_checkpoint(run / "mug" / "sampler_no_c" / "checkpoint.pt",
                    model=PipsNet(scfg).state_dict(), step=2,
                    config={"stage": {"sampler": scfg.to_dict()}})  # fmt: skip


def test_no_c_student_uses_its_own_sampler(tmp_path: Path) -> None:
    run = make_random_run(tmp_path / "run")
    _add_no_c(run)
    full = PoseEstimator.from_run(run)
    no_c = PoseEstimator.from_run(run, student="field_pips_s_no_c")
    assert full.sampler.cfg.use_pips_c and not no_c.sampler.cfg.use_pips_c
    w_full = next(iter(full.sampler.state_dict().values()))
    w_no_c = next(iter(no_c.sampler.state_dict().values()))
    assert not torch.equal(w_full, w_no_c)  # another network, not the same one reconfigured
    assert sampler_path(run / "mug", {"strategy": "pips_s"}).parent.name == "sampler"
    assert sampler_path(run / "mug", {}).parent.name == "sampler"


def test_missing_no_c_sampler_is_named(tmp_path: Path) -> None:
    run = make_random_run(tmp_path / "run")
    _add_no_c(run)
    (run / "mug" / "sampler_no_c" / "checkpoint.pt").unlink()
    with pytest.raises(DataFormatError, match=r"sampler_no_c[/\\]checkpoint.pt") as err:
        PoseEstimator.from_run(run, student="field_pips_s_no_c")
    # the command that makes this sampler, not the one for the full method's
    assert "`pipspose train sampler --strategy pips_s_no_c`" in str(err.value)
