"""The numbers a learned row is read between: the symmetry-aware error of predicted
canonical coordinates, the trivial centroid baseline's translation-only summary, and the
verdict that calls a learned row *broken* when it does not beat that baseline.

* :func:`coord_rms`: per object, ``sqrt(mean_i ||x_i - S x*_i||^2)`` in canonical units
  (1 = box diagonal) for predicted ``x_i`` and ground-truth ``x*_i = R^T (q_i - t) / s``,
  with ``S`` the symmetry rotation that minimises it (the training loss's
  :func:`pipspose.training.stages.symmetric_target`; a continuous axis is cut into
  :data:`COORD_SYM_STEPS` steps, identity included, so exact coordinates give exactly 0).
  :func:`pooled_rms` pools per-object values as ``sqrt(mean rms^2)`` (the RMS over every
  point when all objects have the same ``N``).
* :func:`centroid_summary`: the translation of the observed points' centroid; the
  centroid has no rotation, so every rotation key is ``None`` (JSON ``null``), never a
  made-up value, and ``rotation`` says why.
* :func:`broken_verdict`: a learned row whose median translation error is not below the
  centroid's is broken.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from pipspose.errors import DegenerateInputError, InputError
from pipspose.evaluation.pose_errors import translation_errors_cm
from pipspose.losses.field import symmetric_target

__all__ = [
    "CENTROID_ROTATION",
    "COORD_SYM_STEPS",
    "broken_verdict",
    "centroid_summary",
    "coord_rms",
    "pooled_rms",
]

#: Steps a continuous symmetry axis is cut into for :func:`coord_rms` (1 degree: the
#: best step is at most 0.5 degrees off the continuous minimum, which adds at most
#: ``0.5 * 0.0087 = 0.004`` canonical units at the box corners).
COORD_SYM_STEPS = 360

#: What the centroid row says instead of a rotation.
CENTROID_ROTATION = "not applicable: the centroid baseline estimates translation only"

#: The rotation keys of a pose summary (null in the centroid row).
_ROTATION_KEYS = ("rot_err_mean_deg", "rot_err_median_deg", "acc_5deg", "acc_5deg5cm",
                  "acc_10deg10cm")  # fmt: skip


def coord_rms(
    pred: torch.Tensor, target: torch.Tensor, sym_rotations: torch.Tensor
) -> torch.Tensor:
    """Symmetry-aware RMS coordinate error of each object (canonical units).

    Args:
        pred, target: ``(B, Q, 3)`` predicted and ground-truth canonical coordinates.
        sym_rotations: ``(B or 1, M, 3, 3)`` symmetry rotations of the canonical frame
            (e.g. ``Symmetry.discretised(COORD_SYM_STEPS)``), identity among them.
    Returns:
        ``(B,)`` float64: the RMS of ``||pred - S target||`` over the ``Q`` points, for
        the ``S`` that minimises it.

    >>> x = torch.tensor([[[0.3, 0.0, 0.0], [0.0, 0.2, 0.0]]], dtype=torch.float64)
    >>> flip = torch.diag(torch.tensor([-1.0, 1.0, -1.0], dtype=torch.float64))
    >>> Rs = torch.stack([torch.eye(3, dtype=torch.float64), flip])[None]
    >>> coord_rms(x @ flip.T, x, Rs).tolist(), round(float(coord_rms(x + 0.1, x, Rs[:, :1])), 6)
    ([0.0], 0.173205)
    """

    if pred.shape != target.shape or pred.dim() != 3 or pred.shape[-1] != 3:
        raise InputError(
            f"pred and target must both have shape (B, Q, 3), got {tuple(pred.shape)} and "
            f"{tuple(target.shape)}"
        )
    p, t = pred.detach().to(torch.float64), target.detach().to(torch.float64)
    tgt = symmetric_target(p, t, sym_rotations.to(torch.float64))
    return (p - tgt).square().sum(-1).mean(-1).sqrt()


def pooled_rms(values: list[float] | np.ndarray) -> float:
    """``sqrt(mean(rms^2))`` of per-object RMS values (NaN for none).

    >>> pooled_rms([0.3, 0.4])  # sqrt((0.09 + 0.16) / 2)
    0.3535533905932738
    """
    a = np.asarray(values, dtype=np.float64)
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def centroid_summary(centroids: np.ndarray, t_gt: np.ndarray) -> dict[str, Any]:
    """Summary of the centroid baseline: translation = ``centroids``.

    Args:
        centroids: ``(n, 3)`` mean of each object's observed points, metres.
        t_gt: ``(n, 3)`` ground-truth translations, metres.
    Returns:
        ``trans_err_mean_cm``, ``trans_err_median_cm``, ``count``; the rotation keys
        (``rot_err_*``, ``acc_5deg``, ``acc_5deg5cm``, ``acc_10deg10cm``) ``None`` and
        ``rotation`` = :data:`CENTROID_ROTATION`.

    >>> c = centroid_summary(np.array([[0.0, 0.0, 1.03]]), np.array([[0.0, 0.0, 1.0]]))
    >>> round(c["trans_err_median_cm"], 6), c["acc_5deg5cm"]
    (3.0, None)
    """
    c, t = np.asarray(centroids, np.float64), np.asarray(t_gt, np.float64)
    if c.ndim != 2 or c.shape[1:] != (3,) or c.shape != t.shape:
        raise InputError(f"centroids and t_gt must be (n, 3), got {c.shape} and {t.shape}")
    if len(c) == 0:
        raise DegenerateInputError("centroids is empty: no translation to summarise")
    cm = translation_errors_cm(c, t)
    out: dict[str, Any] = {
        "trans_err_mean_cm": float(np.mean(cm)),
        "trans_err_median_cm": float(np.median(cm)),
        "count": len(cm),
    }
    out.update(dict.fromkeys(_ROTATION_KEYS), rotation=CENTROID_ROTATION)
    return out


def broken_verdict(learned: dict[str, Any], centroid: dict[str, Any]) -> str | None:
    """Why a learned row is broken, or ``None`` when it is not: its median translation
    error (``trans_err_median_cm``) is not below the centroid baseline's.

    >>> broken_verdict({"trans_err_median_cm": 3.0}, {"trans_err_median_cm": 2.5})
    'learned translation median 3 cm is not below the centroid baseline 2.5 cm'
    >>> broken_verdict({"trans_err_median_cm": 1.0}, {"trans_err_median_cm": 2.5}) is None
    True
    """
    mine, base = float(learned["trans_err_median_cm"]), float(centroid["trans_err_median_cm"])
    if mine < base:
        return None
    return (
        f"learned translation median {mine:.4g} cm is not below the centroid baseline {base:.4g} cm"
    )
