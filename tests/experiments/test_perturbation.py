"""``pipspose experiment perturbation`` (:mod:`pipspose.experiments.perturbation`)."""

from __future__ import annotations

import csv

import pytest

from pipspose.experiments import perturbation as pt
from pipspose.experiments.common import ExperimentContext


def test_robust_within_uses_tolerance_and_seed_spread():
    assert pt.robust_within([0.6], [0.56])[0]
    assert not pt.robust_within([0.6], [0.5])[0]
    # a large seed spread widens the tolerance to 2 std
    ok, drop = pt.robust_within([0.6, 0.6], [0.6, 0.36])
    assert ok and drop == pytest.approx(0.12)


def test_run_converts_centimetres_and_reuses_the_default_student(tmp_path, monkeypatch):
    ctx = ExperimentContext("perturbation", "tiny", [0], tmp_path / "out", tmp_path / "work")
    trained: list[tuple[str, dict]] = []
    tested: list[tuple[float, float]] = []

    def fake_train(c, data, seed, label, **ov):
        trained.append((label, ov))
        return tmp_path / label, "student" if not ov else "field_x", 1.0

    def fake_eval(c, run, data, name):
        # training noise hurts linearly, dropout not at all
        noise = next((ov.get("noise", 0.02) for lab, ov in trained if tmp_path / lab == run), 0.02)
        return {"all": {"acc_5deg5cm": 0.6 - 5 * abs(noise - 0.02), "acc_5deg": 0.7,
                        "rot_err_median_deg": 3.0, "trans_err_median_cm": 1.0, "num_pips_s": 9}}  # fmt: skip

    def fake_pert(c, run, data, noise_cm, dropout, student="student"):
        tested.append((noise_cm, dropout))
        return {"acc_5deg5cm": 0.6 - 0.1 * noise_cm, "acc_5deg": 0.7, "rot_err_median_deg": 3.0,
                "trans_err_median_cm": 1.0, "num_pips_s": 9 * (1 - dropout)}  # fmt: skip

    monkeypatch.setattr(pt, "ensure_data", lambda c: tmp_path)
    monkeypatch.setattr(pt, "train_variant", fake_train)
    monkeypatch.setattr(pt, "evaluate", fake_eval)
    monkeypatch.setattr(pt, "evaluate_perturbed", fake_pert)
    monkeypatch.setattr(pt, "_category_diagonal", lambda run: 0.5)  # a 0.5 m category
    monkeypatch.setattr(pt, "base_config", lambda c, d, s: type("C", (), {"noise": 0.02})())
    res = pt.run(ctx)
    noises = sorted(ov["noise"] for _, ov in trained if "noise" in ov)
    # 0, 0.5 and 2 cm on a 0.5 m diagonal; 1 cm = 0.02 is the default student, reused
    assert noises == pytest.approx([0.0, 0.01, 0.04])
    assert sorted(ov["pips_dropout"] for _, ov in trained if "pips_dropout" in ov) == [
        0.1,
        0.3,
        0.5,
    ]
    assert set(tested) == {(n, 0.0) for n in pt.NOISES_CM} | {(0.0, p) for p in pt.DROPOUTS}
    with res.csv_path.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 16
    assert "at test: 1 cm noise costs +0.100" in res.verdict
    assert res.figures[0].is_file()
    assert "note:" not in res.verdict  # 9 PIPS-S points per object: no fallback


def test_skip_train_evaluates_the_test_time_rows_only(tmp_path, monkeypatch):
    ctx = ExperimentContext(
        "perturbation", "tiny", [0, 1], tmp_path / "out", tmp_path / "work", skip=("train",)
    )
    trained: list[tuple[int, str]] = []
    summ = {"acc_5deg5cm": 0.5, "acc_5deg": 0.6, "rot_err_median_deg": 4.0,
            "trans_err_median_cm": 1.0, "num_pips_s": 9}  # fmt: skip

    def fake_train(c, d, seed, label, **ov):
        trained.append((seed, label))
        return tmp_path, "student", 1.0

    monkeypatch.setattr(pt, "ensure_data", lambda c: tmp_path)
    monkeypatch.setattr(pt, "train_variant", fake_train)
    monkeypatch.setattr(pt, "evaluate", lambda *a: pytest.fail("no training-time row"))
    monkeypatch.setattr(pt, "evaluate_perturbed", lambda *a, **k: summ)
    monkeypatch.setattr(pt, "_category_diagonal", lambda run: 1.0)
    monkeypatch.setattr(pt, "base_config", lambda c, d, s: type("C", (), {"noise": 0.01})())
    res = pt.run(ctx)
    assert trained == [(0, "full"), (1, "full")]  # the full student of each seed only
    rows = list(csv.DictReader(res.csv_path.open()))
    assert len(rows) == 8 and {r["when"] for r in rows} == {"test"}
    assert "at test: 1 cm noise costs +0.000" in res.verdict and "at train" not in res.verdict
    assert "(--skip train)" in res.md_path.read_text()
    assert res.figures[0].is_file()


def test_verdict_is_inconclusive_without_accuracy(tmp_path, monkeypatch):
    ctx = ExperimentContext("perturbation", "tiny", [0], tmp_path / "out", tmp_path / "work")
    zero = {"acc_5deg5cm": 0.0, "acc_5deg": 0.0, "rot_err_median_deg": 90.0,
            "trans_err_median_cm": 50.0, "num_pips_s": 0}  # fmt: skip
    monkeypatch.setattr(pt, "ensure_data", lambda c: tmp_path)
    monkeypatch.setattr(
        pt, "train_variant", lambda c, d, s, label, **ov: (tmp_path, "student", 1.0)
    )
    monkeypatch.setattr(pt, "evaluate", lambda c, r, d, n: {"all": zero})
    monkeypatch.setattr(pt, "evaluate_perturbed", lambda *a, **k: zero)
    monkeypatch.setattr(pt, "_category_diagonal", lambda run: 1.0)
    monkeypatch.setattr(pt, "base_config", lambda c, d, s: type("C", (), {"noise": 0.01})())
    v = pt.run(ctx).verdict
    assert v.count("inconclusive") == 2 and "reproduces" not in v
    assert "fell back from P_S" in v


@pytest.mark.slow
def test_end_to_end_tiny(tmp_path):
    from pipspose.cli import main

    rc = main(["experiment", "perturbation", "--preset", "tiny", "--max-steps", "2",
               "--work", str(tmp_path / "w"), "--out", str(tmp_path / "o")])  # fmt: skip
    assert rc == 0
    assert (tmp_path / "o" / "perturbation.csv").is_file()
