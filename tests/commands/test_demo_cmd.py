"""``pipspose demo`` at a reduced size: every artefact is written, a rerun reuses the
finished steps, and bad flags are refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipspose.cli import main
from pipspose.errors import InputError
from pipspose.runs.demo import DemoConfig, run_demo


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("demo")
    summary = run_demo(
        DemoConfig(out, max_steps=2, workers=1, frames=1, report=False, progress=False)
    )
    return out, summary


def test_demo_writes_data_run_evaluations_and_summary(demo: tuple[Path, dict]) -> None:
    out, summary = demo
    assert (out / "data" / "synth_info.json").is_file()
    cat = summary["categories"][0]
    for name in ("teacher", "sampler", "student", "field_dense"):
        assert (out / "run" / cat / name / "checkpoint.pt").is_file(), name
    for name in ("student", "field_dense"):
        payload = json.loads((out / "run" / "eval" / f"{name}.json").read_text())
        assert payload["student"] == name and payload["count"] > 0
        assert set(payload["per_split"]) == {
            "test_holdout_pose",
            "test_novel_shape",
            "test_occlusion",
            "test_noise",
        }
        assert summary["headline"][name]["count"] == payload["count"]
    # the dense baseline queries the cube, the student the sampler's points
    dense = json.loads((out / "run" / "eval" / "field_dense.json").read_text())
    assert dense["query_source"]["dense"] == dense["count"]
    assert json.loads((out / "demo_summary.json").read_text())["wall_s"]["total"] > 0
    # the shipped model on the same test objects: a working estimator beside the tiny run
    shipped = json.loads((out / "run" / "eval" / "pretrained.json").read_text())
    assert shipped["student"] == "teacher" and shipped["count"] == payload["count"]
    assert shipped["acc_5deg5cm"] > 0.3 and not shipped["broken"]
    assert summary["headline"]["pretrained"]["acc_5deg5cm"] == shipped["acc_5deg5cm"]


def test_rerun_reuses_every_finished_step(demo: tuple[Path, dict]) -> None:
    out, _ = demo
    files = [p for p in (out / "run").rglob("*") if p.suffix in (".pt", ".json")]
    files = [p for p in files if p.name not in ("train_summary.json", "run_config.json")]
    before = {p: p.stat().st_mtime_ns for p in files}
    summary = run_demo(
        DemoConfig(out, max_steps=2, workers=1, frames=1, report=False, progress=False)
    )
    assert {p: p.stat().st_mtime_ns for p in files} == before
    calls = json.loads((out / "demo_times.json").read_text())["calls"]
    assert calls[-1]["wall_s"]["train_pips"] < 5.0  # the rerun itself did nothing
    # the summary covers both calls
    assert summary["calls"] == len(calls) >= 2
    total = sum(c["wall_s"]["train_pips"] for c in calls)
    assert summary["wall_s"]["train_pips"] == pytest.approx(total, abs=0.01)


def test_bad_flags_are_refused_with_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(InputError, match="max-steps"):
        DemoConfig(Path("x"), max_steps=0)
    assert main(["demo", "--out", "x", "--workers", "0"]) == 2
    assert "--workers must be >= 1" in capsys.readouterr().err
    assert main(["--threads", "0", "demo", "--out", "x"]) == 2
    assert "--threads must be an int >= 1" in capsys.readouterr().err


def test_an_interrupted_call_counts_in_the_totals(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Interrupt the training of a demo, rerun it: demo_summary.json's times cover both
    calls (the interrupted one included), not only the resumed part."""
    import time

    from pipspose.data.synthetic import generate
    from pipspose.runs import evaluate, train

    monkeypatch.setattr(generate, "generate_dataset", lambda *a, **k: None)
    monkeypatch.setattr(evaluate, "evaluate_synth", lambda *a, **k: {"count": 0})
    calls = {"n": 0}

    def training(*a, **k):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        time.sleep(0.2)
        if calls["n"] == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(train, "run_training", training)
    cfg = DemoConfig(tmp_path, max_steps=2, workers=1, report=False, progress=False)
    with pytest.raises(KeyboardInterrupt):
        run_demo(cfg)
    first = json.loads((tmp_path / "demo_times.json").read_text())["calls"]
    assert len(first) == 1 and first[0]["interrupted"]
    assert first[0]["wall_s"]["train_pips"] >= 0.2
    summary = run_demo(cfg)
    assert summary["calls"] == 2
    # 0.2 s interrupted + 0.2 s resumed for the PIPS stages, 0.2 s for the baseline
    assert summary["wall_s"]["train_pips"] >= 0.4
    assert summary["wall_s"]["total"] >= 0.6
