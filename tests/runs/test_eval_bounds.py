"""The bound rows of ``pipspose eval synth`` (:mod:`pipspose.runs.eval_bounds`) on
the mini synthetic dataset: the oracle fits ground truth at the estimator's own points
through the estimator's own fit and reads ~0; the centroid row is the centroid's
translation error, recomputed here; ``coord_rms`` of a field that returns ground truth
plus a known error is that error; a learned row worse than the centroid is broken."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import torch
from torch import nn

import pipspose.pose.estimator as estimator_mod
from pipspose.cli import main
from pipspose.data.types import Sample
from pipspose.evaluation.bounds import COORD_SYM_STEPS
from pipspose.evaluation.pose_errors import rotation_errors_deg, translation_errors_cm
from pipspose.pose.estimator import EstimatorConfig, PoseEstimator
from pipspose.runs import evaluate as eval_run
from pipspose.runs.evaluate import TEST_SPLITS, estimate_samples, synth_samples
from pipspose.testing import N_POINTS, make_mini_data, make_random_run
from tests.pose.fakes import GridSampler

AMP = 0.02
"""Amplitude of the fake field's known coordinate error ``AMP * sin(20 q)``."""


@pytest.fixture(scope="module")
def mini_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_mini_data(tmp_path_factory.mktemp("bounds_data"))


@pytest.fixture(scope="module")
def samples(mini_data: Path) -> list[tuple[str, Sample]]:
    """What ``eval synth`` estimates (same ``N``, same subsampling seed)."""
    return list(synth_samples(mini_data, TEST_SPLITS, N_POINTS, 0))


def _key(p: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(p, np.float64)[:4].ravel())


class GtPlusErrorField(nn.Module):
    """The ground-truth canonical coordinates of the object whose cloud it is given, plus
    the known error ``amp * sin(20 q) + offset`` (it depends on the query point, so the
    coordinates at the observed points and at the PIPS points differ); ``collapse``: every
    coordinate 0 (no pose can be fitted)."""

    def __init__(
        self,
        samples: list[Sample],
        amp: float = AMP,
        offset: tuple[float, ...] = (0, 0, 0),
        collapse: bool = False,
    ) -> None:
        super().__init__()
        self.poses = {_key(s.points): (s.R, s.t, s.scale) for s in samples}
        self.amp, self.offset = amp, torch.tensor(offset, dtype=torch.float64)
        self.collapse = collapse
        self.dummy = nn.Parameter(torch.zeros((), dtype=torch.float64))

    def forward(self, points: torch.Tensor, queries: torch.Tensor, rgb_feats: Any = None) -> Any:
        xs = []
        for b in range(points.shape[0]):
            R, t, s = (torch.as_tensor(v, dtype=torch.float64) for v in self.poses[_key(points[b])])
            xs.append((queries[b] - t) @ R / s)
        x = torch.stack(xs) + self.amp * torch.sin(20 * queries) + self.offset
        if self.collapse:
            x = torch.zeros_like(x)
        cov = 1e-4 * torch.eye(3, dtype=torch.float64).expand(*queries.shape[:2], 3, 3)
        return SimpleNamespace(coords=x, cov=cov)


def _estimator(field: nn.Module, queries: str = "pips") -> PoseEstimator:
    cfg = EstimatorConfig(object_scale=1.0, n_points=N_POINTS, ransac_iters=16, queries=queries)
    return PoseEstimator(field, GridSampler(h=6, n_c=40, n_s=12), cfg)


def _errors(M: np.ndarray, samples: list[Sample]) -> tuple[np.ndarray, np.ndarray]:
    Mg = np.stack(
        [np.block([[s.scale * s.R, s.t[:, None]], [np.zeros((1, 3)), 1]]) for s in samples]
    )
    sym = np.array([s.symmetry.axis is not None for s in samples])
    return rotation_errors_deg(M, Mg, sym), translation_errors_cm(M, Mg)


def _eval_cli(
    monkeypatch: pytest.MonkeyPatch, est: PoseEstimator, data: Path, out: Path
) -> dict[str, Any]:
    """``pipspose eval synth`` with ``est`` as the run's mug estimator."""
    monkeypatch.setattr(eval_run, "load_estimators", lambda *a, **k: {"mug": est})
    assert main(["eval", "synth", "--run", str(out.parent), "--data", str(data),
                 "--json-out", str(out)]) == 0  # fmt: skip
    return json.loads(out.read_text())


