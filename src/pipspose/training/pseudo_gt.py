"""Pseudo ground truth of the PIPS estimation network (paper Sec. "Pseudo ground
truth"): the frozen teacher labels dense random queries by their uncertainty, the labels
are voted into the ``h^3`` grid of every training object, and the teacher's Sigma at the
voxel centres is kept for the stability loss.

Decisions (the paper leaves them open):

* **What omega thresholds** (:attr:`SamplerConfig.omega_mode`). ``"median"``
  (default): ``tr(S S^T)`` divided by the median trace of the object's queries, so
  ``omega = 0.5`` means "half as uncertain as a typical point of this object's cube";
  unit-free and stable across teachers trained for different times. ``"raw"``:
  ``tr(S S^T)`` itself, in canonical units (box diagonal 1; the field's Sigma is in the
  canonical frame). ``tr(S S^T) = tr(Sigma)`` for any uncertainty head.
  ``"quantile"``: the ``omega`` fraction of each object's queries with the smallest
  trace (``0 < omega < 1``), so the positive fraction is the same whatever the
  teacher. The median ratio is not: the `small` preset's group-I teacher needed omega
  0.8 to mark the share of voxels that 0.5 marked for tiny's (docs/decisions.md).
* **Voting**: the queries of one object are ``pgt_queries`` uniform points in its cube
  *plus the V voxel centres*; a voxel is positive when strictly more than half of the
  queries inside it are positive. The centre's own vote means no voxel is empty, so
  there is no special rule for empty voxels, and a tie counts as negative.
* **Sigma at the voxel centres**: principal standard deviations ``(V, 3)`` and axes
  ``(V, 3, 3)`` of the teacher's ``Sigma`` (eigen-decomposition, canonical units),
  with the voxel centres mapped to the canonical frame by the ground-truth pose,
  ``x = R^T (c - t) / s``, so points and Sigma live in one frame (the eigenvalues of the
  stability matrix do not depend on which frame, only on using one).

The artifact (``RUN/<category>/pseudo_gt.pt``) is a dict of tensors plus a metadata
dict, written atomically and read with ``weights_only=True``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import torch
from tqdm import tqdm

from pipspose.errors import DataFormatError, InputError
from pipspose.models.field import ImplicitField
from pipspose.models.sampler import SamplerConfig
from pipspose.models.voxel import point_to_voxel, voxel_centres
from pipspose.training.checkpoint import first_sentence
from pipspose.training.data import TrainingSet
from pipspose.utils.atomic import atomic_write

__all__ = [
    "FORMAT",
    "PseudoGT",
    "VoteResult",
    "compute_pseudo_gt",
    "label_queries",
    "load_pseudo_gt",
    "save_pseudo_gt",
    "vote_voxels",
]

log = logging.getLogger(__name__)

FORMAT = "pipspose-pseudo-gt-v1"
_MAKE = (
    "it is made by `pipspose train sampler --preset P --data DIR --out RUN` (or `train all`), "
    "which labels the training set with the trained teacher"
)
_TENSORS = (
    "labels",
    "pos_votes",
    "votes",
    "std",
    "axes",
    "stab_points",
    "grid_centre",
    "grid_side",
)


class VoteResult(NamedTuple):
    """Result of :func:`vote_voxels`."""

    labels: torch.Tensor
    """``(B, V)`` bool voxel labels."""
    pos_votes: torch.Tensor
    """``(B, V)`` long, positive queries per voxel."""
    votes: torch.Tensor
    """``(B, V)`` long, queries per voxel."""


def label_queries(trace: torch.Tensor, omega: float, mode: str = "median") -> torch.Tensor:
    """Positive queries: ``tr(S S^T) < omega`` (raw), ``tr / median(tr) < omega`` or
    ``tr`` below its ``omega``-quantile (per object), see the module docstring.

    Args:
        trace: ``(B, Q)`` ``tr(Sigma)`` of every query.
        omega: threshold.
        mode: ``"median"``, ``"raw"`` or ``"quantile"``.
    Returns:
        ``(B, Q)`` bool.

    >>> label_queries(torch.tensor([[1.0, 2.0, 4.0, 8.0, 16.0]]), 0.5).tolist()
    [[True, False, False, False, False]]
    """
    if mode == "raw":
        return trace < omega
    if mode == "median":
        med = trace.median(dim=-1, keepdim=True).values.clamp_min(1e-30)
        return trace / med < omega
    if mode == "quantile":
        if not 0 < omega < 1:
            raise InputError(f"omega_mode='quantile' needs 0 < omega < 1, got {omega}")
        # k smallest per object (ties broken by position): exactly round(omega Q) positive
        k = max(1, round(omega * trace.shape[-1]))
        idx = trace.topk(k, dim=-1, largest=False).indices
        return torch.zeros_like(trace, dtype=torch.bool).scatter_(-1, idx, True)
    raise InputError(f"omega_mode must be 'median', 'raw' or 'quantile', got {mode!r}")


def vote_voxels(index: torch.Tensor, positive: torch.Tensor, h: int) -> VoteResult:
    """Majority vote of query labels per voxel: positive iff strictly more than half of
    the voxel's queries are positive (empty voxels and ties are negative).

    Args:
        index: ``(B, Q)`` long flat voxel index of every query.
        positive: ``(B, Q)`` bool query labels.
        h: voxels per side.
    Returns:
        :class:`VoteResult` of ``(B, V)`` tensors.

    >>> r = vote_voxels(torch.zeros(1, 5, dtype=torch.long), torch.tensor([[1, 1, 0, 1, 0]]).bool(), 1)
    >>> r.labels.tolist(), r.votes.tolist()
    ([[True]], [[5]])
    """
    if index.shape != positive.shape or index.dim() != 2:
        raise InputError(
            f"index and positive must both be (B, Q), got {tuple(index.shape)}, {tuple(positive.shape)}"
        )
    B, V = index.shape[0], h**3
    if index.numel() and (index.min() < 0 or index.max() >= V):
        raise InputError(
            f"voxel index must be in [0, {V}), got [{int(index.min())}, {int(index.max())}]"
        )
    ones = torch.ones_like(index)
    votes = torch.zeros(B, V, dtype=torch.long, device=index.device).scatter_add(1, index, ones)
    pos = torch.zeros_like(votes).scatter_add(1, index, positive.long())
    return VoteResult(2 * pos > votes, pos, votes)


@dataclass
class PseudoGT:
    """The pseudo ground truth of ``S`` training objects with ``V = h^3`` voxels.

    Attributes:
        labels: ``(S, V)`` bool voxel labels (Eq. loss1 targets).
        pos_votes: ``(S, V)`` long positive votes; ``votes``: ``(S, V)`` all votes.
        std: ``(S, V, 3)`` principal standard deviations of the teacher's Sigma at the
            voxel centres, canonical units.
        axes: ``(S, V, 3, 3)`` principal axes (columns), canonical frame.
        stab_points: ``(S, V, 3)`` voxel centres in the canonical frame.
        grid_centre: ``(S, 3)`` and grid_side ``(S,)``: the grids (camera frame, metres).
        meta: ``h``, ``omega``, ``omega_mode``, ``num_queries``, ``teacher_step``,
            ``category``, ``diagonal``, ``sources``, ``query_positive_fraction``,
            ``voxel_positive_fraction``.
    """

    labels: torch.Tensor
    pos_votes: torch.Tensor
    votes: torch.Tensor
    std: torch.Tensor
    axes: torch.Tensor
    stab_points: torch.Tensor
    grid_centre: torch.Tensor
    grid_side: torch.Tensor
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def index(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """The tensors of objects ``idx`` (``(B,)`` long), keyed by attribute name."""
        return {k: getattr(self, k)[idx] for k in _TENSORS}


@torch.no_grad()
def compute_pseudo_gt(
    teacher: ImplicitField,
    data: TrainingSet,
    cfg: SamplerConfig,
    generator: torch.Generator,
    teacher_step: int = -1,
    progress: bool = False,
) -> PseudoGT:
    """Label every object of ``data`` with the frozen teacher (see the module docstring).

    Args:
        teacher: a trained field with an uncertainty head (``cov`` not None).
        data: the category's :class:`~pipspose.training.data.TrainingSet`
            (points ``(S, N, 3)``, grids, poses).
        cfg: gives ``h``, ``omega``, ``omega_mode``, ``pgt_queries``, ``pgt_batch``.
        generator: draws the dense queries.
        teacher_step: the teacher checkpoint's step (recorded in the metadata).
        progress: show a progress bar.
    Returns:
        :class:`PseudoGT`; the positive fractions are logged and in ``meta``.
    """
    if teacher.cfg.uncertainty == "none":
        raise InputError("the teacher has no uncertainty head (uncertainty='none'); cannot label")
    was_training = teacher.training
    teacher.eval()
    ref = next(teacher.parameters())
    h, Q = cfg.h, cfg.pgt_queries
    S = len(data)
    outs: dict[str, list[torch.Tensor]] = {k: [] for k in _TENSORS}
    q_pos = q_all = 0
    starts = range(0, S, cfg.pgt_batch)
    for a in tqdm(starts, desc="pseudo-gt", disable=not progress, leave=False):
        sl = slice(a, min(a + cfg.pgt_batch, S))
        pts = data.points[sl].to(ref)
        centre, side = data.grid_centre[sl].to(ref), data.grid_side[sl].to(ref)
        B = pts.shape[0]
        centres = voxel_centres(centre, side, h)  # (B, V, 3)
        u = torch.rand(B, Q, 3, generator=generator, dtype=ref.dtype).to(ref.device) - 0.5
        dense = centre[:, None] + side[:, None, None] * u
        queries = torch.cat([dense, centres], dim=1)  # the centres vote too: no empty voxel
        if data.point_feats is None:
            out = teacher(pts, queries)
        else:  # per-point RGB features (rgb="colour"), fused by the field
            out = teacher(pts, queries, data.point_feats[sl].to(ref))
        if out.cov is None:
            raise InputError("the teacher returned no covariance; cannot label")
        cov = 0.5 * (out.cov + out.cov.transpose(-1, -2))
        trace = cov.diagonal(dim1=-2, dim2=-1).sum(-1)  # tr(S S^T) = tr(Sigma)
        pos = label_queries(trace, cfg.omega, cfg.omega_mode)
        q_pos += int(pos.sum())
        q_all += pos.numel()
        vote = vote_voxels(point_to_voxel(queries, centre, side, h).index, pos, h)
        evals, evecs = torch.linalg.eigh(cov[:, Q:].double())
        R, t, s = data.R[sl].to(ref), data.t[sl].to(ref), data.s[sl].to(ref)
        canon = torch.einsum("bji,bvj->bvi", R, centres - t[:, None]) / s[:, None, None]
        for k, v in (
            ("labels", vote.labels),
            ("pos_votes", vote.pos_votes),
            ("votes", vote.votes),
            ("std", evals.clamp_min(0).sqrt().to(ref.dtype)),
            ("axes", evecs.to(ref.dtype)),
            ("stab_points", canon),
            ("grid_centre", centre),
            ("grid_side", side),
        ):
            outs[k].append(v.cpu())
    teacher.train(was_training)
    tensors = {k: torch.cat(v) for k, v in outs.items()}
    labels = tensors["labels"]
    meta = {
        "format": FORMAT,
        "h": h,
        "omega": float(cfg.omega),
        "omega_mode": cfg.omega_mode,
        "num_queries": Q,
        "teacher_step": int(teacher_step),
        "category": data.category,
        # 0 = instance level (each object's own diagonal), as SamplerConfig.grid_diagonal.
        "diagonal": 0.0 if math.isnan(data.diagonal) else float(data.diagonal),
        "sources": list(data.sources),
        "query_positive_fraction": q_pos / max(q_all, 1),
        "voxel_positive_fraction": float(labels.float().mean()),
        "voxel_positives_per_object": [int(n) for n in labels.sum(-1)],
    }
    log.info(
        "pseudo-gt %s: %d objects, positive fraction %.3f of queries, %.3f of voxels "
        "(omega=%g, %s)",
        data.category,
        S,
        meta["query_positive_fraction"],
        meta["voxel_positive_fraction"],
        cfg.omega,
        cfg.omega_mode,
    )
    return PseudoGT(**tensors, meta=meta)


def save_pseudo_gt(path: str | Path, pgt: PseudoGT) -> None:
    """Write the artifact atomically (a crash keeps the previous file or none)."""
    payload: dict[str, Any] = {k: getattr(pgt, k) for k in _TENSORS}
    payload["meta"] = dict(pgt.meta, format=FORMAT)
    with atomic_write(path, "wb") as f:
        torch.save(payload, f)


def load_pseudo_gt(path: str | Path, expected: dict[str, Any] | None = None) -> PseudoGT:
    """Read an artifact written by :func:`save_pseudo_gt` (``weights_only=True``).

    Args:
        path: the ``pseudo_gt.pt`` file.
        expected: metadata entries that must match (e.g. ``{"h": 8, "omega": 0.5,
            "teacher_step": 2000, "sources": [...]}``).
    Raises:
        DataFormatError: naming the file, when it is missing, corrupt, not a pseudo-GT
            artifact, inconsistent, or made with other settings; the message says
            which command makes it.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, f"pseudo ground truth not found; {_MAKE}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for truncated/corrupt files
        raise DataFormatError(
            path,
            f"pseudo ground truth is corrupt or truncated ({type(err).__name__}: "
            f"{first_sentence(err)}); delete it "
            f"and rerun: {_MAKE}",
        ) from None
    meta = payload.get("meta") if isinstance(payload, dict) else None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DataFormatError(
            path, f"not a pseudo ground-truth artifact of format {FORMAT}; {_MAKE}"
        )
    missing = [k for k in _TENSORS if not isinstance(payload.get(k), torch.Tensor)]
    if missing:
        raise DataFormatError(path, f"pseudo ground truth lacks tensors {missing}; {_MAKE}")
    pgt = PseudoGT(**{k: payload[k] for k in _TENSORS}, meta=meta)
    _check_shapes(path, pgt)
    for k, want in (expected or {}).items():
        have = meta.get(k, "<missing>")
        if have != want:
            shown = (
                f"{len(have)} entries" if isinstance(have, list) and len(have) > 5 else repr(have)
            )
            wants = (
                f"{len(want)} entries" if isinstance(want, list) and len(want) > 5 else repr(want)
            )
            raise DataFormatError(
                path,
                f"pseudo ground truth was made with {k}={shown}, this run needs {wants}; delete "
                f"it and rerun: {_MAKE}",
            )
    return pgt


def _check_shapes(path: Path, pgt: PseudoGT) -> None:
    S, V = pgt.labels.shape if pgt.labels.dim() == 2 else (-1, -1)
    h = pgt.meta.get("h")
    want = {
        "labels": (S, V),
        "pos_votes": (S, V),
        "votes": (S, V),
        "std": (S, V, 3),
        "axes": (S, V, 3, 3),
        "stab_points": (S, V, 3),
        "grid_centre": (S, 3),
        "grid_side": (S,),
    }
    bad = [
        f"{k} {tuple(getattr(pgt, k).shape)} != {w}"
        for k, w in want.items()
        if tuple(getattr(pgt, k).shape) != w
    ]
    if S < 0 or not isinstance(h, int) or V != h**3 or bad:
        raise DataFormatError(
            path,
            f"pseudo ground truth is inconsistent (h={h!r}, {'; '.join(bad) or 'labels not (S, V)'}); {_MAKE}",
        )
    if len(pgt.meta.get("sources", [])) != S:
        raise DataFormatError(
            path,
            f"pseudo ground truth has {S} objects but {len(pgt.meta.get('sources', []))} sources; {_MAKE}",
        )
