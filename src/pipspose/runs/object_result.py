"""One estimated test object of an evaluation (:mod:`pipspose.runs.evaluate`), with its
bound rows (:mod:`pipspose.runs.eval_bounds`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipspose.data.types import Sample

__all__ = ["ObjectResult"]


@dataclass
class ObjectResult:
    """One estimated test object (numpy, float64)."""

    sample: Sample
    split: str
    M_pred: np.ndarray
    """``(4, 4)`` ``[s R | t]``."""
    extents: np.ndarray
    """``(3,)`` canonical box extents."""
    cov6: np.ndarray
    """``(6, 6)`` pose covariance (identity on failure)."""
    num_pips_c: int
    num_pips_s: int
    query_source: str
    score: float
    """Inlier fraction of the fit, the NOCS/BOP confidence."""
    times: tuple[float, float, float]
    """Seconds per object: sampler, field, fit (batch time / batch size)."""
    failed: str | None = None
    """The error message when the estimate failed (null pose)."""
    num_queries: int = 0
    """Points given to the fit (``P_S``, or the baseline's queries)."""
    M_oracle: np.ndarray | None = None
    """``(4, 4)`` the oracle row's pose (:mod:`pipspose.runs.eval_bounds`), or
    ``None`` when the bounds were not computed."""
    oracle_failed: str | None = None
    coord_rms: float | None = None
    """Symmetry-aware RMS coordinate error at the observed points (canonical units)."""

    @property
    def M_gt(self) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3] = self.sample.scale * self.sample.R
        M[:3, 3] = self.sample.t
        return M
