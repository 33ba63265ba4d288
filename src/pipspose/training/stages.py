"""The teacher and student stages of PIPS training (paper Fig. "Overview", stages 1 and
3), and :func:`load_field` to rebuild a trained field from its checkpoint alone.

Both stages train an :class:`~pipspose.models.field.ImplicitField` on a
:class:`~pipspose.training.data.TrainingSet`; they differ only in where the query
points come from (the ablation's *sampling strategy*) and in the loss (the
*uncertainty* variant), so one :class:`FieldStage` serves every variant:

================  ==========================================================
strategy          queries of one object
================  ==========================================================
``dense``         ``Q`` uniform in the grid cube (teacher; dense baseline)
``near_surface``  observed points plus Gaussian offsets
``observed``      the observed points themselves (NOCS-style)
``pips_c``        PIPS-C positives ``P_C`` (voxel centres), plus noise
``pips_s``        PIPS-S selection ``P_S``, plus noise
``pips_s_no_c``   PIPS-S trained without PIPS-C, plus noise
================  ==========================================================

The PIPS sets come from the trained sampler run once per training object and cached
(:class:`PipsQueryCache`); each step draws ``Q`` of them with replacement and adds
``N(0, (noise * diagonal)^2)`` (paper Sec. "Implementation": "a small random noise").

Loss (``uncertainty``): ``none`` -> coordinate MSE; ``anisotropic`` -> Eq. (adv2);
``scalar`` -> Eq. (adv). All are symmetry aware: per object the symmetry rotation that
minimises the coordinate error is picked (without gradient) and the loss uses that
target, as NOCS training does for symmetric categories.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import torch

from pipspose.configs.field_presets import FieldConfig
from pipspose.configs.run_presets import PIPS_STRATEGIES, STRATEGIES
from pipspose.data.queries import (
    canonical_coordinates,
    dense_cube_queries,
    near_surface_queries,
)
from pipspose.errors import DataFormatError, InputError
from pipspose.geometry.rotations import random_rotations
from pipspose.geometry.symmetry import NOCS_MUG_ID, Symmetry
from pipspose.losses.field import coordinate_mse, symmetric_target
from pipspose.losses.uncertainty import anisotropic_kl_loss, scalar_uncertainty_loss
from pipspose.models.field import ImplicitField
from pipspose.models.heads import covariance_factors
from pipspose.nn.colour import rgb_input_dim
from pipspose.training.augment import CloudAugment, augment_clouds_indexed
from pipspose.training.checkpoint import load_checkpoint
from pipspose.training.data import DEFAULT_SYM_STEPS, TrainingSet
from pipspose.training.handle_cut import cut_view_symmetry
from pipspose.training.validation import validation_metrics

__all__ = [
    "STRATEGIES",
    "PIPS_STRATEGIES",
    "FieldStage",
    "TeacherStage",
    "StudentStage",
    "PipsQueryCache",
    "symmetric_target",
    "field_loss",
    "load_field",
    "sampler_folder",
]

log = logging.getLogger(__name__)

#: The sampler folders of a category folder: the w/o-PIPS-C ablation has its own.
SAMPLER_FOLDERS = ("sampler", "sampler_no_c")


def sampler_folder(strategy: str) -> str:
    """The sampler folder (of :data:`SAMPLER_FOLDERS`) whose points a student of
    ``strategy`` is trained on and queried at: ``sampler_no_c`` for ``pips_s_no_c``."""
    return "sampler_no_c" if strategy == "pips_s_no_c" else "sampler"


#: The prior standard deviation of Eq. (adv2)'s target Gaussian, canonical units.
#: 1 (the printed equation) forces Sigma >= I, which makes Sigma useless as a
#: threshold or a weight at the object scale (diagonal 1); 0.02 (2% of the diagonal)
#: lets the predicted Sigma follow the error (minimiser ``0.02^2 I + e e^T``).
DEFAULT_PRIOR_STD = 0.02


class PipsQueryCache(NamedTuple):
    """The PIPS points of every training object, padded.

    Attributes:
        points: ``(S, V, 3)`` camera-frame points (rows past ``count`` are padding).
        count: ``(S,)`` valid rows per object (``>= 1``).
        source: ``(S,)`` int64: 0 = the strategy's own set, 1 = PIPS-C (fewer than 3
            points in P_S), 2 = the observed points (fewer than 3 in P_C too).
    """

    points: torch.Tensor
    count: torch.Tensor  # type: ignore[assignment]  # a NamedTuple field shadowing tuple.count
    source: torch.Tensor

    @staticmethod
    def from_selection(
        centres: torch.Tensor,
        select: torch.Tensor,
        fallback: torch.Tensor,
        observed: torch.Tensor,
        min_points: int = 3,
    ) -> PipsQueryCache:
        """Cache from a sampler's voxel centres ``(S, V, 3)``, the strategy's mask
        ``select (S, V)`` bool, the PIPS-C mask ``fallback (S, V)`` bool and the
        observed points ``(S, N, 3)``; an object with fewer than ``min_points`` selected
        falls back to PIPS-C, then to its observed points (reported in ``source``,
        the same rule as the pose estimator's inference)."""
        S, V, _ = centres.shape
        N = observed.shape[1]
        width = max(V, N)
        pts = centres.new_zeros(S, width, 3)
        count = torch.zeros(S, dtype=torch.int64)
        src = torch.zeros(S, dtype=torch.int64)
        for i in range(S):
            for code, mask in ((0, select[i]), (1, fallback[i])):
                n = int(mask.sum())
                if n >= min_points:
                    pts[i, :n] = centres[i][mask]
                    count[i], src[i] = n, code
                    break
            else:
                pts[i, :N] = observed[i]
                count[i], src[i] = N, 2
        if bool((src > 0).any()):
            log.warning(
                "PIPS queries: %d of %d objects fell back to PIPS-C and %d to the observed "
                "points (fewer than %d selected)",
                int((src == 1).sum()),
                S,
                int((src == 2).sum()),
                min_points,
            )
        return PipsQueryCache(pts, count, src)


def field_loss(
    model: torch.nn.Module,
    points: torch.Tensor,
    queries: torch.Tensor,
    target: torch.Tensor,
    sym_rotations: torch.Tensor,
    uncertainty: str,
    prior_std: float = DEFAULT_PRIOR_STD,
    rgb_feats: torch.Tensor | None = None,
    coord_weight: float = 0.0,
) -> dict[str, torch.Tensor]:
    """Loss of a field on one batch: ``{"loss", "coord_mse", "trace"}`` scalars.

    Args:
        points: ``(B, N, 3)``. queries, target: ``(B, Q, 3)``.
        sym_rotations: ``(B or 1, M, 3, 3)``.
        uncertainty: ``"none"`` | ``"anisotropic"`` | ``"scalar"`` (the field's head).
        rgb_feats: ``(B, N, C)`` per-point RGB features for a field with ``rgb_dim = C``.
        coord_weight: weight of the coordinate MSE added to an uncertainty loss.
    """
    out = model(points, queries) if rgb_feats is None else model(points, queries, rgb_feats)
    tgt = symmetric_target(out.coords, target, sym_rotations)
    mse = coordinate_mse(out.coords, tgt).mean()
    logs: dict[str, torch.Tensor] = {"coord_mse": mse}
    if uncertainty == "none":
        loss = mse
    elif uncertainty == "anisotropic":
        core: Any = getattr(model, "module", model)  # DDP wraps the field in .module
        eps = float(core.cfg.sigma_eps)
        scales = covariance_factors(out.scale_raw, out.quat, eps).scales
        loss = anisotropic_kl_loss(
            out.coords, tgt, scales, out.quat, prior_std
        ).mean()  # Eq. (adv2)
        logs["trace"] = (scales**2).sum(-1).mean().detach()
    elif uncertainty == "scalar":
        loss = scalar_uncertainty_loss(out.coords, tgt, out.sigma).mean()  # Eq. (adv)
        logs["trace"] = (3 * out.sigma**2).mean().detach()
    else:
        raise InputError(f"uncertainty must be none|anisotropic|scalar, got {uncertainty!r}")
    if coord_weight > 0 and uncertainty != "none":
        loss = loss + coord_weight * mse
    return {"loss": loss, **logs}


@dataclass
class FieldStage:
    """A generic-trainer stage that trains an implicit field on one category.

    Attributes:
        data: the training objects.
        field_cfg: the field's config (its ``uncertainty`` decides the loss).
        strategy: one of :data:`STRATEGIES`.
        name: stage folder name (``teacher``, ``student``, ``field_dense``...).
        batch_size: objects per step (global, split over DDP ranks).
        num_queries: ``Q`` per object (``observed`` uses the ``N`` points instead).
        prior_std: Eq. (adv2)'s prior standard deviation (:data:`DEFAULT_PRIOR_STD`).
        noise: std of the noise added to PIPS points, as a fraction of the grid's
            diagonal (``grid_side / 2``); 0.01 = 1 cm on a 1 m object.
        near_surface_sigma: std of the near-surface offsets, fraction of the diagonal.
        rotation_augment: rotate each object's camera frame by a random rotation per
            step (the ``gcn3d`` ablation backbone is not equivariant).
        pips_dropout: fraction of an object's PIPS points dropped at random each step
            before drawing the queries (the robustness study; at least 3 kept).
        pips: the cached PIPS points (required for the PIPS strategies).
        device: where batches are put.
        rgb: the RGB input (``"none"`` | ``"colour"``); ``"colour"`` needs
            ``data.point_feats`` and a field with ``rgb_dim = 3``.
        augment: redraw each object's ``N`` points from ``data.pool`` every step with
            these cut-outs and noise (:mod:`pipspose.training.augment`); ``None``: the
            fixed points.
        query_mix: ``(near, inside)`` fractions of the ``dense`` queries drawn near the
            observed surface (offsets ``N(0, (dense_near_sigma * diagonal)^2)``) and
            uniformly inside the object's box; the rest stay uniform in the cube.
            ``(0, 0)``: the paper's uniform cube.
        dense_near_sigma: std of the near-surface dense queries, fraction of the diagonal.
        coord_weight: weight of an extra coordinate MSE added to the uncertainty loss
            (Eq. adv2 down-weights the points it finds uncertain; the MSE keeps every
            point's coordinate error pulling). 0: the loss alone.
        val_data: validation objects per split name; with the trainer's ``val_every``
            the stage logs each split's ``coord_rms`` at the observed points and a quick
            pose (:func:`~pipspose.training.validation.validation_metrics`), and the
            overall ``coord_rms``.
    """

    data: TrainingSet
    field_cfg: FieldConfig
    strategy: str = "dense"
    name: str = "field"
    batch_size: int = 8
    num_queries: int = 4096
    prior_std: float = DEFAULT_PRIOR_STD
    noise: float = 0.01
    near_surface_sigma: float = 0.01
    rotation_augment: bool = False
    pips_dropout: float = 0.0
    pips: PipsQueryCache | None = None
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    rgb: str = "none"
    augment: CloudAugment | None = None
    query_mix: tuple[float, float] = (0.0, 0.0)
    dense_near_sigma: float = 0.05
    coord_weight: float = 0.0
    val_data: dict[str, TrainingSet] | None = None
    sym_steps: int = DEFAULT_SYM_STEPS

    def __post_init__(self) -> None:
        # the hidden-handle symmetry rotations, once: only mugs with handle_symmetry use them
        self._hidden_handle: torch.Tensor | None = None
        if self.augment is not None and self.augment.handle_symmetry:
            if self.data.category == "mug":
                rot = Symmetry.from_nocs_class(NOCS_MUG_ID, 0).discretised(self.sym_steps)
                self._hidden_handle = torch.as_tensor(rot, dtype=self.data.sym_rotations.dtype)
        if self.augment is not None and self.data.pool is None:
            raise InputError("augment needs a training set with a point pool (pool_points > N)")
        near, inside = (float(v) for v in self.query_mix)
        if near < 0 or inside < 0 or near + inside > 1:
            raise InputError(
                f"query_mix fractions must be >= 0 with sum <= 1, got {self.query_mix}"
            )
        if self.coord_weight < 0 or self.dense_near_sigma < 0:
            raise InputError("coord_weight and dense_near_sigma must be >= 0")
        dim = rgb_input_dim(self.rgb)
        have = None if self.data.point_feats is None else int(self.data.point_feats.shape[2])
        if self.field_cfg.rgb_dim != dim or (have or 0) != dim:
            raise InputError(
                f"rgb={self.rgb!r} needs field rgb_dim={dim} and training point features "
                f"with {dim} channels; got rgb_dim={self.field_cfg.rgb_dim} and "
                f"{'no point features' if have is None else f'{have} channels'}"
            )
        if self.strategy not in STRATEGIES:
            raise InputError(f"strategy must be one of {list(STRATEGIES)}, got {self.strategy!r}")
        if self.strategy in PIPS_STRATEGIES and self.pips is None:
            raise InputError(
                f"strategy {self.strategy!r} needs the cached PIPS points (pips=...); "
                "run `pipspose train sampler` first"
            )
        if self.pips is not None and self.pips.points.shape[0] != len(self.data):
            raise InputError(
                f"pips cache has {self.pips.points.shape[0]} objects, data has {len(self.data)}"
            )
        for name in ("batch_size", "num_queries"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InputError(f"{name} must be a positive int, got {v!r}")
        if not 0 <= self.pips_dropout < 1:
            raise InputError(f"pips_dropout must be in [0, 1), got {self.pips_dropout}")
        if not (self.noise >= 0 and self.near_surface_sigma >= 0 and self.prior_std > 0):
            raise InputError(
                f"noise, near_surface_sigma must be >= 0 and prior_std > 0, got "
                f"{self.noise}, {self.near_surface_sigma}, {self.prior_std}"
            )

    def build_model(self) -> torch.nn.Module:
        return ImplicitField(self.field_cfg)

    def _new_settings(self) -> dict[str, Any]:
        """Settings added after checkpoints were first written, only where they differ
        from their defaults (so older checkpoints still resume)."""
        out: dict[str, Any] = {}
        if self.augment is not None:
            aug = dataclasses.asdict(self.augment)
            # added later: absent when it does nothing (off, or not a mug), so old runs
            # and the bottle / laptop teachers made before it was on still resume
            if self._hidden_handle is None:
                del aug["handle_symmetry"]
            out["augment"] = aug
        if tuple(self.query_mix) != (0.0, 0.0):
            out["query_mix"] = [float(v) for v in self.query_mix]
            out["dense_near_sigma"] = self.dense_near_sigma
        if self.coord_weight:
            out["coord_weight"] = self.coord_weight
        return out

    def _queries(
        self, d: TrainingSet, idx: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        diag = d.grid_side / 2  # (B,)
        if self.strategy == "dense":
            near_frac, in_frac = (float(v) for v in self.query_mix)
            n_near = int(round(near_frac * self.num_queries))
            n_in = int(round(in_frac * self.num_queries))
            n_cube = self.num_queries - n_near - n_in
            parts = []
            if n_cube > 0:
                qs = dense_cube_queries(d.points, d.R, d.t, d.s, generator, n_cube, diagonal=diag)
                parts.append(qs.points)
            if n_near > 0:
                surf = d.points if d.pool is None else d.pool
                pick = torch.randint(0, surf.shape[1], (len(idx), n_near), generator=generator)
                base = torch.gather(surf, 1, pick[..., None].expand(-1, -1, 3))
                off = torch.randn(base.shape, generator=generator) * self.dense_near_sigma
                parts.append(base + off * diag[:, None, None])
            if n_in > 0:
                # uniform in the object's box, canonical frame -> camera frame
                u = torch.rand(len(idx), n_in, 3, generator=generator) - 0.5
                box = u * (d.size / d.s[:, None])[:, None, :]
                cam = d.s[:, None, None] * box @ d.R.transpose(1, 2) + d.t[:, None, :]
                parts.append(cam)
            q = torch.cat(parts, dim=1)
            return q, canonical_coordinates(q, d.R, d.t, d.s)
        if self.strategy == "near_surface":
            sigma = self.near_surface_sigma * float(diag.mean())
            qs = near_surface_queries(d.points, d.R, d.t, d.s, generator, self.num_queries, sigma)
            return qs.points, qs.canonical
        if self.strategy == "observed":
            return d.points, canonical_coordinates(d.points, d.R, d.t, d.s)
        assert self.pips is not None
        count = self.pips.count[idx].to(torch.float32)
        if self.pips_dropout > 0:
            S = self.pips.points.shape[1]
            inside = torch.arange(S)[None] < count[:, None]
            r = torch.rand(len(idx), S, generator=generator)
            keep = inside & (r >= self.pips_dropout)
            # at least 3 survivors per object: the 3 valid points with the largest r
            top = torch.where(inside, r, torch.full_like(r, -1.0)).topk(min(3, S), -1).indices
            keep |= torch.zeros_like(keep).scatter_(1, top, True) & inside
            pick = torch.multinomial(
                keep.to(torch.float32), self.num_queries, replacement=True, generator=generator
            )
        else:
            u = torch.rand(len(idx), self.num_queries, generator=generator)
            pick = (u * count[:, None]).long().clamp_max(self.pips.points.shape[1] - 1)
        base = torch.gather(self.pips.points[idx], 1, pick[..., None].expand(-1, -1, 3))
        eps = torch.randn(base.shape, generator=generator) * (self.noise * diag)[:, None, None]
        q = base + eps
        return q, canonical_coordinates(q, d.R, d.t, d.s)

    def batch(self, step: int, generator: torch.Generator, rank: int, world_size: int) -> Any:
        """The step's global batch (a pure function of ``generator``), this rank's share:
        ``points (B, N, 3)``, ``queries (B, Q, 3)``, ``target (B, Q, 3)``,
        ``sym (B or 1, M, 3, 3)``, on :attr:`device`."""
        if self.batch_size % world_size:
            raise InputError(
                f"batch_size {self.batch_size} is not divisible by world_size {world_size}"
            )
        idx = self.data.pick(self.batch_size, generator)
        d = self.data.index(idx)
        queries, target = self._queries(d, idx, generator)
        points, sym = d.points, d.sym_rotations
        if self.augment is not None:
            assert d.pool is not None
            points, kept = augment_clouds_indexed(
                d.pool, self.data.num_points, generator, self.augment
            )
            if self._hidden_handle is not None:
                sym = cut_view_symmetry(
                    d.pool, d.R, d.t, d.s, d.size, sym, kept, self._hidden_handle
                )
        if self.rotation_augment:
            # Rotating the whole camera frame leaves the canonical targets unchanged.
            rot = random_rotations(len(idx), generator, dtype=points.dtype)
            points = points @ rot.transpose(1, 2)
            queries = queries @ rot.transpose(1, 2)
        share = self.batch_size // world_size
        sl = slice(rank * share, (rank + 1) * share)
        sym = sym if sym.shape[0] == 1 else sym[sl]
        out = {
            "points": points[sl].contiguous().to(self.device),
            "queries": queries[sl].contiguous().to(self.device),
            "target": target[sl].to(self.device),
            "sym": sym.to(self.device),
        }
        if d.point_feats is not None:  # frame-independent scalars: not rotated
            out["rgb"] = d.point_feats[sl].contiguous().to(self.device)
        return out

    def loss_dict(
        self, model: torch.nn.Module, batch: Any, generator: torch.Generator
    ) -> dict[str, torch.Tensor]:
        return field_loss(
            model,
            batch["points"],
            batch["queries"],
            batch["target"],
            batch["sym"],
            self.field_cfg.uncertainty,
            self.prior_std,
            batch.get("rgb"),
            self.coord_weight,
        )

    def validate(self, model: torch.nn.Module) -> dict[str, float]:
        """:func:`~pipspose.training.validation.validation_metrics` of ``model`` on
        :attr:`val_data` (``{}`` without it)."""
        if not self.val_data:
            return {}
        out: dict[str, float] = {}
        sq, n = 0.0, 0
        for split, data in self.val_data.items():
            vals = validation_metrics(model, data, self.device)
            out.update({f"{split}/{k}": v for k, v in vals.items()})
            sq += vals["coord_rms"] ** 2 * len(data)
            n += len(data)
        out["coord_rms"] = (sq / max(n, 1)) ** 0.5
        return out

    def config_dict(self) -> dict[str, Any]:
        """Everything that must match to resume, and what :func:`load_field` needs."""
        d = self.data
        extra = {} if self.rgb == "none" else {"rgb": self.rgb}  # old checkpoints lack it
        return {
            **extra,
            "kind": "field",
            "field": self.field_cfg.to_dict(),
            "strategy": self.strategy,
            "batch_size": self.batch_size,
            "num_queries": self.num_queries,
            "prior_std": self.prior_std,
            "noise": self.noise,
            "near_surface_sigma": self.near_surface_sigma,
            "rotation_augment": self.rotation_augment,
            "pips_dropout": self.pips_dropout,
            **self._new_settings(),
            "data": {
                "category": d.category,
                "num_objects": len(d),
                "num_points": d.num_points,
                "diagonal": None if d.diagonal != d.diagonal else d.diagonal,
                "first_source": d.sources[0],
            },
        }


@dataclass
class TeacherStage(FieldStage):
    """Stage 1: the field with the anisotropic uncertainty head on dense random
    queries (4096 in the grid cube), loss Eq. (adv2)."""

    name: str = "teacher"
    strategy: str = "dense"

    def __post_init__(self) -> None:
        if self.field_cfg.uncertainty != "anisotropic" or self.strategy != "dense":
            raise InputError(
                "the teacher needs uncertainty='anisotropic' and strategy='dense' (its Sigma "
                f"labels the pseudo ground truth), got {self.field_cfg.uncertainty!r}, "
                f"{self.strategy!r}"
            )
        super().__post_init__()


@dataclass
class StudentStage(FieldStage):
    """Stage 3: a fresh field trained only on the strategy's query points (PIPS by
    default), with small noise; any strategy and uncertainty of the ablation."""

    name: str = "student"
    strategy: str = "pips_s"


def load_field(ckpt_path: str | Path, map_location: str | torch.device = "cpu") -> ImplicitField:
    """Rebuild a trained field (teacher, student, baseline) from its checkpoint alone.

    The checkpoint's config holds the :class:`FieldConfig`; the model is returned in
    eval mode on ``map_location``.
    """
    ck = load_checkpoint(ckpt_path, map_location=map_location)
    stage = ck.config.get("stage", {})
    if not isinstance(stage, dict) or stage.get("kind") != "field" or "field" not in stage:
        raise DataFormatError(
            ckpt_path, "not an implicit-field checkpoint (config.stage.kind != 'field')"
        )
    model = ImplicitField(FieldConfig.from_dict(stage["field"]))
    try:
        model.load_state_dict(ck.model)
    except RuntimeError as err:
        msg = " ".join(str(err).split())
        raise DataFormatError(ckpt_path, f"weights do not match the stored config: {msg}") from None
    return model.to(map_location).eval()
