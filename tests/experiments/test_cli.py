"""``pipspose experiment``: a fast smoke test of the CLI and report path (training and
evaluation replaced), and slow end-to-end runs of every experiment of this package on
the tiny data with every stage capped at 2 steps."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from pipspose.cli import main as cli_main
from pipspose.experiments.common import VariantResult

SPLITS = ("test_holdout_pose", "test_noise")


def _summary(acc: float) -> dict:
    s = {"rot_err_mean_deg": 10 - acc, "rot_err_median_deg": 5 - acc, "acc_5deg": acc,
         "trans_err_mean_cm": 3.0, "trans_err_median_cm": 2.0, "acc_5deg5cm": acc / 2}  # fmt: skip
    per_split = {sp: dict(s) for sp in SPLITS}
    cent = {"trans_err_median_cm": 12.0, "acc_5deg5cm": None, "per_split": per_split,
            "per_category": {"laptop": {"trans_err_median_cm": 12.0}}}  # fmt: skip
    oracle = {**s, "acc_5deg5cm": 1.0, "per_split": per_split, "per_category": {}}
    return {"all": {**s, "bounds": {"oracle": oracle, "centroid": cent}},
            "per_split": per_split, "per_category": {"laptop": dict(s)}}  # fmt: skip


def _fake_variants(pips_acc: float):
    def fake(ctx, data, variants, splits=None, bounds=False):
        out = {}
        for i, (label, _) in enumerate(variants):
            acc = pips_acc if i == 0 else 0.3 + 0.01 * i
            out[label] = [VariantResult(label, s, Path("r"), "student", 1.0,
                                        _summary(acc + 0.001 * s)) for s in ctx.seeds]  # fmt: skip
        return out

    return fake


@pytest.mark.parametrize("pips_acc, word", [(0.8, ": reproduces"), (0.1, "does not reproduce")])
def test_main_smoke_report(tmp_path, monkeypatch, capsys, pips_acc, word) -> None:
    monkeypatch.setattr("pipspose.experiments.main.ensure_data", lambda ctx, **kw: tmp_path)
    monkeypatch.setattr("pipspose.experiments.main.run_variants", _fake_variants(pips_acc))
    monkeypatch.setattr("pipspose.experiments.main._classical", lambda ctx, data: (None, "skipped"))
    monkeypatch.setattr("pipspose.experiments.main.evaluate",
                        lambda ctx, run, data, name, bounds=False: _summary(0.9))  # fmt: skip
    monkeypatch.setattr("pipspose.experiments.main.stage_cpu_s", lambda run, st, cats: 120.0)
    curve = [{"step": 5, "cpu_s": 60.0, "acc_5deg5cm": 0.2, "num_queries": 30.0}]
    monkeypatch.setattr("pipspose.experiments.main.snapshot_curve", lambda *a: curve)
    out = tmp_path / "res"
    rc = cli_main(["experiment", "main", "--preset", "tiny", "--seeds", "2", "--work",
                   str(tmp_path / "w"), "--out", str(out)])  # fmt: skip
    assert rc == 0
    md = (out / "main.md").read_text()
    verdict = next(line for line in md.splitlines() if line.startswith("- **verdict**"))
    assert "--seeds 2" in md and "seeds: [0, 1]" in md and word in verdict
    rows = list(csv.DictReader((out / "main.csv").open()))
    methods = {r["method"] for r in rows}
    assert {"PIPS-S (full method)", "dense random", "near-surface"} <= methods
    assert len([r for r in rows if r["method"] == "dense random"]) == 1 + len(SPLITS)
    full = next(r for r in rows if r["method"].startswith("PIPS-S") and r["split"] == "all")
    assert float(full["acc_5deg"]) == pytest.approx(pips_acc + 0.0005)
    assert float(full["acc_5deg_std"]) > 0
    assert any(m.startswith("classical") for m in methods)
    assert {"dense-trained teacher (reference)", "oracle (ground-truth coordinates)",
            "centroid (translation only)"} <= methods  # fmt: skip
    assert float(full["cpu_min"]) == 2.0
    assert "vs the centroid's 12 cm" in verdict and "BROKEN" not in verdict
    assert "| 5°5cm @ 5 steps |" in md and "## Per category" in md
    assert (out / "main.png").stat().st_size > 0
    assert "main:" in capsys.readouterr().out


def _ctx(tmp_path: Path, name: str):
    from pipspose.experiments.common import ExperimentContext

    return ExperimentContext(name, "tiny", [0, 1], tmp_path / "out", tmp_path / "w")


def _fake_by_label(accs: dict[str, float]):
    def fake(ctx, data, variants, splits=None, bounds=False):
        return {
            lab: [VariantResult(lab, s, Path("r"), "student", 2.0 + s, _summary(accs[lab]))
                  for s in ctx.seeds]
            for lab, _ in variants
        }  # fmt: skip

    return fake


@pytest.mark.parametrize(
    "accs, word",
    [
        ({"rho=0.3": 0.2, "rho=0.2": 0.3, "rho=0.1": 0.9, "rho=0.05": 0.1}, "rho=0.1 (the paper: 0.1): reproduces"),
        ({"rho=0.3": 0.9, "rho=0.2": 0.3, "rho=0.1": 0.2, "rho=0.05": 0.1}, "does not reproduce"),
        ({"rho=0.3": 0.5, "rho=0.2": 0.5, "rho=0.1": 0.5, "rho=0.05": 0.5}, "every rho ties"),
    ],
)  # fmt: skip
def test_params_verdict_from_numbers(tmp_path, monkeypatch, accs, word) -> None:
    from pipspose.experiments import params

    monkeypatch.setattr(params, "ensure_data", lambda ctx, **kw: tmp_path)
    monkeypatch.setattr(params, "run_variants", _fake_by_label(accs))
    res = params.run_rho(_ctx(tmp_path, "params_rho"))
    assert word in res.verdict
    rows = list(csv.DictReader(res.csv_path.open()))
    assert [r["value"] for r in rows] == ["0.3", "0.2", "0.1", "0.05"]
    assert float(rows[2]["acc_5deg5cm"]) == pytest.approx(accs["rho=0.1"] / 2)


def test_efficiency_points_and_time(tmp_path, monkeypatch) -> None:
    from pipspose.experiments import efficiency

    stats = {
        "points_per_object": {"pips_c": 40.0, "pips_s": 8.0},
        "wall_s": {"teacher": 5.0},
        "trained": {"teacher", "sampler"},
    }
    monkeypatch.setattr(efficiency, "ensure_data", lambda ctx, **kw: tmp_path)
    monkeypatch.setattr(efficiency, "train_stats", lambda run: stats)
    monkeypatch.setattr(efficiency, "run_variants",
                        _fake_by_label({"random": 0.2, "PIPS-C": 0.5, "PIPS-S": 0.6}))  # fmt: skip
    res = efficiency.run(_ctx(tmp_path, "efficiency"))
    rows = {r["method"]: r for r in csv.DictReader(res.csv_path.open())}
    queries = efficiency.base_config(_ctx(tmp_path, "x"), tmp_path, 0).student_queries
    assert float(rows["random"]["points"]) == queries and float(rows["PIPS-S"]["points"]) == 8
    assert float(rows["PIPS-C"]["overhead_s"]) == 5.0 and float(rows["random"]["overhead_s"]) == 0
    assert f"{queries / 8:.3g}x fewer points" in res.verdict
    assert (res.figures[0]).stat().st_size > 0
    # A run folder without the teacher's training record: not recorded, not 0 s.
    stats["trained"] = {"student"}
    res = efficiency.run(_ctx(tmp_path, "efficiency"))
    rows = {r["method"]: r for r in csv.DictReader(res.csv_path.open())}
    assert rows["PIPS-S"]["overhead_s"] == "nan" and float(rows["random"]["overhead_s"]) == 0
    assert "seed(s) [0, 1] do not" in res.md_path.read_text()  # _ctx runs 2 seeds


def test_queries_cross_evaluation_table(tmp_path, monkeypatch) -> None:
    """Every main field at every query set; the own-query row is main's summary (not
    re-evaluated) and the verdicts compare the right cells."""
    from pipspose.experiments import queries as qx

    field_err = {"PIPS-S (full method)": 30.0, "dense random": 20.0, "near-surface": 40.0,
                 "observed points (NOCS-style)": 50.0}  # fmt: skip
    query_gain = {"pips": -5.0, "dense": 0.0, "observed": 3.0}
    calls = []

    def summary(rot: float) -> dict:
        s = {"rot_err_median_deg": rot, "trans_err_median_cm": 2.0, "acc_5deg": 0.1,
             "acc_5deg5cm": 0.05, "num_queries": 100.0,
             "query_source": {"pips_s": 3, "pips_c": 1, "dense": 4, "observed": 4, "none": 2}}  # fmt: skip
        return {"all": s, "per_split": {}}

    def fake_variants(ctx, data, variants, splits=None):
        return {lab: [VariantResult(lab, s, Path(lab), "student", 1.0,
                                    summary(field_err[lab] + query_gain[qx.OWN_QUERIES[lab]] + s))
                      for s in ctx.seeds] for lab, _ in variants}  # fmt: skip

    def fake_evaluate(ctx, run_dir, data, student, splits=None, overrides=None):
        calls.append((run_dir.name, overrides["queries"]))
        return summary(field_err[run_dir.name] + query_gain[overrides["queries"]] + 0.5)

    monkeypatch.setattr(qx, "ensure_data", lambda ctx, **kw: tmp_path)
    monkeypatch.setattr(qx, "run_variants", fake_variants)
    monkeypatch.setattr(qx, "evaluate", fake_evaluate)
    res = qx.run(_ctx(tmp_path, "queries"))
    rows = list(csv.DictReader(res.csv_path.open()))
    assert len(rows) == 4 * 3 and len(calls) == 2 * 4 * 2  # 2 seeds, 2 foreign sets a field
    assert ("PIPS-S (full method)", "pips") not in calls and ("dense random", "pips") in calls
    cell = {(r["method"], r["queries"]): r for r in rows}
    own = cell["dense random", "dense"]
    assert own["own"] == "yes" and float(own["rot_err_median_deg"]) == pytest.approx(20.5)
    assert float(cell["dense random", "pips"]["rot_err_median_deg"]) == pytest.approx(15.5)
    # pips: 3 of the 12 estimated objects from P_S; the others are fallbacks.
    assert float(cell["dense random", "pips"]["fallback"]) == pytest.approx(1 - 3 / 12)
    # The dense field is better at P_S (training verdict fails), P_S helps it (test passes).
    train, test = res.verdict.split("; ")
    assert train.startswith("training:") and "does not reproduce" in train
    assert test.startswith("test time:") and test.endswith(": reproduces")
    assert res.figures[0].stat().st_size > 0


def test_ablation_skip_leaves_the_row_out_and_says_so(tmp_path, monkeypatch) -> None:
    seen = {}

    def fake(ctx, data, variants, splits=None):
        seen["labels"] = [lab for lab, _ in variants]
        return _fake_variants(0.8)(ctx, data, variants, splits)

    monkeypatch.setattr("pipspose.experiments.ablation.ensure_data", lambda ctx, **kw: tmp_path)
    monkeypatch.setattr("pipspose.experiments.ablation.run_variants", fake)
    out = tmp_path / "res"
    argv = ["experiment", "ablation", "--preset", "tiny", "--seeds", "2", "--work",
            str(tmp_path / "w"), "--out", str(out), "--skip", "with RGB (pixel colour)"]  # fmt: skip
    assert cli_main(argv) == 0
    assert "with RGB (pixel colour)" not in seen["labels"] and len(seen["labels"]) == 7
    md = (out / "ablation.md").read_text()
    assert "--skip 'with RGB (pixel colour)'" in md  # the reproducing command
    assert "Rows left out of this call (--skip): with RGB (pixel colour)." in md
    methods = [r["method"] for r in csv.DictReader((out / "ablation.csv").open())]
    assert "with RGB (pixel colour)" not in methods and methods[-1] == "full method"


@pytest.mark.parametrize(
    "name, row, msg",
    [
        ("ablation", "nosuch", "no such row; rows: "),
        ("ablation", "full method", "every comparison needs that row"),
        ("main", "dense random", "--skip is supported by ablation, perturbation, not 'main'"),
        ("perturbation", "test", "every comparison needs that row"),
        ("perturbation", "nosuch", "no such row; rows: ['train', 'test']"),
    ],
)
def test_skip_refusals(tmp_path, monkeypatch, capsys, name, row, msg) -> None:
    monkeypatch.setattr("pipspose.experiments.ablation.ensure_data", lambda ctx, **kw: tmp_path)
    monkeypatch.setattr("pipspose.experiments.perturbation.ensure_data", lambda ctx: tmp_path)
    argv = ["experiment", name, "--work", str(tmp_path / "w"), "--out", str(tmp_path / "o"),
            "--skip", row]  # fmt: skip
    assert cli_main(argv) == 2
    assert msg in capsys.readouterr().err


def test_cli_errors_exit_2(tmp_path, capsys) -> None:
    assert cli_main(["experiment", "main", "--seeds", "0", "--work", str(tmp_path)]) == 2
    argv = ["experiment", "main", "--test-frames", "0", "--work", str(tmp_path)]
    assert cli_main(argv) == 2
    assert "test frames must be an int >= 1, got 0" in capsys.readouterr().err
    argv = ["experiment", "main", "--teacher-seed", "-1", "--work", str(tmp_path)]
    assert cli_main(argv) == 2
    assert "--teacher-seed must be >= 0, got -1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli_main(["experiment", "nosuch"])
    assert e.value.code == 2


# -- slow: real training (2 steps per stage) on the tiny data -------------------------


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("exp_work")


def _run(work: Path, name: str, *extra: str) -> Path:
    out = work / "out"
    argv = ["experiment", name, "--preset", "tiny", "--max-steps", "2", "--work",
            str(work), "--out", str(out), *extra]  # fmt: skip
    assert cli_main(argv) == 0
    return out


def _csv(out: Path, name: str) -> list[dict]:
    return list(csv.DictReader((out / f"{name}.csv").open()))


@pytest.mark.slow
def test_main_end_to_end_and_rerun_reuses_training(work: Path) -> None:
    out = _run(work, "main")
    rows = _csv(out, "main")
    assert [r["split"] for r in rows[:4]] == ["all"] * 4
    methods = {r["method"] for r in rows}
    assert {"oracle (ground-truth coordinates)", "centroid (translation only)",
            "dense-trained teacher (reference)"} <= methods  # fmt: skip
    oracle = next(r for r in rows if r["method"].startswith("oracle") and r["split"] == "all")
    assert float(oracle["acc_5deg5cm"]) > 0.9  # the fit itself works
    md = (out / "main.md").read_text()
    assert "## Per category" in md and "## Equal student CPU and equal accuracy" in md
    ck = work / "runs" / "s0" / "laptop" / "field_dense" / "checkpoint.pt"
    before = ck.stat().st_mtime_ns
    out = _run(work, "main")
    assert ck.stat().st_mtime_ns == before
    summ = json.loads((work / "runs" / "s0" / "train_summary.json").read_text())
    last = [r for rec in summ[-4:] for r in rec["rows"] if r["stage"] == "field_dense"]
    assert last and all(r["resumed_from"] == r["steps"] for r in last)
    # Our students' rows come from the cached evaluation: identical on the rerun.
    ours = [r for r in rows if not r["method"].startswith("classical")]
    assert [r for r in _csv(out, "main") if not r["method"].startswith("classical")] == ours


@pytest.mark.slow
def test_seeds_change_numbers(work: Path) -> None:
    out = _run(work, "main", "--seeds", "2")
    full = next(r for r in _csv(out, "main") if r["split"] == "all")
    stds = [float(full[k]) for k in full if k.endswith("_std") and full[k] not in ("", "nan")]
    assert any(s > 0 for s in stds)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, key, expect",
    [
        ("ablation", "method", {"w/o PIPS-C", "w/o PIPS-S", "w/o SO(3)-equivariance",
                                "w/o anisotropic variance", "full method",
                                "with RGB (pixel colour)",
                                "w/o RGB (= full method: the preset takes no RGB)"}),
        ("efficiency", "method", {"random", "PIPS-C", "PIPS-S"}),
        ("queries", "queries", {"pips", "dense", "observed"}),
        ("params_rho", "value", {"0.3", "0.2", "0.1", "0.05"}),
        ("params_omega", "value", {"0.9", "0.7", "0.5", "0.3"}),
        ("params_h", "value", {"4", "8", "16", "32"}),
        ("nocs_map", "iou", {"legacy", "corrected"}),
    ],
)  # fmt: skip
def test_experiment_end_to_end(work: Path, name: str, key: str, expect: set) -> None:
    out = _run(work, name)
    rows = _csv(out, name)
    assert expect <= {r[key] for r in rows}
    md = (out / f"{name}.md").read_text()
    assert "verdict" in md and f"pipspose experiment {name}" in md


def test_command_line_names_the_teacher_seed() -> None:
    import argparse

    from pipspose.commands.experiment_cmd import _command_line

    args = argparse.Namespace(name="main", preset="cpu", seeds=3, max_steps=None, device="cpu",
                              category=["laptop"], skip=None, test_frames=None,
                              teacher_seed=0, work=None, out=Path("docs/results"))  # fmt: skip
    line = _command_line(args)
    assert (
        line == "pipspose experiment main --preset cpu --seeds 3 --category laptop --teacher-seed 0"
    )