def test_oracle_fits_ground_truth_at_the_estimators_points_through_its_fit(
    samples: list[tuple[str, Sample]], monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[tuple[Any, ...]] = []
    real = estimator_mod.fit_similarities

    def spy(coords, queries, valid, cov, gens, scale, **kw):  # type: ignore[no-untyped-def]
        calls.append((coords.clone(), queries.clone(), valid.clone(), cov, scale, kw))
        return real(coords, queries, valid, cov, gens, scale, **kw)

    monkeypatch.setattr(estimator_mod, "fit_similarities", spy)
    objs = [s for _, s in samples]
    est = _estimator(GtPlusErrorField(objs))
    results, _ = estimate_samples({"mug": est}, samples, batch_size=8, bounds=True)
    assert len(results) == 8 and len(calls) == 2 * len(TEST_SPLITS)  # learned, oracle per batch
    for learned, oracle in zip(calls[::2], calls[1::2]):
        assert torch.equal(learned[1], oracle[1]) and torch.equal(learned[2], oracle[2])
        assert learned[3] is oracle[3] and learned[4:] == oracle[4:]  # same cov, settings
        assert learned[5]["ransac_iters"] == 16
        assert learned[1].shape[1] == 12  # the 12 PIPS points, not the 200 observed ones
        assert (learned[0] - oracle[0]).abs().max() > 1e-3  # only the coordinates differ
    assert {r.query_source for r in results} == {"pips_s"}
    rot, cm = _errors(np.stack([r.M_oracle for r in results]), objs)
    assert rot.max() < 1e-4 and cm.max() < 1e-6
    rot_l, cm_l = _errors(np.stack([r.M_pred for r in results]), objs)
    assert rot_l.max() > 100 * rot.max() and cm_l.max() > 1e-3


def test_oracle_survives_a_failed_learned_estimate(samples: list[tuple[str, Sample]]) -> None:
    """A field whose coordinates collapse to one point admits no pose: the learned row
    records the null pose, the oracle still fits the same points and reads ~0."""
    objs = [s for _, s in samples]
    field = GtPlusErrorField(objs, amp=0.0, collapse=True)
    results, _ = estimate_samples({"mug": _estimator(field)}, samples[:2], bounds=True)
    assert all(r.failed is not None for r in results)
    assert all(r.oracle_failed is None for r in results)
    rot, cm = _errors(np.stack([r.M_oracle for r in results]), objs[:2])
    assert rot.max() < 1e-4 and cm.max() < 1e-6


def test_random_run_is_broken_between_a_perfect_oracle_and_the_centroid(
    mini_data: Path, samples: list[tuple[str, Sample]], tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    """The real networks (random weights) through the CLI: the centroid row equals the
    centroid's error recomputed here, the oracle is ~0, the learned row is broken."""
    run = make_random_run(tmp_path / "run")
    out = tmp_path / "eval.json"
    assert main(["eval", "synth", "--run", str(run), "--data", str(mini_data),
                 "--json-out", str(out), "--ransac-iters", "16"]) == 0  # fmt: skip
    js = json.loads(out.read_text())
    cm = {sp: [] for sp in TEST_SPLITS}  # type: dict[str, list[float]]
    for sp, s in samples:
        cm[sp].append(100 * float(np.linalg.norm(s.points.astype(np.float64).mean(0) - s.t)))
    everything = sum(cm.values(), [])
    cent = js["bounds"]["centroid"]
    assert cent["count"] == js["count"] == len(everything)
    assert cent["trans_err_median_cm"] == pytest.approx(np.median(everything), rel=1e-12)
    assert cent["trans_err_mean_cm"] == pytest.approx(np.mean(everything), rel=1e-12)
    for sp in TEST_SPLITS:
        row = cent["per_split"][sp]
        assert row["trans_err_median_cm"] == pytest.approx(np.median(cm[sp]), rel=1e-12)
        assert row["rot_err_median_deg"] is None and row["acc_5deg5cm"] is None
    assert cent["rot_err_mean_deg"] is None and "not applicable" in cent["rotation"]
    orc = js["bounds"]["oracle"]
    assert orc["acc_5deg5cm"] == 1.0 and orc["failed"] == 0
    assert orc["rot_err_mean_deg"] < 1e-3 and orc["trans_err_mean_cm"] < 1e-6
    assert set(orc["per_split"]) == set(js["per_split"]) and "mug" in orc["per_category"]
    # the random field is far worse than the centroid
    assert js["trans_err_median_cm"] > cent["trans_err_median_cm"]
    assert js["broken"] is True and f"{cent['trans_err_median_cm']:.4g} cm" in js["broken_reason"]
    assert js["per_category"]["mug"]["broken"] is True
    printed = capsys.readouterr().out
    assert "BROKEN all: learned translation median" in printed
    lines = printed.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("all "))
    assert "learned" in lines[i] and "coord_rms=" in lines[i]
    assert lines[i + 1].split()[0] == "oracle" and lines[i + 2].split()[0] == "centroid"
    assert "rot_err_mean_deg=n/a" in lines[i + 2]
    assert all(o["coord_rms"] is not None and o["M_oracle"] is not None for o in js["objects"])


def _coord_rms_reference(s: Sample) -> float:
    """``coord_rms`` of :class:`GtPlusErrorField` at the observed points, the slow way."""
    p = s.points.astype(np.float64)
    gt = (p - s.t) @ s.R / s.scale
    pred = gt + AMP * np.sin(20 * p)
    rots = s.symmetry.discretised(COORD_SYM_STEPS)
    return min(float(np.sqrt(np.mean(np.sum((pred - gt @ S.T) ** 2, 1)))) for S in rots)


def test_coord_rms_of_ground_truth_plus_known_error(
    mini_data: Path, samples: list[tuple[str, Sample]], tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    objs = [s for _, s in samples]
    js = _eval_cli(monkeypatch, _estimator(GtPlusErrorField(objs)), mini_data, tmp_path / "e.json")
    ref = [_coord_rms_reference(s) for s in objs]
    assert [o["coord_rms"] for o in js["objects"]] == pytest.approx(ref, rel=1e-9)
    # at the observed points, not at the 12 PIPS points the pose was fitted on
    assert {o["num_queries"] for o in js["objects"]} == {12}
    assert js["coord_rms"] == pytest.approx(np.sqrt(np.mean(np.square(ref))), rel=1e-9)
    assert js["per_category"]["mug"]["coord_rms"] == pytest.approx(js["coord_rms"])
    for sp in TEST_SPLITS:
        want = [r for (split, _), r in zip(samples, ref) if split == sp]
        assert js["per_split"][sp]["coord_rms"] == pytest.approx(
            np.sqrt(np.mean(np.square(want))), rel=1e-9
        )
    assert 0.5 * AMP < min(ref) and max(ref) < 2 * AMP
    # a near-perfect field beats the centroid: not broken
    assert js["broken"] is False and js["broken_reason"] is None
    assert "BROKEN" not in capsys.readouterr().out


def test_a_field_worse_than_the_centroid_is_broken(
    mini_data: Path, samples: list[tuple[str, Sample]], tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    """A whole-diagonal canonical offset moves every fitted translation by ``s`` = 1 m,
    more than any centroid (inside the box, at most half its diagonal away)."""
    objs = [s for _, s in samples]
    field = GtPlusErrorField(objs, amp=0.0, offset=(0.6, 0.8, 0.0))
    js = _eval_cli(monkeypatch, _estimator(field), mini_data, tmp_path / "e.json")
    assert js["trans_err_median_cm"] == pytest.approx(100.0, rel=1e-6)
    assert js["bounds"]["centroid"]["trans_err_median_cm"] < 50
    assert js["broken"] is True and "100 cm" in js["broken_reason"]
    assert all(js["per_split"][sp]["broken"] for sp in TEST_SPLITS)
    # |offset| = 1 at every asymmetric object; the hidden-handle mug's rotations about y
    # absorb part of its x component
    for o, s in zip(js["objects"], objs):
        if s.symmetry.axis is None:
            assert o["coord_rms"] == pytest.approx(1.0, rel=1e-9)
        else:
            assert o["coord_rms"] < 0.99
    assert "BROKEN all:" in capsys.readouterr().out
