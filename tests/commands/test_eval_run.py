"""``pipspose eval synth|nocs|bop --run RUN --data DIR``: a run of random-weight
networks on a mini synthetic dataset (file formats, keys, failures recorded, errors),
perfect predictions scored perfectly, and (slow) a real 2-step ``train all`` run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipspose.cli import main
from pipspose.data.bop_io import ModelInfo
from pipspose.evaluation.nocs_map import compute_nocs_map
from pipspose.evaluation.nocs_results import image_result_from_dict, read_results
from pipspose.runs.eval_export import bop_estimates, nocs_records
from pipspose.runs.evaluate import (
    TEST_SPLITS,
    ObjectResult,
    summarize_results,
    synth_samples,
)
from pipspose.testing import N_POINTS, make_mini_data, make_random_run


@pytest.fixture(scope="module")
def mini_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_mini_data(tmp_path_factory.mktemp("mini_eval_data"))


@pytest.fixture(scope="module")
def random_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run folder with random-weight student and sampler checkpoints, written in the
    trainer's checkpoint format (what `pipspose train` leaves)."""
    return make_random_run(tmp_path_factory.mktemp("random_run"))


def test_eval_synth_writes_every_key(mini_data: Path, random_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    rc = main(["eval", "synth", "--run", str(random_run), "--data", str(mini_data),
               "--json-out", str(out), "--ransac-iters", "16"])  # fmt: skip
    assert rc == 0
    js = json.loads(out.read_text())
    for k in ("rot_err_mean_deg", "rot_err_median_deg", "trans_err_mean_cm",
              "trans_err_median_cm", "acc_5deg", "acc_5deg5cm", "num_pips_c", "num_pips_s"):  # fmt: skip
        assert isinstance(js[k], float), k
        for split in TEST_SPLITS:
            assert k in js["per_split"][split]
    assert js["count"] == 2 * len(TEST_SPLITS)  # 2 frames per subset, one mug each
    assert js["count"] == len(js["objects"]) and "mug" in js["per_category"]
    # Random weights: failures are recorded as misses, never dropped.
    assert sum(js["query_source"].values()) == js["count"]
    assert js["failed"] == sum(o["failed"] is not None for o in js["objects"])


def test_queries_option_cross_evaluates_a_field(
    mini_data: Path, random_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--queries`` overrides where the student is queried: dense points (1024, no
    sampler needed) or the observed points, recorded per category and per object."""
    import shutil

    no_sampler = tmp_path / "no_sampler"
    shutil.copytree(random_run, no_sampler)
    (no_sampler / "mug" / "sampler" / "checkpoint.pt").unlink()
    for mode, n in (("dense", 1024), ("observed", N_POINTS)):
        out = tmp_path / f"{mode}.json"
        assert main(["eval", "synth", "--run", str(no_sampler), "--data", str(mini_data),
                     "--json-out", str(out), "--ransac-iters", "16",
                     "--queries", mode]) == 0  # fmt: skip
        js = json.loads(out.read_text())
        assert js["queries"] == {"mug": mode}
        done = [o for o in js["objects"] if o["failed"] is None]  # random weights
        assert done and {o["query_source"] for o in done} == {mode}
        assert all(0 < o["num_queries"] <= n for o in done)
        assert max(o["num_queries"] for o in done) > n // 2
    # The default for a PIPS student still needs its sampler, and says so.
    assert main(["eval", "synth", "--run", str(no_sampler), "--data", str(mini_data)]) == 2
    assert "pipspose train sampler" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["eval", "synth", "--run", str(random_run), "--data", str(mini_data),
              "--queries", "everywhere"])  # fmt: skip
    assert exc.value.code == 2
    assert "invalid choice: 'everywhere'" in capsys.readouterr().err


def test_set_reaches_the_estimator(
    mini_data: Path, random_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--set KEY=VALUE`` sets any EstimatorConfig field: 300 dense queries per object
    (the default is 1024); unknown keys, bad values and run-owned keys are one-line
    errors."""
    out = tmp_path / "set.json"
    assert main(["eval", "synth", "--run", str(random_run), "--data", str(mini_data),
                 "--json-out", str(out), "--set", "ransac_iters=16", "--set", "queries=dense",
                 "--set", "num_dense_queries=300"]) == 0  # fmt: skip
    js = json.loads(out.read_text())
    done = [o for o in js["objects"] if o["failed"] is None]
    assert done and {o["num_queries"] for o in done} <= set(range(3, 301))
    assert max(o["num_queries"] for o in done) > 150
    for bad, msg in (("ransac_iter=3", "did you mean ransac_iters"),
                     ("ransac_iters=many", "expected a value of type int"),
                     ("object_scale=2", "set by the run folder"),
                     ("queries=everywhere", "queries must be")):  # fmt: skip
        capsys.readouterr()
        assert main(["eval", "synth", "--run", str(random_run), "--data", str(mini_data),
                     "--set", bad]) == 2  # fmt: skip
        assert msg in capsys.readouterr().err, bad


def test_eval_nocs_run_writes_a_readable_results_file(
    mini_data: Path, random_run: Path, tmp_path: Path
) -> None:
    res, score = tmp_path / "nocs.json", tmp_path / "map.json"
    rc = main(["eval", "nocs", "--run", str(random_run), "--data", str(mini_data),
               "--split", "test_noise", "--results-out", str(res), "--json-out", str(score),
               "--ransac-iters", "16"])  # fmt: skip
    assert rc == 0
    recs = read_results(res)
    assert len(recs) == 2 and all(int(r.gt_class_ids[0]) == 6 for r in recs)
    assert "headline" in json.loads(score.read_text())


def test_perfect_predictions_score_perfectly(mini_data: Path) -> None:
    results = []
    for split, s in synth_samples(mini_data, TEST_SPLITS[:2], N_POINTS):
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = s.scale * s.R, s.t
        cov = np.diag([1e-4] * 3 + [1e-6] * 3)
        results.append(
            ObjectResult(s, split, M, s.size / s.scale, cov, 20, 5, "pips_s", 1.0, (0.1, 0.2, 0.3))
        )
    summ = summarize_results(results)
    assert summ["rot_err_mean_deg"] == pytest.approx(0.0, abs=1e-5)
    assert summ["acc_5deg5cm"] == 1.0 and summ["num_pips_s"] == 5.0
    assert summ["latency_per_object"]["total"]["median_ms"] == pytest.approx(600.0)
    recs = [image_result_from_dict(r, "mem", i) for i, r in enumerate(nocs_records(results))]
    m = compute_nocs_map(recs).headline()["mug"]
    assert m["IoU75"] == pytest.approx(1.0) and m["5d2cm"] == pytest.approx(1.0)


def test_bop_estimates_map_the_box_frame_back_to_the_model_frame(mini_data: Path) -> None:
    _, s = next(iter(synth_samples(mini_data, ["test_noise"], N_POINTS)))
    info = ModelInfo(100.0, np.array([-10.0, -20.0, -5.0]), np.array([30.0, 60.0, 20.0]))
    R_model = s.R
    t_model_mm = np.array([5.0, -3.0, 700.0])
    centre_mm = info.min_xyz + info.size_xyz / 2
    diag = np.linalg.norm(info.size_xyz) / 1000
    M = np.eye(4)
    M[:3, :3] = diag * R_model
    M[:3, 3] = (R_model @ centre_mm + t_model_mm) / 1000
    s.obj_id, s.category = 1, None
    s.source = "test/000002/000017#gt0"
    r = ObjectResult(s, "test", M, np.ones(3), np.eye(6), 1, 1, "pips_s", 0.5, (0.1, 0.1, 0.1))
    (est,) = bop_estimates([r], {1: info})
    assert (est.scene_id, est.im_id, est.obj_id) == (2, 17, 1)
    assert np.allclose(est.R, R_model) and np.allclose(est.t, t_model_mm)
    assert est.time == pytest.approx(0.3)


def test_bad_runs_and_data_give_one_line_errors(
    mini_data: Path, random_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cases = [
        (["eval", "synth", "--run", str(tmp_path / "nope"), "--data", str(mini_data)],
         "run folder not found"),
        (["eval", "synth", "--run", str(random_run), "--data", str(tmp_path)],
         "no test subset"),
        (["eval", "synth", "--run", str(random_run), "--data", str(mini_data),
          "--category", "laptop"], "not trained"),
        (["eval", "nocs", "--run", str(random_run)], "--run and --data go together"),
        (["eval", "nocs", "x.json", "--run", str(random_run), "--data", str(mini_data)],
         "not both"),
        (["eval", "bop"], "usage: pipspose eval bop"),
    ]  # fmt: skip
    for argv, msg in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, (argv, err)


def test_missing_and_corrupt_checkpoints_are_named(
    mini_data: Path, random_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(random_run, broken)
    (broken / "mug" / "sampler" / "checkpoint.pt").unlink()
    assert main(["eval", "synth", "--run", str(broken), "--data", str(mini_data)]) == 2
    err = capsys.readouterr().err
    assert "sampler/checkpoint.pt" in err and "pipspose train sampler" in err
    (broken / "mug" / "sampler" / "checkpoint.pt").write_bytes(b"not a checkpoint")
    assert main(["eval", "synth", "--run", str(broken), "--data", str(mini_data)]) == 2
    assert "sampler/checkpoint.pt" in capsys.readouterr().err


@pytest.mark.slow
def test_real_tiny_run_end_to_end(mini_data: Path, tmp_path: Path) -> None:
    """`pipspose train all --preset tiny --max-steps 2`, then every --run evaluation."""
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "pipspose", "train", "all", "--preset", "tiny",
           "--data", str(mini_data), "--out", str(run), "--max-steps", "2",
           "--category", "mug"]  # fmt: skip
    subprocess.run(cmd, check=True, timeout=1200)
    out = tmp_path / "eval.json"
    assert main(["eval", "synth", "--run", str(run), "--data", str(mini_data),
                 "--json-out", str(out)]) == 0  # fmt: skip
    js = json.loads(out.read_text())
    assert js["count"] == 2 * len(TEST_SPLITS)
    assert main(["eval", "nocs", "--run", str(run), "--data", str(mini_data),
                 "--results-out", str(tmp_path / "n.json")]) == 0  # fmt: skip
    assert len(read_results(tmp_path / "n.json")) == js["count"]
