"""``pipspose.evaluation.bounds``: the symmetry-aware coordinate RMS against a slow
reference, the centroid row's translation-only summary, the broken verdict."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipspose.evaluation.bounds import (
    CENTROID_ROTATION,
    COORD_SYM_STEPS,
    broken_verdict,
    centroid_summary,
    coord_rms,
    pooled_rms,
)
from pipspose.geometry.rotations import random_rotations
from pipspose.geometry.symmetry import Symmetry


def _coord_rms_naive(pred: np.ndarray, target: np.ndarray, rots: np.ndarray) -> float:
    """The minimum over every rotation, one at a time."""
    best = np.inf
    for S in rots:
        best = min(best, float(np.sqrt(np.mean(np.sum((pred - target @ S.T) ** 2, axis=1)))))
    return best


def test_coord_rms_matches_the_naive_minimum_over_symmetries() -> None:
    g = torch.Generator().manual_seed(0)
    target = torch.rand(3, 50, 3, generator=g, dtype=torch.float64) - 0.5
    # the prediction: the target turned about y by 40 degrees, plus noise
    sym = Symmetry.from_nocs_class(1)  # bottle: continuous about y
    rots = sym.discretised(COORD_SYM_STEPS)
    R40 = rots[40]
    noise = 0.01 * torch.randn(3, 50, 3, generator=g, dtype=torch.float64)
    pred = target @ torch.as_tensor(R40).T + noise
    got = coord_rms(pred, target, torch.as_tensor(rots)[None])
    for b in range(3):
        ref = _coord_rms_naive(pred[b].numpy(), target[b].numpy(), rots)
        assert float(got[b]) == pytest.approx(ref, rel=1e-12)
        assert float(got[b]) < 0.02  # the rotation is absorbed, the noise is left
    # with the identity only (an asymmetric object) the rotation counts in full
    asym = coord_rms(pred, target, torch.eye(3, dtype=torch.float64)[None, None])
    assert float(asym.min()) > 0.1


def test_coord_rms_of_known_noise_is_its_rms() -> None:
    g = torch.Generator().manual_seed(1)
    target = torch.rand(2, 400, 3, generator=g, dtype=torch.float64) - 0.5
    noise = torch.randn(2, 400, 3, generator=g, dtype=torch.float64) * 0.03
    rots = torch.eye(3, dtype=torch.float64)[None, None]
    got = coord_rms(target + noise, target, rots)
    want = noise.square().sum(-1).mean(-1).sqrt()
    assert torch.allclose(got, want, rtol=1e-12, atol=0)
    # an exact prediction of a rotated symmetric object is exactly zero
    R = torch.as_tensor(Symmetry.from_nocs_class(4).discretised(COORD_SYM_STEPS))
    assert float(coord_rms(target @ R[77].T, target, R[None])[0]) < 1e-12
    # but a rotation that is no symmetry is not forgiven
    Rr = random_rotations(1, torch.Generator().manual_seed(2), dtype=torch.float64)[0]
    assert float(coord_rms(target @ Rr.T, target, R[None])[0]) > 0.05
    assert pooled_rms([0.3, 0.4]) == pytest.approx(np.sqrt(0.125))


def test_centroid_summary_is_translation_only() -> None:
    rng = np.random.default_rng(0)
    t = rng.normal(size=(7, 3))
    c = t + rng.normal(size=(7, 3)) * 0.05
    summ = centroid_summary(c, t)
    cm = np.linalg.norm(c - t, axis=1) * 100
    assert summ["trans_err_median_cm"] == pytest.approx(np.median(cm), rel=1e-12)
    assert summ["trans_err_mean_cm"] == pytest.approx(np.mean(cm), rel=1e-12)
    assert summ["count"] == 7 and summ["rotation"] == CENTROID_ROTATION
    for k in ("rot_err_mean_deg", "rot_err_median_deg", "acc_5deg", "acc_5deg5cm"):
        assert summ[k] is None, k


def test_broken_verdict_needs_a_strictly_lower_median() -> None:
    base = {"trans_err_median_cm": 4.0}
    assert broken_verdict({"trans_err_median_cm": 3.99}, base) is None
    for worse in (4.0, 12.5):  # equal is not below: the null pose is the centroid
        reason = broken_verdict({"trans_err_median_cm": worse}, base)
        assert reason is not None and f"{worse:.4g} cm" in reason and "4 cm" in reason
