"""The evaluation cache key: a summary is reused only for the same data, checkpoints,
settings and estimation code (no training, no estimation: both are replaced)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest

import pipspose
from pipspose.experiments import common, eval_cache
from pipspose.experiments.eval_cache import cached_summary, code_fingerprint, student_eval_key
from pipspose.pose.calibration import CALIBRATION_FILE


def _fake_run(tmp_path: Path, cats=("laptop", "mug")) -> Path:
    run = tmp_path / "run"
    for c in cats:
        d = run / c / "student"
        d.mkdir(parents=True)
        (d / "checkpoint.pt").write_bytes(b"w")
    return run


def test_fingerprint_follows_estimation_code_only(tmp_path: Path) -> None:
    pkg = tmp_path / "pipspose"
    shutil.copytree(Path(pipspose.__file__).parent, pkg,
                    ignore=shutil.ignore_patterns("__pycache__"))  # fmt: skip
    code_fingerprint.cache_clear()
    first = code_fingerprint(str(pkg))
    assert first == code_fingerprint(str(pkg)) and len(first) == 12
    # A page-writing module is not estimation code: same fingerprint.
    (pkg / "experiments" / "report.py").write_text("# edited\n")
    code_fingerprint.cache_clear()
    assert code_fingerprint(str(pkg)) == first
    # A metric or the evaluation driver is: another fingerprint.
    metric = next((pkg / "evaluation").rglob("*.py"))
    metric.write_text(metric.read_text() + "\n# edited\n")
    code_fingerprint.cache_clear()
    second = code_fingerprint(str(pkg))
    assert second != first
    drv = pkg / "runs" / "evaluate.py"
    drv.write_text(drv.read_text() + "\n")
    code_fingerprint.cache_clear()
    assert code_fingerprint(str(pkg)) not in (first, second)
    code_fingerprint.cache_clear()


def test_key_names_checkpoints_samplers_calibration_growth_and_code(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run, data = _fake_run(tmp_path), tmp_path / "data"
    data.mkdir()
    cats = ["laptop", "mug"]
    k0 = student_eval_key(run, data, "student", cats, splits=None, overrides={})
    assert k0 == student_eval_key(run, data, "student", cats, splits=None, overrides={})
    assert k0["code"] == code_fingerprint() and "test_frames" not in k0
    assert "calibration_mtimes" not in k0
    assert k0 != student_eval_key(run, data, "student", cats, splits=["a"], overrides={})
    ck = run / "mug" / "student" / "checkpoint.pt"
    st = ck.stat()
    os.utime(ck, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a retrained student
    k1 = student_eval_key(run, data, "student", cats, splits=None, overrides={})
    assert k1["mtimes"] != k0["mtimes"]
    assert k1["sampler_mtimes"] == [None] * 4  # (laptop, mug) x (sampler, sampler_no_c)
    sck = run / "mug" / "sampler_no_c" / "checkpoint.pt"  # a (re)trained w/o-PIPS-C sampler
    sck.parent.mkdir()
    sck.write_bytes(b"s")
    k1b = student_eval_key(run, data, "student", cats, splits=None, overrides={})
    assert k1b != k1 and k1b["sampler_mtimes"][3] == sck.stat().st_mtime_ns
    (run / "laptop" / "student" / CALIBRATION_FILE).write_text("{}")
    k2 = student_eval_key(run, data, "student", cats, splits=None, overrides={})
    assert k2["calibration_mtimes"][1] is None and isinstance(k2["calibration_mtimes"][0], int)
    monkeypatch.setattr(eval_cache, "grown_split_frames", lambda d: {"test_noise": 60})
    assert student_eval_key(run, data, "student", cats)["test_frames"] == {"test_noise": 60}
    monkeypatch.setattr(eval_cache, "code_fingerprint", lambda: "other")
    assert student_eval_key(run, data, "student", cats)["code"] == "other"


def test_cached_summary_misses_on_other_key_and_bad_file(tmp_path: Path) -> None:
    f = tmp_path / "c.json"
    assert cached_summary(f, {"a": 1}) is None
    f.write_text(json.dumps({"key": {"a": [1, 2]}, "summary": {"x": 3}}))
    assert cached_summary(f, {"a": (1, 2)}) == {"x": 3}  # JSON-equal keys match
    assert cached_summary(f, {"a": [1, 3]}) is None
    f.write_text("{not json")
    assert cached_summary(f, {"a": [1, 2]}) is None
    f.write_text("[1, 2]")
    assert cached_summary(f, {"a": [1, 2]}) is None


def test_evaluate_recomputes_after_a_code_change(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run, data = _fake_run(tmp_path, cats=("laptop",)), tmp_path / "data"
    data.mkdir()
    calls: list[int] = []

    def fake_estimate(ctx, run, data, student, splits, overrides=None, bounds=False):
        calls.append(1)
        sample = SimpleNamespace(category="mug", obj_id=None)
        return [SimpleNamespace(split="test_noise", err=float(len(calls)), sample=sample)]

    monkeypatch.setattr(common, "estimate", fake_estimate)
    monkeypatch.setattr("pipspose.runs.evaluate.summarize_results",
                        lambda rs: {"err": sum(r.err for r in rs), "n": len(rs)})  # fmt: skip
    ctx = common.ExperimentContext("t", "tiny", [0], tmp_path / "out", tmp_path / "work")
    first = common.evaluate(ctx, run, data, "student")
    assert first["all"] == {"err": 1.0, "n": 1} and calls == [1]
    assert common.evaluate(ctx, run, data, "student") == first and calls == [1]  # cached
    monkeypatch.setattr(eval_cache, "code_fingerprint", lambda: "edited")
    again = common.evaluate(ctx, run, data, "student")
    assert calls == [1, 1] and again["all"]["err"] == 2.0  # recomputed, not the old number
    assert json.loads((run / "eval" / "exp_student.json").read_text())["key"]["code"] == "edited"
