"""The user-facing prediction API: one RGB-D frame in, one :class:`Prediction` out.

>>> import pipspose                                            # doctest: +SKIP
>>> est = pipspose.PoseEstimator.from_run("runs/demo", category="mug")  # doctest: +SKIP
>>> pred = est.predict(rgb="rgb.png", depth="depth.png", mask="mask.png", K="cam.json")  # doctest: +SKIP
>>> pred.R, pred.t, pred.size, pred.rot_std_deg                # doctest: +SKIP

:func:`predict_frame` runs the same validation as ``pipspose predict``
(:func:`pipspose.pose.inputs.load_frame`), then
:meth:`~pipspose.pose.estimator.PoseEstimator.estimate_rgbd`. The pose convention is
the estimator's: ``x_cam = scale * R @ x_canonical + t`` (metres, OpenCV camera frame),
the canonical frame being the category's NOCS frame centred on the box.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from pipspose.errors import InputError
from pipspose.evaluation.bop_results import BopEstimate
from pipspose.pose.inputs import Frame, InputLimits, check_valid_points, load_frame

__all__ = ["FrameEstimator", "Prediction", "predict_frame", "run_min_points"]

#: Version of the JSON record written by :meth:`Prediction.to_dict`.
SCHEMA = "pipspose.prediction/1"


class FrameEstimator(Protocol):
    """What :func:`predict_frame` needs of an estimator: its networks and
    ``estimate_rgbd`` (:class:`pipspose.pose.estimator.PoseEstimator` is one; this module
    does not import it, which calls this one from ``PoseEstimator.predict``)."""

    field: Any
    sampler: Any

    def estimate_rgbd(
        self,
        rgb: Any,
        depth_m: Any,
        mask: Any,
        K: Any,
        generator: torch.Generator | None = ...,
        rgb_features: Any = ...,
    ) -> Any:
        """One object's pose estimate from an RGB-D frame (``B = 1``)."""
        ...


