"""End-to-end inference (DESIGN "Data flow", paper Sec. "Training and Inference"):
points -> PIPS points -> student canonical coordinates and Sigma -> pose fit.

For a batch of observed clouds ``P (B, N, 3)`` (camera frame, metres):

1. The sampler (PIPS-C + PIPS-S) on the ``h^3`` grid centred at the cloud mean with
   side ``2 * object_scale`` (the category mean diagonal, or the model's) gives the positive voxels ``P_C`` and the selected
   subset ``P_S``. Fewer than 3 points in ``P_S`` fall back to ``P_C``, fewer than 3 in
   ``P_C`` to the observed points; each fallback is logged and recorded per object in
   :attr:`PoseEstimate.query_source`.
2. The student field predicts canonical coordinates and covariances at those points
   (padded to one ``Q`` per batch; padding is dropped by the fit).
3. :func:`pipspose.pose.predict.fit_similarities`: RANSAC + anisotropic refinement,
   the pose covariance, and the box from the observed points
   (:func:`pipspose.pose.predict.box_extents`), or the known model's extents at
   instance level.

The sampler and the field are duck-typed so tests can use exact fakes:
``sampler(points, grid_centre (B, 3), grid_side (B,))`` returns an object with
``centres (B, V, 3)``, ``pos_c (B, V)`` and ``gate_hard (B, V)``; ``field(points,
queries, rgb_feats)`` returns an object with ``coords (B, Q, 3)`` and ``cov (B, Q, 3, 3)``
or ``None``. :meth:`PoseEstimator.from_run` builds the trained ones
from a run folder.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from pipspose.data.pointsample import subsample_indices
from pipspose.errors import DataFormatError, DegenerateInputError, InputError
from pipspose.geometry.camera import backproject
from pipspose.nn.colour import ColourPointFeatures, rgb_input_dim, sample_colour_features
from pipspose.pose.calibration import read_calibration
from pipspose.pose.inputs import check_point_batch
from pipspose.pose.predict import box_extents, fit_similarities
from pipspose.pose.queries import (
    MIN_QUERIES,
    QuerySelection,
    default_queries,
    dense_queries,
    perturb_queries,
    select_queries,
)
from pipspose.pose.run_models import load_run_models, sampler_path
from pipspose.pose.settings import PIPS_QUERIES, QUERY_CHOICES, read_settings
from pipspose.pose.uncertainty import summarize_covariance
from pipspose.pretrained import default_field, resolve_run
from pipspose.utils.device import check_device

__all__ = [
    "EstimatorConfig",
    "PoseEstimate",
    "PoseEstimator",
    "QUERY_CHOICES",
    "Timings",
    "dense_queries",
    "perturb_queries",
    "sampler_path",
    "select_queries",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of :class:`PoseEstimator`."""

    object_scale: float
    """Expected object diagonal in metres: the category's mean scale (category level)
    or the model's diagonal (instance level). Sets the sampler grid (side ``2 *
    object_scale``, DESIGN "Training") and the RANSAC threshold."""
    grid_side_factor: float = 2.0
    """Sampler grid side as a multiple of ``object_scale`` (the paper: 2)."""
    mode: str = "category"
    """``"category"`` (scale fitted, box from the observed points) or ``"instance"``
    (scale fixed to ``object_scale``, box = ``model_extents``)."""
    model_extents: tuple[float, float, float] | None = None
    """Instance level: canonical box extents of the known model (norm 1)."""
    n_points: int = 1024
    """``N`` for :meth:`PoseEstimator.estimate_rgbd` (the training ``N``)."""
    sampling: str = "fps"
    """Subsampling of back-projected points: ``"fps"`` or ``"random"``."""
    ransac_iters: int = 128
    """RANSAC hypotheses per object."""
    ransac_threshold: float = 0.1
    """RANSAC inlier bound as a fraction of ``object_scale``."""
    refine_iters: int = 5
    """Gauss-Newton iterations of the anisotropic refinement."""
    extent_quantile: float = 0.98
    """Quantile of ``|x|`` per canonical axis taken as the half extent (category)."""
    seed: int = 0
    """Seed of each object's RANSAC generator when none is given."""
    queries: str = "pips"
    """Where the field is queried: ``"pips"`` (the sampler's ``P_S``, the method),
    ``"pips_c"`` (all of ``P_C``: the PIPS-C-only student),
    ``"dense"`` (uniform in the grid cube: the dense-random baseline's test-time
    analogue) or ``"observed"`` (the observed points: the NOCS-style and near-surface
    baselines). :meth:`PoseEstimator.from_run` sets it from the student's strategy."""
    num_dense_queries: int = 1024
    """Queries per object for ``queries="dense"``."""
    query_noise: float = 0.0
    """Std of Gaussian noise added to the PIPS points at test time, as a fraction of
    ``object_scale`` (the robustness study; 0.01 = 1 cm on a 1 m object)."""
    query_dropout: float = 0.0
    """Fraction of the PIPS points dropped at random at test time (robustness study;
    at least 3 are kept)."""
    rgb: str = "none"
    """The field's RGB input (``"none"`` | ``"colour"``, ``RunConfig.rgb``);
    :meth:`PoseEstimator.from_run` sets it from the student checkpoint."""
    cov_scale: float = 1.0
    """Factor ``k`` applied to the fit's covariance (reported ``k * cov``): the
    calibration of :mod:`pipspose.pose.calibration`. :meth:`PoseEstimator.from_run`
    sets it from the student's ``calibration.json`` when there is one."""

    def __post_init__(self) -> None:
        if self.queries not in QUERY_CHOICES:
            raise InputError(
                f"queries must be 'pips', 'pips_c', 'dense' or 'observed', got {self.queries!r}"
            )
        if not (self.query_noise >= 0 and 0 <= self.query_dropout < 1):
            raise InputError(
                f"query_noise must be >= 0 and query_dropout in [0, 1), got "
                f"{self.query_noise}, {self.query_dropout}"
            )
        rgb_input_dim(self.rgb)  # raises on an unknown mode
        if not (math.isfinite(self.cov_scale) and self.cov_scale > 0):
            raise InputError(f"cov_scale must be a finite number > 0, got {self.cov_scale}")
        if self.num_dense_queries < 3:
            raise InputError(f"num_dense_queries must be >= 3, got {self.num_dense_queries}")
        if not self.object_scale > 0:
            raise InputError(f"object_scale must be > 0 metres, got {self.object_scale}")
        if self.mode not in ("category", "instance"):
            raise InputError(f"mode must be 'category' or 'instance', got {self.mode!r}")
        if self.mode == "instance" and self.model_extents is None:
            raise InputError("mode='instance' needs model_extents (the known model's box)")
        if self.sampling not in ("fps", "random"):
            raise InputError(f"sampling must be 'fps' or 'random', got {self.sampling!r}")
        if self.n_points < 1 or self.ransac_iters < 1 or not self.ransac_threshold > 0:
            raise InputError(
                f"n_points, ransac_iters must be >= 1 and ransac_threshold > 0, got "
                f"{self.n_points}, {self.ransac_iters}, {self.ransac_threshold}"
            )


