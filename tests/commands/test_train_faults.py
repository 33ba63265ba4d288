"""Faults and bad input through the real ``pipspose train`` CLI (issue 5, "Must show"):
a run folder of another config, a corrupt checkpoint, a missing pseudo-GT artifact, a
run killed with ``kill -9`` mid-stage, and a NaN loss. Each gives one error line (exit 2)
naming the file and the fix, and loses nothing: the folder is left as it was found and
following the advice gives the result of an undisturbed run.

The ``tiny`` preset is swapped for a shrunk copy (4 steps per stage, a checkpoint every
2) so that the CLI path is exercised in seconds.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from pipspose.cli import main
from pipspose.configs import run_presets
from pipspose.configs.run_presets import RunConfig
from pipspose.runs.train_summary import stage_totals
from pipspose.training.checkpoint import load_checkpoint
from pipspose.training.pseudo_gt import load_pseudo_gt
from pipspose.training.trainer import TrainerConfig
from tests.training.conftest import make_mini_dataset, small_run_config

REPO = Path(__file__).resolve().parents[2]
STAGES = ("teacher", "sampler", "student")


def fast_preset(data: Path | str) -> RunConfig:
    """The shrunk preset registered as ``tiny`` in these tests."""
    t = TrainerConfig(max_steps=4, log_every=1, ckpt_every=2)
    return small_run_config(Path(data), categories=("laptop",)).replace(
        teacher=t, sampler_train=t, student=t
    )


Cli = Callable[..., tuple[int, str]]


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_mini_dataset(tmp_path_factory.mktemp("faults_data"))


def _argv(what: str, data: Path, run: Path, *extra: str) -> list[str]:
    return ["train", what, "--preset", "tiny", "--data", str(data), "--out", str(run)] + [
        "--category",
        "laptop",
        "--no-progress",
        *extra,
    ]


@pytest.fixture(scope="module")
def base(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An undisturbed ``train all`` run with the fast preset."""
    run = tmp_path_factory.mktemp("faults_base") / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(run_presets.RUN_PRESETS, "tiny", fast_preset(data))
        assert main(_argv("all", data, run)) == 0
    return run


@pytest.fixture
def cli(data: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> Cli:
    """``cli(what, run, *extra) -> (exit status, the error line or "")``; asserts that a
    failure prints exactly one line besides the log."""
    monkeypatch.setitem(run_presets.RUN_PRESETS, "tiny", fast_preset(data))

    def run(what: str, out: Path, *extra: str) -> tuple[int, str]:
        capsys.readouterr()
        rc = main(_argv(what, data, out, *extra))
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if not ln.startswith(("INFO ", "WARNING "))]
        if rc != 0:
            assert len(lines) == 1 and lines[0].startswith("pipspose train: error: "), err
            return rc, lines[0]
        return rc, ""

    return run


@pytest.fixture
def run(base: Path, tmp_path: Path) -> Path:
    """A private copy of the base run."""
    return Path(shutil.copytree(base, tmp_path / "run"))


