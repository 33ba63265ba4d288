"""``pipspose train``: the whole pipeline end to end on a mini dataset, skipping and
resuming finished stages, and the refusals (missing data, unknown category, missing
teacher, missing pseudo ground truth, a run folder of another config)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from pipspose.cli import main
from pipspose.runs.train import run_training, student_stage_name
from pipspose.training.checkpoint import load_checkpoint
from pipspose.training.pseudo_gt import load_pseudo_gt
from tests.training.conftest import make_mini_dataset, small_run_config


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_mini_dataset(tmp_path_factory.mktemp("mini_train_cmd"))


def test_cli_train_all_end_to_end(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    argv = [
        "train",
        "all",
        "--preset",
        "tiny",
        "--data",
        str(data),
        "--out",
        str(run),
        "--category",
        "mug",
        "--max-steps",
        "2",
        "--no-progress",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "teacher" in printed and "student" in printed and "positive fraction" in printed
    cfg = json.loads((run / "run_config.json").read_text())
    assert cfg["preset"] == "tiny" and cfg["teacher"]["max_steps"] == 2
    for stage in ("teacher", "sampler", "student"):
        ck = load_checkpoint(run / "mug" / stage / "checkpoint.pt")
        assert ck.step == 2
        assert (run / "mug" / stage / "log.csv").is_file()
    pgt = load_pseudo_gt(run / "mug" / "pseudo_gt.pt")
    assert 0.0 <= pgt.meta["query_positive_fraction"] <= 1.0
    summary = json.loads((run / "train_summary.json").read_text())
    env = summary[-1]["env"]  # what bit-reproducibility depends on besides config and seed
    # the command's threads: 1 by default, the caller's own where it set OMP_NUM_THREADS
    # (apply_threads); the command restores the caller's count afterwards
    expected = torch.get_num_threads() if "OMP_NUM_THREADS" in os.environ else 1
    assert env["threads"] == expected and env["torch"] == torch.__version__
    assert (env["world_size"], env["device"]) == (1, "cpu")
    assert {r["stage"] for r in summary[-1]["rows"]} >= {
        "teacher",
        "pseudo_gt",
        "sampler",
        "student",
    }
    # A rerun skips every finished stage and reuses the pseudo ground truth.
    mtime = (run / "mug" / "pseudo_gt.pt").stat().st_mtime_ns
    before = (run / "mug" / "student" / "checkpoint.pt").read_bytes()
    assert main(argv) == 0
    assert (run / "mug" / "pseudo_gt.pt").stat().st_mtime_ns == mtime
    assert (run / "mug" / "student" / "checkpoint.pt").read_bytes() == before
    # An ablation baseline goes next to the student, in its own folder.
    assert (
        main(
            [
                "train",
                "student",
                "--preset",
                "tiny",
                "--data",
                str(data),
                "--out",
                str(run),
                "--category",
                "mug",
                "--max-steps",
                "2",
                "--strategy",
                "dense",
                "--no-progress",
            ]
        )
        == 0
    )
    assert load_checkpoint(run / "mug" / "field_dense" / "checkpoint.pt").step == 2


def test_interrupted_run_resumes_to_the_same_result(data: Path, tmp_path: Path) -> None:
    cfg = small_run_config(data, categories=("laptop",), student_strategy="observed")
    # The uninterrupted run.
    run_training(cfg, "all", tmp_path / "a", progress=False)
    # An interrupted one: the teacher stopped after 1 of 2 steps, then `all` again.
    one = cfg.replace(teacher=cfg.teacher.__class__(**{**cfg.teacher.__dict__, "max_steps": 1}))
    run_training(one, "teacher", tmp_path / "b", progress=False)
    assert load_checkpoint(tmp_path / "b" / "laptop" / "teacher" / "checkpoint.pt").step == 1
    rows = run_training(cfg, "all", tmp_path / "b", progress=False)
    teacher = next(r for r in rows if r["stage"] == "teacher")
    assert teacher["resumed_from"] == 1
    for stage in ("teacher", "sampler", student_stage_name(cfg)):
        a = load_checkpoint(tmp_path / "a" / "laptop" / stage / "checkpoint.pt").model
        b = load_checkpoint(tmp_path / "b" / "laptop" / stage / "checkpoint.pt").model
        assert all(torch.equal(a[k], b[k]) for k in a), stage


def test_refusals(data: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    base = ["--preset", "tiny", "--data", str(data), "--out", str(tmp_path / "r"), "--no-progress"]

    def err(argv: list[str]) -> str:
        assert main(argv) == 2
        return capsys.readouterr().err

    assert "dataset folder not found" in err(
        [
            "train",
            "all",
            "--preset",
            "tiny",
            "--data",
            str(tmp_path / "nope"),
            "--out",
            str(tmp_path / "r"),
        ]
    )
    assert "unknown NOCS category 'toaster'" in err(
        ["train", "teacher", *base, "--category", "toaster"]
    )
    assert "run `pipspose train teacher`" in err(["train", "sampler", *base, "--category", "mug"])
    assert "pseudo ground truth not found" in err(["train", "student", *base, "--category", "mug"])
    # A run folder made with another config (here: another preset) is refused.
    assert "another config" in err(
        ["train", "teacher", *base[2:], "--preset", "cpu", "--category", "mug"]
    )


def test_stage_checkpoint_of_another_config_is_refused(data: Path, tmp_path: Path) -> None:
    from pipspose.errors import DataFormatError

    cfg = small_run_config(data, categories=("laptop",))
    run_training(cfg, "teacher", tmp_path, progress=False)
    other = cfg.replace(teacher_queries=96)
    with pytest.raises(DataFormatError, match="run_config.json.*teacher_queries: 64 -> 96"):
        run_training(other, "teacher", tmp_path, progress=False)
    # Without the run's record, the stage checkpoint itself refuses (and is kept).
    (tmp_path / "run_config.json").unlink()
    ckpt = tmp_path / "laptop" / "teacher" / "checkpoint.pt"
    before = ckpt.read_bytes()
    with pytest.raises(DataFormatError, match="another config.*num_queries"):
        run_training(other, "teacher", tmp_path, progress=False)
    assert ckpt.read_bytes() == before


def test_training_time_dropout_reaches_the_student(data: Path, tmp_path: Path) -> None:
    # Regression: RunConfig.pips_dropout named the stage folder but never reached
    # StudentStage, so the perturbation study's "dropout at train" students were
    # bit-identical copies of the default one.
    cfg = small_run_config(data, categories=("laptop",))
    drop = cfg.replace(pips_dropout=0.5)
    run_training(cfg, "all", tmp_path / "a", progress=False)
    run_training(drop, "all", tmp_path / "b", progress=False)  # same teacher and sampler
    name = student_stage_name(drop)
    assert name == "field_pips_s_drop0.5"
    a = load_checkpoint(tmp_path / "a" / "laptop" / "student" / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "b" / "laptop" / name / "checkpoint.pt")
    assert a.config["stage"]["pips_dropout"] == 0.0 and b.config["stage"]["pips_dropout"] == 0.5
    assert not all(torch.equal(a.model[k], b.model[k]) for k in a.model)


def test_student_stage_names() -> None:
    from pipspose.configs.run_presets import run_preset

    assert (
        student_stage_name(run_preset("tiny", student_uncertainty="scalar"))
        == "field_pips_s_scalar"
    )
    assert student_stage_name(run_preset("tiny", student_backbone="gcn3d")) == "field_pips_s_gcn3d"
