"""A run folder with only a teacher (or a dense / observed baseline) is evaluated
without a PIPS sampler; anything that needs PIPS points says the sampler is missing."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pipspose.errors import DataFormatError, InputError
from pipspose.pose.estimator import EstimatorConfig, PoseEstimator
from pipspose.runs.evaluate import evaluate_synth
from pipspose.testing import make_trained_run, mini_preset

MINI = mini_preset("mini_teacher_only", ("laptop",), train=4, test=1, width=96, height=72)


@pytest.fixture(scope="module")
def teacher_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("teacher_only")
    run, data = make_trained_run(root, MINI, "teacher", teacher_queries=64)
    assert not (run / "laptop" / "sampler").exists()
    return run, data


def test_teacher_only_run_loads_with_dense_queries_and_evaluates(teacher_run) -> None:
    run, data = teacher_run
    est = PoseEstimator.from_run(run, student="teacher")  # one category: found by its teacher
    assert est.sampler is None and est.config.queries == "dense"
    summary = evaluate_synth(run, data, student="teacher")
    assert len(summary["objects"]) == 4 and summary["query_source"]["dense"] == 4
    assert 0.0 <= summary["rot_err_median_deg"] <= 180.0


def test_pips_queries_without_a_sampler_name_the_missing_checkpoint(teacher_run) -> None:
    run, _ = teacher_run
    with pytest.raises(DataFormatError, match=r"sampler[/\\]checkpoint.pt.*missing sampler") as err:
        PoseEstimator.from_run(run, student="teacher", queries="pips")
    assert str(err.value).endswith("make it with `pipspose train sampler`")
    with pytest.raises(DataFormatError, match="student"):
        PoseEstimator.from_run(run, category="laptop", student="student")  # none trained yet
    # without a student folder anywhere, the default field is the teacher
    assert PoseEstimator.from_run(run, category="laptop").config.queries == "dense"
    with pytest.raises(InputError, match="needs the PIPS sampler"):
        PoseEstimator(torch.nn.Identity(), None, EstimatorConfig(0.3))
