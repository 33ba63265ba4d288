"""Fast tests of the experiment machinery (no training: run_training is replaced)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from pipspose.errors import InputError
from pipspose.experiments import common, frame_counts
from pipspose.experiments.common import (
    ExperimentContext,
    PaperTable,
    difference_verdict,
    mean_std,
    train_stats,
    write_tables,
)
from pipspose.experiments.registry import EXPERIMENTS, ExperimentSpec, get_experiment
from pipspose.experiments.report import ONE_SEED_AHEAD


def _ctx(tmp_path: Path, seeds=(0,), name: str = "t") -> ExperimentContext:
    return ExperimentContext(name, "tiny", list(seeds), tmp_path / "out", tmp_path / "work")


def test_mean_std_drops_nan_and_uses_sample_std() -> None:
    m, s = mean_std([1.0, float("nan"), 3.0])
    assert m == 2.0 and math.isclose(s, math.sqrt(2))
    assert mean_std([4.0]) == (4.0, 0.0)
    assert all(math.isnan(x) for x in mean_std([float("nan")]))


def test_context_rejects_bad_preset_and_seeds(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="preset"):
        ExperimentContext("t", "huge", [0], tmp_path, tmp_path)
    with pytest.raises(InputError, match="seeds"):
        ExperimentContext("t", "tiny", [], tmp_path, tmp_path)


def test_overrides_route_to_sampler_and_field(tmp_path: Path) -> None:
    ctx = _ctx(tmp_path)
    base = common.base_config(ctx, tmp_path, 3)
    assert base.seed == 3
    cfg = common._apply_overrides(base, {"h": 4, "rho": 0.2, "field__tau": 0.3,
                                         "student_strategy": "dense"})  # fmt: skip
    assert (cfg.h, cfg.rho, cfg.field.tau, cfg.student_strategy) == (4, 0.2, 0.3, "dense")
    assert cfg.omega == base.omega
    with pytest.raises(InputError, match="unknown run override 'nope'"):
        common._apply_overrides(base, {"nope": 1})


def test_max_steps_caps_every_stage(tmp_path: Path) -> None:
    ctx = ExperimentContext("t", "tiny", [0], tmp_path, tmp_path, max_steps=3)
    cfg = common.base_config(ctx, tmp_path, 0)
    assert cfg.teacher.max_steps == cfg.sampler_train.max_steps == cfg.student.max_steps == 3


def _fake_training(calls: list):
    """A run_training stand-in that records calls and writes finished-looking stages."""

    def fake(cfg, what, out, device="cpu", progress=True):
        from pipspose.runs.train import student_stage_name

        calls.append((what, Path(out).name, student_stage_name(cfg)))
        out = Path(out)
        for cat in cfg.categories:
            for st in ("teacher", "sampler", student_stage_name(cfg)):
                (out / cat / st).mkdir(parents=True, exist_ok=True)
                ck = out / cat / st / "checkpoint.pt"
                if not ck.exists():
                    ck.write_bytes(f"{out.name}/{st}".encode())
        path = out / "train_summary.json"
        old = json.loads(path.read_text()) if path.is_file() else []
        row = {"category": "laptop", "stage": student_stage_name(cfg), "wall_s": 1.5}
        path.write_text(json.dumps(old + [{"what": what, "rows": [row]}]))
        return [row]

    return fake


def test_train_variant_shares_stages(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list = []
    monkeypatch.setattr("pipspose.runs.train.run_training", _fake_training(calls))
    ctx = _ctx(tmp_path)
    run, name, wall = common.train_variant(ctx, tmp_path, 0, "dense", student_strategy="dense")
    assert run == ctx.work_dir / "runs" / "s0" and name == "field_dense" and wall == 1.5
    # The preset's own value of a sampler setting is the base run, not a new folder.
    run8, name8, _ = common.train_variant(ctx, tmp_path, 0, "h=8", h=common.base_config(
        ctx, tmp_path, 0).h)  # fmt: skip
    assert run8 == run and name8 == "student"
    run4, _, _ = common.train_variant(ctx, tmp_path, 0, "h=4", h=4)
    assert run4.name == "s0-h=4"
    # The teacher is linked from the base run (same bytes), the sampler is not.
    assert (run4 / "laptop" / "teacher" / "checkpoint.pt").read_bytes() == b"s0/teacher"
    assert (run4 / "laptop" / "sampler" / "checkpoint.pt").read_bytes() == b"s0-h=4/sampler"
    # A student-only setting outside the folder switches shares teacher and sampler.
    runn, _, _ = common.train_variant(ctx, tmp_path, 0, "noise", noise=0.05)
    assert (runn / "laptop" / "sampler" / "checkpoint.pt").read_bytes() == b"s0/sampler"
    # Another seed is another base run.
    run1, _, _ = common.train_variant(ctx, tmp_path, 1, "full")
    assert run1.name == "s1"
    assert ("teacher", "s0", "student") in calls and ("all", "s0-h=4", "student") in calls


def test_teacher_seed_links_one_teacher_into_every_seed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list = []
    monkeypatch.setattr("pipspose.runs.train.run_training", _fake_training(calls))
    ctx = ExperimentContext("t", "tiny", [0, 1], tmp_path / "out", tmp_path / "work",
                            teacher_seed=0)  # fmt: skip
    run1, _, _ = common.train_variant(ctx, tmp_path, 1, "full")
    t1 = run1 / "laptop" / "teacher"
    assert (t1 / "checkpoint.pt").read_bytes() == b"s0/teacher"  # seed 0's, not s1's
    assert json.loads((t1 / common.SHARED_TEACHER).read_text())["seed"] == 0
    assert ("teacher", "s0", "student") in calls  # trained (or resumed) there first
    # the seed's sampler and student are its own; a variant inherits the shared teacher
    assert (run1 / "laptop" / "sampler" / "checkpoint.pt").read_bytes() == b"s1/sampler"
    run4, _, _ = common.train_variant(ctx, tmp_path, 1, "h=4", h=4)
    assert (run4 / "laptop" / "teacher" / "checkpoint.pt").read_bytes() == b"s0/teacher"
    # the source seed keeps its own teacher, with no record
    run0, _, _ = common.train_variant(ctx, tmp_path, 0, "full")
    assert not (run0 / "laptop" / "teacher" / common.SHARED_TEACHER).exists()
    # a call that wants each seed's own teacher refuses the shared one, and vice versa
    own = _ctx(tmp_path, seeds=(0, 1))
    with pytest.raises(InputError, match="seed 0's teacher"):
        common.train_variant(own, tmp_path, 1, "full")
    common.train_variant(own, tmp_path, 2, "full")  # s2 trains its own
    with pytest.raises(InputError, match="its own teacher"):
        common.train_variant(ctx, tmp_path, 2, "full")
    with pytest.raises(InputError, match="teacher_seed"):
        ExperimentContext("t", "tiny", [0], tmp_path, tmp_path, teacher_seed=-1)
    page = write_tables(ctx, [{"method": "a", "x": 1.0}], [("method", "m"), ("x", "x")],
                        title="T", verdict="v")  # fmt: skip
    assert "one teacher (seed 0's) shared by every seed" in page.md_path.read_text()


def test_train_stats_reads_summary(tmp_path: Path) -> None:
    rows = [
        {"category": "laptop", "stage": "teacher", "wall_s": 2.0},
        {"category": "laptop", "stage": "pseudo_gt", "wall_s": 1.0, "query_positive_fraction": 0.3},
        {"category": "laptop", "stage": "pips_cache_pips_s", "wall_s": 0.1, "points_per_object": 7},
        {"category": "laptop", "stage": "teacher", "wall_s": 0.5},
        {"category": "laptop", "stage": "sampler", "steps": 3, "skipped": True, "wall_s": 0.0},
        {"category": "laptop", "stage": "student", "steps": 3, "wall_s": 4.0},
    ]
    (tmp_path / "train_summary.json").write_text(json.dumps([{"what": "all", "rows": rows}]))
    st = train_stats(tmp_path)
    assert st["wall_s"]["teacher"] == 2.5 and st["query_positive_fraction"] == 0.3
    assert st["points_per_object"]["pips_s"] == 7.0
    assert common.stage_wall_s(tmp_path, "teacher") == 2.5
    assert st["trained"] == {"student"}  # the sampler only skipped; teacher rows lack steps
    assert train_stats(tmp_path / "none") == {
        "points_per_object": {},
        "wall_s": {},
        "trained": set(),
    }


def test_write_tables_md_csv_paper_and_std(tmp_path: Path) -> None:
    ctx = _ctx(tmp_path, seeds=(0, 1), name="demo")
    ctx.command = "pipspose experiment demo --seeds 2"
    rows = [{"method": "A", "acc": [0.5, 0.7], "note": "x"}, {"method": "B", "acc": [0.1, 0.1]}]
    paper = PaperTable("Table 9", {"A": {"acc": 0.62}})
    res = write_tables(ctx, rows, [("method", "method"), ("acc", "5°5cm"), ("note", "n")],
                       paper, title="Demo", verdict="computed verdict")  # fmt: skip
    md = res.md_path.read_text()
    assert "pipspose experiment demo --seeds 2" in md and "computed verdict" in md
    assert "seeds: [0, 1]" in md and "Table 9" in md and "CPUs" in md
    assert "| 5°5cm | 5°5cm (paper) |" in md
    assert "| A | 0.6 ± 0.14 | 0.62 | x |" in md
    got = list(csv.reader(res.csv_path.open()))
    assert got[0] == ["method", "acc", "acc_std", "note"]
    assert float(got[1][1]) == pytest.approx(0.6) and float(got[2][2]) == 0.0
    assert "frames in every test split" not in md
    ctx.test_frames = 60
    md = write_tables(ctx, rows, [("method", "method")], title="Demo", verdict="v").md_path
    assert "seeds: [0, 1]; 60 frames in every test split" in md.read_text()


def test_test_frames_grow_the_data_and_key_the_eval_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import dataclasses

    from pipspose.data.synthetic import presets

    mini = presets.SynthPreset("tiny", ("mug",), presets._frames(2, 1), 48, 36,
                               instances=1, test_instances=1, chamfer_points=100)  # fmt: skip
    monkeypatch.setitem(presets.PRESETS, "tiny", mini)
    data = common.ensure_data(_ctx(tmp_path))
    assert frame_counts.split_frames(data) == mini.test_frames()
    assert frame_counts.grown_split_frames(data) is None  # the preset's own test set: old key
    train = {p: p.read_bytes() for p in (data / "CAMERA" / "train").rglob("*") if p.is_file()}
    grown = dataclasses.replace(_ctx(tmp_path), test_frames=3)
    assert common.ensure_data(grown) == data
    want = {s: 3 for s in mini.test_frames()}
    assert frame_counts.split_frames(data) == frame_counts.grown_split_frames(data) == want
    assert train and all(p.read_bytes() == b for p, b in train.items())  # train unchanged
    assert len(list((data / "CAMERA" / "test_noise").rglob("*_depth.png"))) == 3
    with pytest.raises(InputError, match="holds 3 frames in each test split.*--test-frames"):
        common.ensure_data(_ctx(tmp_path))  # never a silent shrink (or silent 3 frames)
    with pytest.raises(InputError, match="test frames must be an int >= 1"):
        dataclasses.replace(_ctx(tmp_path), test_frames=0)


def test_difference_verdict_needs_more_than_the_spread() -> None:
    ours, other = {"a": [0.6, 0.62]}, {"a": [0.4, 0.41]}
    assert difference_verdict(ours, other, "a", "c").endswith(": reproduces")
    assert "does not reproduce" in difference_verdict(other, ours, "a", "c")
    noisy = {"a": [0.9, 0.1]}
    assert "does not reproduce" in difference_verdict(noisy, {"a": [0.45, 0.45]}, "a", "c")
    lower = difference_verdict({"e": [1.0, 1.1]}, {"e": [2.0, 2.2]}, "e", "c",
                               higher_better=False)  # fmt: skip
    assert lower.endswith(": reproduces")
    # One seed: no spread to test a lead against, so it is not called a reproduction.
    one = difference_verdict({"a": [0.0625]}, {"a": [0.05]}, "a", "c")
    assert one == "c: difference +1.25 points, one seed: " + ONE_SEED_AHEAD
    assert "does not reproduce" in difference_verdict({"a": [0.05]}, {"a": [0.0625]}, "a", "c")
    # A lead equal to its std is not enough, and both are printed to the same digits
    # (0, 1, 2 objects of 80: mean 1.25 points, std 1.25; was printed "std 1.2").
    tie = difference_verdict({"a": [0.0, 0.0125, 0.025]}, {"a": [0.0, 0.0, 0.0]}, "a", "c")
    assert (
        tie == "c: difference +1.25 points, std 1.25 over 3 seeds: does not reproduce at this scale"
    )


def test_registry_names_and_missing_module(monkeypatch: pytest.MonkeyPatch) -> None:
    want = {"main", "nocs_map", "instance", "ablation", "params_h", "params_rho",
            "params_omega", "robustness", "perturbation", "efficiency", "crosstask",
            "queries"}  # fmt: skip
    assert set(EXPERIMENTS) == want
    for name in ("main", "nocs_map", "ablation", "params_h", "efficiency"):
        assert callable(get_experiment(name))
    with pytest.raises(InputError, match="unknown experiment"):
        get_experiment("nope")
    monkeypatch.setitem(EXPERIMENTS, "ghost", ExperimentSpec("ghost", "pipspose.nope", "run", ""))
    with pytest.raises(InputError, match="not available"):
        get_experiment("ghost")


def test_stale_run_folder_is_moved_aside(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list = []
    monkeypatch.setattr("pipspose.runs.train.run_training", _fake_training(calls))
    ctx = _ctx(tmp_path)
    base = common.base_config(ctx, tmp_path, 0)
    run = ctx.work_dir / "runs" / "s0"
    run.mkdir(parents=True)
    # Same config but other step counts: resumable, kept.
    other_steps = base.with_max_steps(1).to_dict()
    (run / "run_config.json").write_text(json.dumps(other_steps))
    common.train_variant(ctx, tmp_path, 0, "full")
    assert not (run.parent / "s0.stale-1").exists()
    # Another network config: moved aside, nothing deleted.
    (run / "run_config.json").write_text(json.dumps(base.replace(n_points=300).to_dict()))
    common.train_variant(ctx, tmp_path, 0, "full")
    stale = run.parent / "s0.stale-1"
    assert json.loads((stale / "run_config.json").read_text())["n_points"] == 300
    assert (stale / "laptop" / "student" / "checkpoint.pt").is_file()