class Timings(NamedTuple):
    """Wall-clock seconds of one :meth:`PoseEstimator.estimate` call, whole batch."""

    sampler_s: float
    field_s: float
    fit_s: float

    def per_object(self, batch: int) -> Timings:
        """The same split divided by the batch size."""
        return Timings(self.sampler_s / batch, self.field_s / batch, self.fit_s / batch)


@dataclass
class PoseEstimate:
    """Poses of a batch, ``x_cam = s R x_obj + t`` (float64, on the input's device).

    Attributes:
        R: ``(B, 3, 3)``. t: ``(B, 3)`` metres. s: ``(B,)`` metres (box diagonal).
        extents: ``(B, 3)`` canonical box extents (NOCS ``scales``); size = ``s * extents``.
        cov7: ``(B, 7, 7)`` covariance of (left rotation increment, translation,
            log-scale). cov6: ``(B, 6, 6)`` its pose block.
        rot_std_deg, trans_std_m: ``(B, 3)`` marginal standard deviations.
        num_pips_c, num_pips_s: ``(B,)`` sizes of ``P_C`` and ``P_S``.
        num_queries, num_inliers: ``(B,)`` points given to the fit, RANSAC inliers.
        query_source: per object ``"pips_s"``, ``"pips_c"`` (fallback) or
            ``"observed"`` (second fallback).
        timings: :class:`Timings` of the whole batch.
    """

    R: torch.Tensor
    t: torch.Tensor
    s: torch.Tensor
    extents: torch.Tensor
    cov7: torch.Tensor
    cov6: torch.Tensor
    rot_std_deg: torch.Tensor
    trans_std_m: torch.Tensor
    num_pips_c: torch.Tensor
    num_pips_s: torch.Tensor
    num_queries: torch.Tensor
    num_inliers: torch.Tensor
    query_source: list[str] = field(default_factory=list)
    timings: Timings = Timings(0.0, 0.0, 0.0)
    selection: QuerySelection | None = None
    """The query points the fit used (``queries (B, Q, 3)``, ``valid (B, Q)``)."""
    coords: torch.Tensor | None = None
    """``(B, Q, 3)`` the canonical coordinates fitted at them (the field's output)."""
    coord_cov: torch.Tensor | None = None
    """``(B, Q, 3, 3)`` their covariances, or ``None`` (a field without the head)."""

    @property
    def size(self) -> torch.Tensor:
        """``(B, 3)`` box extents in metres."""
        return self.s[:, None] * self.extents

    def matrix(self) -> torch.Tensor:
        """``(B, 4, 4)`` poses ``[s R | t]`` (the NOCS ``RTs``)."""
        M = torch.zeros(len(self.s), 4, 4, dtype=self.R.dtype, device=self.R.device)
        M[:, :3, :3] = self.s[:, None, None] * self.R
        M[:, :3, 3] = self.t
        M[:, 3, 3] = 1
        return M