@dataclass
class Prediction:
    """Pose, size and uncertainty of one object in one frame (numpy float64).

    Attributes:
        R: ``(3, 3)`` rotation canonical -> camera. t: ``(3,)`` box centre, metres.
        scale: box diagonal ``s`` in metres. extents: ``(3,)`` canonical extents
            (norm ~1). size: ``(3,)`` box side lengths in metres (``scale * extents``).
        cov6: ``(6, 6)`` covariance of (left rotation increment in radians, translation
            in metres). rot_std_deg: ``(3,)``. trans_std_m: ``(3,)``.
        num_points: mask pixels with valid depth. num_pips_c, num_pips_s: sizes of
            ``P_C`` and ``P_S``. num_queries, num_inliers: fit points and RANSAC inliers.
        query_source: ``"pips_s"``, ``"pips_c"``, ``"observed"`` or ``"dense"``.
        timings: seconds of ``load_validate``, ``backproject``, ``sampler``, ``field``,
            ``fit`` and ``total``.
        K: ``(3, 3)`` intrinsics. image_size: ``(W, H)``. name: the frame's name.
        category: the category label, when known.
        cov_scale: the factor ``cov6`` was multiplied by (1: the fit's raw covariance).
        cov_calibrated: ``cov_scale`` came from the run's ``calibration.json``.
        rgb: the frame's ``(H, W, 3)`` uint8 image (kept for :meth:`overlay`, not saved).
    """

    R: np.ndarray
    t: np.ndarray
    scale: float
    extents: np.ndarray
    cov6: np.ndarray
    rot_std_deg: np.ndarray
    trans_std_m: np.ndarray
    num_points: int
    num_pips_c: int
    num_pips_s: int
    num_queries: int
    num_inliers: int
    query_source: str
    timings: dict[str, float]
    K: np.ndarray
    image_size: tuple[int, int]
    name: str = "frame"
    category: str | None = None
    depth_units: str = ""
    cov_scale: float = 1.0
    cov_calibrated: bool = False
    rgb: np.ndarray | None = field(default=None, repr=False)

    @property
    def size(self) -> np.ndarray:
        """``(3,)`` box side lengths in metres."""
        return self.scale * np.asarray(self.extents)

    @property
    def score(self) -> float:
        """Inlier fraction of the fit (the NOCS / BOP confidence)."""
        return self.num_inliers / max(self.num_queries, 1)

    def matrix(self) -> np.ndarray:
        """``(4, 4)`` ``[s R | t]`` (the NOCS ``RTs``)."""
        M = np.eye(4)
        M[:3, :3] = self.scale * self.R
        M[:3, 3] = self.t
        return M

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record (lists and floats; metres, degrees, seconds)."""
        return {
            "schema": SCHEMA,
            "name": self.name,
            "category": self.category,
            "R": np.asarray(self.R).tolist(),
            "t_m": np.asarray(self.t).tolist(),
            "scale_m": float(self.scale),
            "extents": np.asarray(self.extents).tolist(),
            "size_m": self.size.tolist(),
            "cov6": np.asarray(self.cov6).tolist(),
            "cov6_order": "rot_x rot_y rot_z (rad, left increment), t_x t_y t_z (m)",
            "cov_scale": float(self.cov_scale),
            "cov_calibrated": bool(self.cov_calibrated),
            "rot_std_deg": np.asarray(self.rot_std_deg).tolist(),
            "trans_std_m": np.asarray(self.trans_std_m).tolist(),
            "num_points": int(self.num_points),
            "num_pips_c": int(self.num_pips_c),
            "num_pips_s": int(self.num_pips_s),
            "num_queries": int(self.num_queries),
            "num_inliers": int(self.num_inliers),
            "score": float(self.score),
            "query_source": self.query_source,
            "timings_s": {k: float(v) for k, v in self.timings.items()},
            "K": np.asarray(self.K).tolist(),
            "image_size": list(self.image_size),
            "depth_units": self.depth_units,
            "convention": "x_cam = scale * R @ x_canonical + t; OpenCV camera frame, metres",
        }

    def to_json(self, indent: int | None = 2) -> str:
        """:meth:`to_dict` as JSON text."""
        return json.dumps(self.to_dict(), indent=indent)

    def overlay(
        self,
        rgb: np.ndarray | None = None,
        *,
        color: tuple[int, int, int] = (0, 255, 0),
        axes: bool = True,
        label: str | None = None,
    ) -> np.ndarray:
        """The 3-D box and axes drawn on ``rgb`` (default: the frame's own image).

        Args:
            rgb: ``(H, W, 3)`` uint8; without it and without a stored image, a grey canvas.
            label: default ``"<category> <score>"``.
        Returns:
            ``(H, W, 3)`` uint8, a new array.
        """
        from pipspose.viz.overlay import draw_pose_overlay

        img = rgb if rgb is not None else self.rgb
        if img is None:
            W, H = self.image_size
            img = np.full((H, W, 3), 96, np.uint8)
        if label is None:
            label = f"{self.category or 'object'} {self.score:.2f}"
        return draw_pose_overlay(
            np.asarray(img), self.K, self.R, self.t, self.size, color=color, axes=axes, label=label
        )

    def bop_estimate(
        self,
        scene_id: int,
        im_id: int,
        obj_id: int,
        model_centre_mm: np.ndarray | None = None,
    ) -> BopEstimate:
        """A BOP19 results row (``x_cam = R x_model + t``, millimetres).

        Category level there is no CAD model: the model frame is the NOCS canonical
        frame at metric scale, origin at the box centre, unless ``model_centre_mm``
        (the box centre in the model's frame, ``min_xyz + size_xyz / 2`` of BOP's
        ``models_info.json``) maps it to a model's frame as
        :func:`pipspose.runs.eval_export.bop_estimates` does.
        """
        t_mm = np.asarray(self.t, np.float64) * 1000.0
        if model_centre_mm is not None:
            t_mm = t_mm - self.R @ np.asarray(model_centre_mm, np.float64)
        total = float(self.timings.get("total", -1.0))
        return BopEstimate(int(scene_id), int(im_id), int(obj_id), self.score, self.R, t_mm, total)


def run_min_points(estimator: FrameEstimator) -> int:
    """Fewest distinct observed points the estimator's networks need (their
    ``cfg.min_points()``, 3 for duck-typed networks without one)."""
    need = 3
    for net in (estimator.field, estimator.sampler):
        cfg = getattr(net, "cfg", None)
        if cfg is not None and callable(getattr(cfg, "min_points", None)):
            need = max(need, int(cfg.min_points()))
    return need


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().to(torch.float64).numpy()


def predict_frame(
    estimator: FrameEstimator,
    rgb: str | Path | np.ndarray | None,
    depth: str | Path | np.ndarray,
    mask: str | Path | np.ndarray,
    K: str | Path | np.ndarray | dict | list,
    depth_scale: float | None = None,
    instance: int | None = None,
    name: str | None = None,
    category: str | None = None,
    generator: torch.Generator | None = None,
    rgb_features: torch.nn.Module | None = None,
    limits: InputLimits | None = None,
    frame: Frame | None = None,
    depth_encoding: str = "raw",
    cli: bool = False,
) -> Prediction:
    """Validate one frame (paths or arrays, see :func:`pipspose.pose.inputs.load_frame`)
    and estimate its object's pose.

    Args:
        estimator: a :class:`~pipspose.pose.estimator.PoseEstimator`.
        rgb, depth, mask, K, depth_scale, instance, name: see ``load_frame``.
        category: label recorded in the prediction (default: the estimator's
            ``category`` attribute when it has one).
        generator: subsampling / RANSAC randomness (``None``: the config's seed).
        limits: plausibility bounds (default :class:`~pipspose.pose.inputs.InputLimits`).
        frame: an already validated :class:`Frame` (skips reading; the other inputs
            are then ignored).
        depth_encoding: ``"raw"`` or ``"nocs_camera"`` (see
            :func:`pipspose.pose.inputs.read_depth`).
        cli: errors name ``pipspose predict``'s flags (``--depth-encoding``) instead of
            the keyword arguments (``depth_encoding=``); the command sets it.
    Returns:
        :class:`Prediction`.
    Raises:
        InputError, DataFormatError: invalid input (nothing was computed).
        DegenerateInputError: too few valid depth points, or no consistent pose.
    """
    t0 = time.perf_counter()
    if frame is None:
        lim = limits if limits is not None else InputLimits()
        frame = load_frame(
            rgb, depth, mask, K, depth_scale, instance, name, lim, depth_encoding, cli
        )
    n_valid = check_valid_points(frame, run_min_points(estimator))
    t1 = time.perf_counter()
    est = estimator.estimate_rgbd(
        frame.rgb,
        frame.depth_m,
        frame.mask,
        frame.K,
        generator=generator,
        rgb_features=rgb_features,
    )
    t2 = time.perf_counter()
    if len(est.s) != 1:
        raise InputError(f"expected one object from estimate_rgbd, got {len(est.s)}")
    tm = est.timings
    timings = {
        "load_validate": t1 - t0,
        "backproject": max(t2 - t1 - sum(tm), 0.0),
        "sampler": tm.sampler_s,
        "field": tm.field_s,
        "fit": tm.fit_s,
        "total": t2 - t0,
    }
    H, W = frame.depth_m.shape
    return Prediction(
        R=_np(est.R[0]),
        t=_np(est.t[0]),
        scale=float(est.s[0]),
        extents=_np(est.extents[0]),
        cov6=_np(est.cov6[0]),
        rot_std_deg=_np(est.rot_std_deg[0]),
        trans_std_m=_np(est.trans_std_m[0]),
        num_points=n_valid,
        num_pips_c=int(est.num_pips_c[0]),
        num_pips_s=int(est.num_pips_s[0]),
        num_queries=int(est.num_queries[0]),
        num_inliers=int(est.num_inliers[0]),
        query_source=est.query_source[0],
        timings=timings,
        K=np.asarray(frame.K, np.float64),
        image_size=(W, H),
        name=frame.name,
        category=category if category is not None else getattr(estimator, "category", None),
        depth_units=frame.depth_units,
        cov_scale=float(getattr(getattr(estimator, "config", None), "cov_scale", 1.0)),
        cov_calibrated=getattr(estimator, "calibration", None) is not None,
        rgb=frame.rgb,
    )
