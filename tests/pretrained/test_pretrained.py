import json
import shutil

import pytest
import torch

from pipspose.configs import field_preset
from pipspose.errors import DataFormatError
from pipspose.models.field import ImplicitField
from pipspose.pose.estimator import PoseEstimator
from pipspose.pretrained import (
    PRETRAINED,
    default_field,
    export_run,
    pretrained_dir,
    resolve_run,
)
from pipspose.training.checkpoint import load_checkpoint, save_checkpoint


def _teacher_run(run, cats=("mug",)):
    torch.manual_seed(0)
    cfg = field_preset("vn", input_scale=0.5)
    (run).mkdir(parents=True, exist_ok=True)
    (run / "run_config.json").write_text(json.dumps({"preset": "cpu"}))
    for c in cats:
        data = {"category": c, "num_objects": 2, "num_points": 384, "diagonal": 1.0}
        save_checkpoint(
            run / c / "teacher" / "checkpoint.pt",
            model=ImplicitField(cfg).state_dict(),
            optimizer={"state": {"m": torch.randn(1000)}},
            rng={"torch": torch.get_rng_state()},
            step=7,
            config={
                "stage": {
                    "kind": "field",
                    "field": cfg.to_dict(),
                    "data": data,
                    "strategy": "dense",
                }
            },
        )
    return run


def test_export_keeps_weights_and_config_only(tmp_path):
    run = _teacher_run(tmp_path / "run", ("mug", "bottle"))
    out = tmp_path / "shipped"
    written = export_run(run, out, ["bottle", "mug"], ["teacher"])
    assert len(written) == 2
    src = load_checkpoint(run / "mug" / "teacher" / "checkpoint.pt")
    dst = load_checkpoint(out / "mug" / "teacher" / "checkpoint.pt")
    assert dst.optimizer is None and dst.rng is None
    assert dst.step == 7 and dst.config == src.config
    assert all(torch.equal(src.model[k], dst.model[k]) for k in src.model)
    assert (out / "run_config.json").read_text() == (run / "run_config.json").read_text()
    assert (out / "mug" / "teacher" / "checkpoint.pt").stat().st_size < (
        run / "mug" / "teacher" / "checkpoint.pt"
    ).stat().st_size


def test_export_names_a_missing_checkpoint(tmp_path):
    run = _teacher_run(tmp_path / "run")
    with pytest.raises(DataFormatError, match="laptop"):
        export_run(run, tmp_path / "o", ["laptop"], ["teacher"])


def test_a_teacher_only_run_defaults_to_its_teacher(tmp_path):
    run = _teacher_run(tmp_path / "run")
    assert default_field(run) == "teacher"
    shutil.copytree(run / "mug" / "teacher", run / "mug" / "student")
    assert default_field(run) == "student"


def test_from_run_estimates_with_the_teacher_of_a_teacher_only_run(tmp_path):
    run = _teacher_run(tmp_path / "run")
    est = PoseEstimator.from_run(run, category="mug", queries="observed")
    g = torch.Generator().manual_seed(0)
    pts = torch.randn(1, 500, 3, generator=g, dtype=torch.float64) * 0.2
    pts[..., 2] += 1.5
    res = est.estimate(pts)
    assert res.R.shape == (1, 3, 3)


def test_pretrained_name_resolves_to_the_package_folder():
    assert resolve_run("some/run").as_posix() == "some/run"
    if (pretrained_dir() / "run_config.json").is_file():
        assert resolve_run(PRETRAINED) == pretrained_dir()
    else:
        with pytest.raises(DataFormatError, match="pretrained"):
            resolve_run(PRETRAINED)


def test_validated_estimator_settings_apply_and_overrides_win(tmp_path):
    from pipspose.pose.settings import read_settings, write_settings

    run = _teacher_run(tmp_path / "run")
    field_dir = run / "mug" / "teacher"
    assert PoseEstimator.from_run(run, category="mug").config.queries == "dense"
    write_settings(field_dir, {"queries": "observed", "ransac_threshold": 0.2}, chosen_on="v")
    est = PoseEstimator.from_run(run, category="mug")
    assert (est.config.queries, est.config.ransac_threshold) == ("observed", 0.2)
    est = PoseEstimator.from_run(run, category="mug", ransac_threshold=0.05)
    assert est.config.ransac_threshold == 0.05
    # exported with the weights
    export_run(run, tmp_path / "o", ["mug"], ["teacher"])
    assert read_settings(tmp_path / "o" / "mug" / "teacher") == read_settings(field_dir)


@pytest.mark.parametrize(
    "text, match",
    [
        ('{"settings": {"queries": 3}}', "queries must be a str"),
        ('{"settings": {"bogus": 1}}', "unknown estimator setting"),
        ("[1]", "expected"),
        ("{not json", "unreadable"),
    ],
)
def test_bad_estimator_settings_name_the_file(tmp_path, text, match):
    from pipspose.pose.settings import read_settings

    (tmp_path / "estimator.json").write_text(text)
    with pytest.raises(DataFormatError, match=match) as err:
        read_settings(tmp_path)
    assert "estimator.json" in str(err.value)


@pytest.mark.skipif(
    not (pretrained_dir() / "run_config.json").is_file(), reason="no shipped pretrained run"
)
def test_the_shipped_model_estimates_bottles_better_than_the_centroid(tmp_path):
    """The shipped bottle teacher on fresh frames of the cpu benchmark (seed 7): accurate
    rotation, and translation far better than the observed points' centroid."""
    from pipspose.data.synthetic import generate as gen
    from pipspose.runs.evaluate import evaluate_synth
    from pipspose.testing import torch_threads

    preset = gen.SynthPreset("pt", ("bottle",), gen._frames(1, 4), instances=1, test_instances=2)
    data = gen.generate_dataset(tmp_path, preset, "nocs", seed=7, workers=1, progress=False,
                                figure=False)  # fmt: skip
    with torch_threads(1):
        out = evaluate_synth(PRETRAINED, tmp_path, None, ["bottle"], ["test_noise"])
    assert out["student"] == "teacher" and out["count"] == 4
    assert out["rot_err_median_deg"] < 10.0
    centroid = out["bounds"]["centroid"]["trans_err_median_cm"]
    assert out["trans_err_median_cm"] < 0.5 * centroid
    assert out["coord_rms"] < 0.1
    del data


@pytest.mark.skipif(
    not (pretrained_dir() / "run_config.json").is_file(), reason="no shipped pretrained run"
)
def test_the_shipped_run_has_sampler_student_and_a_choice_per_category():
    """Issue 19: teacher, PIPS sampler and PIPS-S student for bottle, laptop and mug,
    each category's field chosen on validation data, all within 40 MB."""
    from pipspose.pretrained import field_choice

    run = pretrained_dir()
    size = sum(p.stat().st_size for p in run.rglob("*") if p.is_file())
    assert size < 40e6
    for c in ("bottle", "laptop", "mug"):
        for f in ("teacher", "sampler", "student"):
            assert (run / c / f / "checkpoint.pt").is_file(), (c, f)
        choice = field_choice(run, c)
        assert choice is not None and choice["field"] in ("teacher", "student")
        val = choice["validation"]
        better = val["student"]["acc_5deg5cm"] >= val["teacher"]["acc_5deg5cm"]
        assert (choice["field"] == "student") == better  # the rule, as recorded
        assert PoseEstimator.from_run(PRETRAINED, category=c).field_name == choice["field"]
        est = PoseEstimator.from_run(PRETRAINED, category=c, student="student")
        assert est.sampler is not None and est.config.queries == "pips"