def snapshot(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def same_weights(a: Path, b: Path) -> bool:
    ma, mb = load_checkpoint(a).model, load_checkpoint(b).model
    return ma.keys() == mb.keys() and all(torch.equal(ma[k], mb[k]) for k in ma)


def test_run_folder_of_another_config_is_refused(run: Path, cli: Cli) -> None:
    before = snapshot(run)
    rc, err = cli("all", run, "--preset", "cpu")
    assert rc == 2
    assert f"{run / 'run_config.json'}: this run folder was made with another config" in err
    assert "preset: 'tiny' -> 'cpu'" in err and "n_points" in err and "settings differ" in err
    assert "use a new --out folder" in err and "--preset tiny" in err
    assert snapshot(run) == before


def test_stage_artifacts_of_another_h_are_refused(
    run: Path, cli: Cli, data: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Without the folder's record the artifacts themselves refuse a grid of another h.
    (run / "run_config.json").unlink()
    fast = fast_preset(data)
    monkeypatch.setitem(
        run_presets.RUN_PRESETS,
        "tiny",
        fast.replace(sampler=fast.sampler.replace(h=4, unet_channels=(8,))),
    )
    before = snapshot(run)
    rc, err = cli("sampler", run)
    assert rc == 2
    assert str(run / "laptop" / "pseudo_gt.pt") in err
    assert "made with h=8, this run needs 4" in err
    assert snapshot(run) == before  # not even a run_config.json was left behind
    # The user deletes the artifact: the sampler checkpoint refuses, naming the key.
    (run / "laptop" / "pseudo_gt.pt").unlink()
    rc, err = cli("sampler", run)
    assert rc == 2
    assert str(run / "laptop" / "sampler" / "checkpoint.pt") in err
    assert "another config" in err and "stage.sampler.h: checkpoint has 8, run has 4" in err
    assert not (run / "run_config.json").exists()


@pytest.mark.parametrize(
    ("stage", "damage", "what"),
    [
        ("sampler", "truncate", "all"),
        ("teacher", "random", "sampler"),
        ("student", "empty", "student"),
    ],
)
def test_corrupt_checkpoint(
    run: Path, base: Path, cli: Cli, stage: str, damage: str, what: str
) -> None:
    ckpt = run / "laptop" / stage / "checkpoint.pt"
    raw = ckpt.read_bytes()
    bad = {
        "truncate": raw[: len(raw) // 2],
        "random": torch.randint(0, 256, (4000,), generator=torch.Generator().manual_seed(0))
        .to(torch.uint8)
        .numpy()
        .tobytes(),
        "empty": b"",
    }[damage]
    ckpt.write_bytes(bad)
    before = snapshot(run)
    rc, err = cli(what, run)
    assert rc == 2
    assert f"{ckpt}: checkpoint is corrupt or truncated" in err
    assert "delete it to retrain this stage" in err
    assert snapshot(run) == before  # nothing deleted, nothing rewritten
    # Following the advice retrains that stage to the undisturbed result.
    ckpt.unlink()
    assert cli("all", run)[0] == 0
    for s in STAGES:
        assert same_weights(
            run / "laptop" / s / "checkpoint.pt", base / "laptop" / s / "checkpoint.pt"
        ), s


def test_corrupt_pseudo_gt(run: Path, base: Path, cli: Cli) -> None:
    pgt = run / "laptop" / "pseudo_gt.pt"
    pgt.write_bytes(pgt.read_bytes()[:1000])
    before = snapshot(run)
    rc, err = cli("sampler", run)
    assert rc == 2 and f"{pgt}: pseudo ground truth is corrupt or truncated" in err
    assert "delete it and rerun" in err and "pipspose train sampler" in err
    assert snapshot(run) == before
    pgt.unlink()
    assert cli("sampler", run)[0] == 0
    a, b = load_pseudo_gt(pgt), load_pseudo_gt(base / "laptop" / "pseudo_gt.pt")
    assert torch.equal(a.labels, b.labels) and torch.equal(a.std, b.std)


def test_missing_pseudo_gt(run: Path, base: Path, cli: Cli, data: Path) -> None:
    cat = run / "laptop"
    pgt = cat / "pseudo_gt.pt"
    # No artifact and no teacher to make it from: name it and the command that makes it.
    shutil.move(cat / "teacher", run / "teacher.away")
    pgt.unlink()
    before = snapshot(run)
    rc, err = cli("sampler", run)
    assert rc == 2 and f"{pgt}: pseudo ground truth not found" in err
    make = f"pipspose train teacher --preset tiny --data {data.resolve()} --out {run} --category laptop"
    assert f"`{make}`" in err
    assert snapshot(run) == before
    shutil.move(run / "teacher.away", cat / "teacher")
    # A PIPS student whose sampler is gone too: name the artifact and `train sampler`.
    shutil.rmtree(cat / "sampler")
    shutil.rmtree(cat / "student")
    rc, err = cli("student", run)
    assert rc == 2 and f"{pgt}: pseudo ground truth not found" in err
    assert "`pipspose train sampler --preset tiny" in err
    # `train sampler` remakes the artifact from the teacher: the same labels, the same
    # sampler; the student then trains as in the undisturbed run.
    assert cli("sampler", run)[0] == 0
    a, b = load_pseudo_gt(pgt), load_pseudo_gt(base / "laptop" / "pseudo_gt.pt")
    assert torch.equal(a.labels, b.labels) and torch.equal(a.axes, b.axes)
    assert cli("student", run)[0] == 0
    for s in ("sampler", "student"):
        assert same_weights(cat / s / "checkpoint.pt", base / "laptop" / s / "checkpoint.pt")
    # With a finished sampler the student needs no pseudo ground truth.
    pgt.unlink()
    assert cli("student", run, "--strategy", "pips_c")[0] == 0
    assert load_checkpoint(cat / "field_pips_c" / "checkpoint.pt").step == 4


def test_finished_stages_are_skipped_untouched(run: Path, cli: Cli) -> None:
    before = snapshot(run)
    assert cli("all", run)[0] == 0
    after = snapshot(run)
    changed = {k for k in before if before[k] != after.get(k)} | (set(after) - set(before))
    assert changed == {"train_summary.json"}  # no new log rows, event files, checkpoints


def test_nan_loss_keeps_the_last_good_checkpoint(
    run: Path, tmp_path: Path, cli: Cli, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pipspose.training import stages

    real = stages.FieldStage.loss_dict
    calls = {"n": 0}

    def nan_at_step_3(self, model, batch, generator):  # type: ignore[no-untyped-def]
        out = real(self, model, batch, generator)
        calls["n"] += 1
        if calls["n"] >= 3:
            out["loss"] = out["loss"] * float("nan")
        return out

    monkeypatch.setattr(stages.FieldStage, "loss_dict", nan_at_step_3)
    before = snapshot(run)
    rc, err = cli("student", run, "--strategy", "dense")
    ckpt = run / "laptop" / "field_dense" / "checkpoint.pt"
    assert rc == 2
    assert "stage field_dense: loss loss=nan at step 3" in err
    assert f"the last good checkpoint ({ckpt}, step 2) is kept" in err
    ck = load_checkpoint(ckpt)
    assert ck.step == 2 and all(torch.isfinite(v).all() for v in ck.model.values())
    after = snapshot(run)
    assert {k: v for k, v in after.items() if not k.startswith("laptop/field_dense")} == before
    # Resuming from it (here: with the cause removed) gives the undisturbed result.
    monkeypatch.setattr(stages.FieldStage, "loss_dict", real)
    assert cli("student", run, "--strategy", "dense")[0] == 0
    ref = Path(shutil.copytree(run, tmp_path / "ref"))
    shutil.rmtree(ref / "laptop" / "field_dense")
    assert cli("student", ref, "--strategy", "dense")[0] == 0
    assert same_weights(ckpt, ref / "laptop" / "field_dense" / "checkpoint.pt")
    assert load_checkpoint(ckpt).step == 4


_KILLER = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    import pipspose.training.trainer as T
    from pipspose.configs import run_presets
    from tests.commands.test_train_faults import _argv, fast_preset
    import torch
    data, out, stage_name, at = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], int(sys.argv[4])
    torch.set_num_threads(int(sys.argv[5]))  # as the parent: CPU float sums depend on it
    run_presets.RUN_PRESETS["tiny"] = fast_preset(data)
    real = T.train
    def train(stage, cfg, folder, info=None, on_step=None):
        def hook(step, losses):
            if stage.name == stage_name and step == at:
                os.kill(os.getpid(), signal.SIGKILL)
        return real(stage, cfg, folder, info, on_step=hook)
    T.train = train
    from pipspose.cli import main
    sys.exit(main(_argv("all", data, out)))
    """
)


@pytest.mark.slow
def test_kill_9_mid_stage_then_rerun_gives_the_undisturbed_run(
    base: Path, data: Path, tmp_path: Path, cli: Cli
) -> None:
    out = tmp_path / "killed"
    threads = str(torch.get_num_threads())

    def killed_at(stage: str, step: int) -> None:
        p = subprocess.run(
            [sys.executable, "-c", _KILLER, str(data), str(out), stage, str(step), threads],
            cwd=REPO,
            capture_output=True,
            text=True,
        )
        assert p.returncode == -9, p.stderr[-2000:]

    killed_at("sampler", 3)  # after the sampler's step-2 checkpoint
    assert load_checkpoint(out / "laptop" / "teacher" / "checkpoint.pt").step == 4
    assert load_checkpoint(out / "laptop" / "sampler" / "checkpoint.pt").step == 2
    killed_at("student", 3)  # the rerun resumes the sampler, then dies in the student
    assert load_checkpoint(out / "laptop" / "sampler" / "checkpoint.pt").step == 4
    assert load_checkpoint(out / "laptop" / "student" / "checkpoint.pt").step == 2
    assert cli("all", out)[0] == 0
    for s in STAGES:
        a, b = out / "laptop" / s / "checkpoint.pt", base / "laptop" / s / "checkpoint.pt"
        assert load_checkpoint(a).step == 4 and same_weights(a, b), s
    rows = (out / "laptop" / "sampler" / "log.csv").read_text().splitlines()[1:]
    keys = [tuple(r.split(",")[:2]) for r in rows]
    assert len(keys) == len(set(keys)) and {int(k[0]) for k in keys} == {1, 2, 3, 4}
    a = load_pseudo_gt(out / "laptop" / "pseudo_gt.pt")
    assert torch.equal(a.labels, load_pseudo_gt(base / "laptop" / "pseudo_gt.pt").labels)


def test_a_stopped_call_keeps_the_records_of_its_finished_stages(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The efficiency table reads stage wall times from the summary: a call stopped in
    the sampler stage must still have written its teacher and pseudo-GT rows."""
    from pipspose.training import sampler_stage

    monkeypatch.setitem(run_presets.RUN_PRESETS, "tiny", fast_preset(data))

    def stop(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        raise KeyboardInterrupt

    monkeypatch.setattr(sampler_stage.SamplerStage, "loss_dict", stop)
    assert main(_argv("all", data, tmp_path / "run")) == 130  # "interrupted"
    entries = json.loads((tmp_path / "run" / "train_summary.json").read_text())
    assert len(entries) == 1
    stages = [r["stage"] for r in entries[0]["rows"]]
    # the stopped stage is recorded too, with its time, so totals cover the whole run
    assert stages == ["load", "teacher", "pseudo_gt", "sampler"]
    assert entries[0]["rows"][1]["wall_s"] > 0
    stopped = entries[0]["rows"][3]
    assert stopped["interrupted"] and stopped["wall_s"] > 0
    # The rerun finishes and adds one entry of its own (the teacher skipped).
    monkeypatch.undo()
    monkeypatch.setitem(run_presets.RUN_PRESETS, "tiny", fast_preset(data))
    assert main(_argv("all", data, tmp_path / "run")) == 0
    entries = json.loads((tmp_path / "run" / "train_summary.json").read_text())
    assert len(entries) == 2 and entries[0]["call"] != entries[1]["call"]
    rerun = {r["stage"]: r for r in entries[1]["rows"]}
    assert rerun["teacher"]["skipped"] and "student" in rerun
    totals = {t["stage"]: t for t in stage_totals(entries)}
    assert totals["sampler"]["calls"] == 2 and not totals["sampler"]["interrupted"]
    both = stopped["wall_s"] + rerun["sampler"]["wall_s"]
    assert totals["sampler"]["wall_s"] == pytest.approx(both)
    assert totals["teacher"]["calls"] == 1  # skipped in the rerun: adds nothing