class PoseEstimator(nn.Module):
    """The PIPS pose estimator: a sampler, a student field and a fit configuration.

    Args:
        field: the student implicit field (see the module docstring for the protocol).
        sampler: the PIPS network (``None`` for fields that query the cube or the
            observed points: ``config.queries`` "dense" or "observed").
        config: :class:`EstimatorConfig`.
    """

    def __init__(
        self, field: nn.Module, sampler: nn.Module | None, config: EstimatorConfig
    ) -> None:
        super().__init__()
        if not isinstance(config, EstimatorConfig):
            raise InputError(f"config must be an EstimatorConfig, got {type(config).__name__}")
        if sampler is None and config.queries in PIPS_QUERIES:
            raise InputError(
                f"config.queries={config.queries!r} needs the PIPS sampler, got sampler=None; "
                "pass the sampler, or queries='dense' / 'observed'"
            )
        self.field = field
        self.sampler = sampler
        self.config = config
        self.calibration: dict[str, Any] | None = None
        self.category: str | None = None  # the run folder's label, set by from_run
        self.field_name: str | None = None  # the field folder it loaded, set by from_run

    @classmethod
    def from_run(
        cls,
        run: str | Path,
        category: str | None = None,
        obj_id: int | None = None,
        device: str | torch.device = "cpu",
        student: str | None = None,
        **overrides: Any,
    ) -> PoseEstimator:
        """Load ``RUN/<category>/{sampler,<student>}/checkpoint.pt`` (instance level:
        ``RUN/obj_<id:06d>/``, with ``model_extents`` in ``overrides``). ``run`` may be
        ``"pretrained"``, the shipped model (:mod:`pipspose.pretrained`); ``student``
        defaults to the category's ``field_choice.json``, else ``student``, or
        ``teacher`` in a run without students (:func:`~pipspose.pretrained.default_field`).

        ``student`` picks a baseline field (``field_dense``, ``field_observed``...); its
        training strategy sets :attr:`EstimatorConfig.queries` (dense -> ``"dense"``,
        observed / near_surface -> ``"observed"``, PIPS -> ``"pips"``). A run with one
        category needs no ``category``. ``object_scale`` and ``n_points`` come from the
        student checkpoint's data record (the training set's mean diagonal and ``N``);
        ``overrides`` replace any :class:`EstimatorConfig` field (e.g. ``ransac_iters``).
        ``RUN/<name>/<student>/calibration.json`` (``pipspose calibrate``) sets
        ``cov_scale`` unless ``overrides`` has one; a file fitted for another checkpoint
        raises :class:`DataFormatError`.
        """
        dev = check_device(device)  # a bad name or missing CUDA says so before any load

        run = resolve_run(run)  # "pretrained": the shipped run
        named = student
        student = student or default_field(run)
        if category is None and obj_id is None:
            found = sorted(p.name for p in Path(run).glob("*") if (p / student).is_dir())
            if len(found) != 1:
                raise InputError(
                    f"run {run} has {len(found)} trained categories {found}; say which "
                    "one with category=..."
                )
            if found[0].startswith("obj_"):
                obj_id = int(found[0][4:])
            else:
                category = found[0]
        if (category is None) == (obj_id is None):
            raise InputError("give exactly one of category (category level) or obj_id (instance)")
        name = category if category is not None else f"obj_{int(obj_id):06d}"  # type: ignore[arg-type]
        if named is None:  # the category's own choice (field_choice.json), if it has one
            student = default_field(run, name) if (Path(run) / name).is_dir() else student
        folder = Path(run) / name
        if not folder.is_dir():
            found = sorted(p.name for p in Path(run).glob("*") if (p / "student").is_dir())
            raise DataFormatError(
                folder, f"no such category folder in the run (trained: {found or 'none'})"
            )
        field, sampler, stage = load_run_models(folder, dev, student)
        data = stage["data"]
        strategy = str(stage.get("strategy", "pips_s"))
        base: dict[str, Any] = {
            "n_points": int(data["num_points"]),
            "queries": default_queries(strategy),
            "rgb": str(stage.get("rgb", "none")),
        }
        queries = overrides.get("queries", read_settings(folder / student).get("queries"))
        if sampler is None and (queries or base["queries"]) in PIPS_QUERIES:
            # A strategy with a sampler folder of its own trains it with `--strategy`.
            own = sampler_path(folder, stage).parent.name != "sampler"
            flag = f" --strategy {strategy}" if own else ""
            raise DataFormatError(
                sampler_path(folder, stage),
                f"missing sampler checkpoint (the {student!r} field queries PIPS points); "
                f"make it with `pipspose train sampler{flag}`",
            )
        scfg = getattr(sampler, "cfg", None)
        if scfg is not None:
            base["grid_side_factor"] = float(scfg.side_factor)
        # The sampler records the category mean diagonal its grid was trained with.
        if scfg is not None and float(scfg.grid_diagonal) > 0:
            base["object_scale"] = float(scfg.grid_diagonal)
        elif data.get("diagonal") is not None:
            base["object_scale"] = float(data["diagonal"])
        if obj_id is not None:
            base["mode"] = "instance"
        # An explicit cov_scale (pipspose calibrate passes 1) bypasses the file.
        calibration = None if "cov_scale" in overrides else read_calibration(folder / student)
        if calibration is not None:
            base["cov_scale"] = float(calibration["cov_scale"])
            log.info(
                "%s/%s: covariance scaled by %.3g (calibration.json, fitted on %s)",
                name, student, base["cov_scale"], ", ".join(calibration.get("splits", [])),
            )  # fmt: skip
        # Settings chosen on validation data (estimator.json), then explicit overrides.
        tuned = read_settings(folder / student)
        if tuned:
            log.info("%s/%s: estimator settings %s (estimator.json)", name, student, tuned)
        est = cls(field, sampler, EstimatorConfig(**{**base, **tuned, **overrides})).eval()
        est.category = name  # the run folder's label (category or obj_<id>)
        est.field_name = student  # the field folder (student, teacher, field_dense ...)
        est.calibration = calibration  # the calibration.json record, None without one
        return est

    def _device(self) -> torch.device:
        p = next(self.field.parameters(), None)
        return p.device if p is not None else torch.device("cpu")

    @torch.no_grad()
    def estimate(
        self,
        points: torch.Tensor,
        generator: torch.Generator | None = None,
        rgb_feats: torch.Tensor | None = None,
    ) -> PoseEstimate:
        """Pose, size and covariance of every object of a batch.

        Args:
            points: ``(B, N, 3)`` observed points of each object, camera frame, metres.
            generator: RANSAC randomness for the whole batch; ``None`` gives every
                object its own generator seeded with ``config.seed``, so an object's
                result does not depend on the rest of the batch.
            rgb_feats: ``(B, N, C)`` per-point RGB features when the field fuses RGB.
        Returns:
            :class:`PoseEstimate`.
        Raises:
            InputError: bad shape, NaN/inf points.
            DegenerateInputError: too few points, or no consistent pose (names the item).
        """
        points = check_point_batch(points, MIN_QUERIES)
        t0 = time.perf_counter()
        sel = self._select(points)
        t1 = time.perf_counter()
        out = self.field(points, sel.queries, rgb_feats)
        t2 = time.perf_counter()
        est = self.fit_pose(points, sel, out.coords, out.cov, generator)
        est.timings = Timings(t1 - t0, t2 - t1, est.timings.fit_s)
        return est

    @torch.no_grad()
    def query_points(self, points: torch.Tensor) -> QuerySelection:
        """Step 1 of the module docstring: where :meth:`estimate` queries the field for
        ``points (B, N, 3)`` (``config.queries``; the dense cube and the test-time
        perturbation draw from a generator seeded with ``config.seed``, so a call
        repeats :meth:`estimate`'s points for the same batch)."""
        return self._select(check_point_batch(points, MIN_QUERIES))

    def _select(self, points: torch.Tensor) -> QuerySelection:
        cfg = self.config
        B = points.shape[0]
        grid_centre = points.mean(dim=1)
        side = cfg.grid_side_factor * cfg.object_scale
        qgen = torch.Generator().manual_seed(cfg.seed + 7919)
        if cfg.queries in PIPS_QUERIES:
            assert self.sampler is not None  # __init__ refuses PIPS queries without one
            grid_side = torch.full((B,), side, dtype=points.dtype, device=points.device)
            sel = select_queries(
                points, self.sampler(points, grid_centre, grid_side), cfg.queries == "pips"
            )
            if cfg.query_noise > 0 or cfg.query_dropout > 0:
                sel = perturb_queries(
                    sel, cfg.query_noise * cfg.object_scale, cfg.query_dropout, qgen
                )
            return sel
        q = (
            dense_queries(grid_centre, side, cfg.num_dense_queries, qgen)
            if cfg.queries == "dense"
            else points
        )
        none = torch.zeros(B, dtype=torch.long, device=points.device)
        return QuerySelection(
            q, torch.ones(q.shape[:2], dtype=torch.bool, device=points.device),
            none, none, [cfg.queries] * B,
        )  # fmt: skip

    @torch.no_grad()
    def fit_pose(
        self,
        points: torch.Tensor,
        sel: QuerySelection,
        coords: torch.Tensor,
        cov: torch.Tensor | None,
        generator: torch.Generator | None = None,
    ) -> PoseEstimate:
        """Step 3 of the module docstring with this estimator's settings: the pose of
        canonical coordinates ``coords (B, Q, 3)`` (covariances ``cov (B, Q, 3, 3)`` or
        ``None``) at the points of ``sel`` (:meth:`query_points`), and the box from
        ``points (B, N, 3)``. :meth:`estimate` gives it the field's output; the oracle
        row of ``pipspose eval synth`` the ground-truth coordinates, so that both go
        through one fit. ``timings`` holds only ``fit_s``.

        Raises:
            DegenerateInputError: no consistent pose (names the batch item).
        """
        cfg = self.config
        B = points.shape[0]
        t2 = time.perf_counter()
        if generator is None:
            # CPU generators: the same RANSAC samples on every device (geometry.ransac).
            gens = [torch.Generator().manual_seed(cfg.seed) for _ in range(B)]
        else:
            gens = [generator] * B
        fit = fit_similarities(
            coords,
            sel.queries,
            sel.valid,
            cov,
            gens,
            cfg.object_scale,
            fixed_scale=cfg.mode == "instance",
            ransac_iters=cfg.ransac_iters,
            ransac_threshold=cfg.ransac_threshold,
            refine_iters=cfg.refine_iters,
        )
        if cfg.mode == "instance":
            assert cfg.model_extents is not None  # checked by EstimatorConfig
            extents = torch.tensor(cfg.model_extents, dtype=torch.float64).expand(B, 3)
        else:
            extents = box_extents(points.to(torch.float64), fit.transform, cfg.extent_quantile)
        t3 = time.perf_counter()
        cov7 = fit.cov7 * cfg.cov_scale
        summ = summarize_covariance(cov7)
        return PoseEstimate(
            R=fit.transform.R,
            t=fit.transform.t,
            s=fit.transform.s,
            extents=extents.to(fit.transform.R.device),
            cov7=cov7,
            cov6=summ.cov6,
            rot_std_deg=summ.rot_std_deg,
            trans_std_m=summ.trans_std_m,
            num_pips_c=sel.num_pips_c,
            num_pips_s=sel.num_pips_s,
            num_queries=sel.valid.sum(-1),
            num_inliers=fit.num_inliers,
            query_source=sel.source,
            timings=Timings(0.0, 0.0, t3 - t2),
            selection=sel,
            coords=coords,
            coord_cov=cov,
        )

    def sample_features(self, samples: list[Any]) -> torch.Tensor | None:
        """The ``rgb_feats`` of loader samples for :meth:`estimate`: ``None`` for a
        geometry-only field, ``(B, N, 3)`` colour features for ``rgb="colour"``.

        Args:
            samples: :class:`pipspose.data.types.Sample` objects with the same ``N``.
        """
        if self.config.rgb == "none":
            return None
        dtype = next(self.field.parameters(), torch.zeros(())).dtype
        return sample_colour_features(samples).to(self._device(), dtype)

    @torch.no_grad()
    def estimate_rgbd(
        self,
        rgb: np.ndarray | torch.Tensor | None,
        depth_m: np.ndarray | torch.Tensor,
        mask: np.ndarray | torch.Tensor,
        K: np.ndarray | torch.Tensor,
        generator: torch.Generator | None = None,
        rgb_features: nn.Module | None = None,
    ) -> PoseEstimate:
        """Pose of one object from an RGB-D frame, its mask and the intrinsics.

        Args:
            rgb: ``(H, W, 3)`` uint8, used only when the field fuses RGB (then
                ``rgb_features``, e.g. :class:`pipspose.nn.rgb.RGBPointFeatures`, must
                be given); may be ``None`` otherwise.
            depth_m: ``(H, W)`` depth in metres (0 = invalid).
            mask: ``(H, W)`` bool object mask.
            K: ``(3, 3)`` intrinsics.
            generator: subsampling and RANSAC randomness (``None``: seeded with
                ``config.seed``).
        Returns:
            :class:`PoseEstimate` with ``B = 1``.
        """
        dev = self._device()
        dtype = next(self.field.parameters(), torch.zeros(())).dtype
        d = torch.as_tensor(np.asarray(depth_m), dtype=torch.float64)
        m = torch.as_tensor(np.asarray(mask))
        if m.dtype != torch.bool:
            raise InputError(f"mask must be a bool array, got dtype {m.dtype}")
        obs = backproject(d, m, torch.as_tensor(np.asarray(K), dtype=torch.float64))
        n_valid = obs.points.shape[0]
        if n_valid < MIN_QUERIES:
            raise DegenerateInputError(
                f"mask: {int(m.sum())} pixel(s) selected, {n_valid} with valid depth; need "
                f">= {MIN_QUERIES} (is the mask empty or the depth missing there?)"
            )
        g = generator if generator is not None else torch.Generator().manual_seed(self.config.seed)
        idx = subsample_indices(obs.points, self.config.n_points, self.config.sampling, g)
        pts = obs.points[idx].to(dev, dtype)[None]
        feats = None
        if rgb_features is None and self.config.rgb == "colour":
            rgb_features = ColourPointFeatures()
        if getattr(getattr(self.field, "cfg", None), "rgb_dim", 0) > 0:
            if rgb is None or rgb_features is None:
                raise InputError(
                    "the student field fuses RGB (rgb_dim > 0): estimate_rgbd needs rgb "
                    "(H, W, 3)"
                    + (
                        ""
                        if self.config.rgb == "colour"
                        else " and rgb_features (an RGBPointFeatures module)"
                    )
                )
            img = torch.as_tensor(np.array(rgb)).permute(2, 0, 1)[None].to(dev, dtype) / 255
            uv = obs.pixels[idx].to(dev, dtype)[None]
            feats = rgb_features(img, uv)
        return self.estimate(pts, generator=generator, rgb_feats=feats)

    def predict(
        self,
        rgb: Any = None,
        depth: Any = None,
        mask: Any = None,
        K: Any = None,
        depth_scale: float | None = None,
        instance: int | None = None,
        **kwargs: Any,
    ) -> Any:
        """Validate one RGB-D frame and estimate its object's pose: the Python face of
        ``pipspose predict`` (same checks, same record).

        Args:
            rgb: path or ``(H, W, 3)`` uint8 array (or ``None``).
            depth: path (16-bit PNG mm, float TIFF/.npy metres) or ``(H, W)`` array.
            mask: path or ``(H, W)`` array, non-zero (or ``== instance``) = object.
            K: camera JSON path, ``{"fx", "fy", "cx", "cy"}`` dict or ``(3, 3)`` array.
            depth_scale: metres per stored depth unit (default: uint16 mm, float m).
            instance: object id in an id mask.
            kwargs: see :func:`pipspose.pose.api.predict_frame` (``name``,
                ``category``, ``generator``...).
        Returns:
            :class:`pipspose.pose.api.Prediction` (``.to_json()``, ``.overlay()``).
        """
        from pipspose.pose.api import predict_frame

        if depth is None or mask is None or K is None:
            raise InputError("predict needs depth=, mask= and K= (paths or arrays)")
        return predict_frame(
            self, rgb, depth, mask, K, depth_scale=depth_scale, instance=instance, **kwargs
        )
