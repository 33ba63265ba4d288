"""Where the student field is queried at inference: the sampler's ``P_S`` with its
fallbacks (:func:`select_queries`), the dense baseline's cube (:func:`dense_queries`)
and the robustness study's perturbation of the chosen points
(:func:`perturb_queries`)."""

from __future__ import annotations

import logging
from typing import Any, NamedTuple

import torch

__all__ = [
    "MIN_QUERIES",
    "QuerySelection",
    "default_queries",
    "dense_queries",
    "perturb_queries",
    "select_queries",
]

log = logging.getLogger("pipspose.pose.estimator")

MIN_QUERIES = 3
"""A similarity needs 3 non-collinear correspondences."""

#: The test-time query set of a field trained with each non-PIPS-S strategy (the PIPS-S
#: strategies query ``"pips"``).
STRATEGY_QUERIES = {
    "dense": "dense",
    "observed": "observed",
    "near_surface": "observed",
    "pips_c": "pips_c",
}


def default_queries(strategy: str) -> str:
    """The :attr:`~pipspose.pose.estimator.EstimatorConfig.queries` a field trained with ``strategy`` is queried
    at (what :meth:`~pipspose.pose.estimator.PoseEstimator.from_run` picks): ``pips`` for the PIPS-S strategies."""
    return STRATEGY_QUERIES.get(strategy, "pips")


class QuerySelection(NamedTuple):
    """Padded per-object query points chosen from the sampler's output."""

    queries: torch.Tensor
    """``(B, Q, 3)``; rows padded by repeating their first point."""
    valid: torch.Tensor
    """``(B, Q)`` bool, ``False`` on padding."""
    num_pips_c: torch.Tensor
    num_pips_s: torch.Tensor
    source: list[str]


def select_queries(points: torch.Tensor, out: Any, use_pips_s: bool = True) -> QuerySelection:
    """``P_S``, or ``P_C`` when ``#P_S < 3``, or the observed points when ``#P_C < 3``
    (``use_pips_s=False``: ``P_C`` itself, reported as ``"pips_s"`` source).

    Args:
        points: ``(B, N, 3)`` observed clouds (the last fallback).
        out: sampler output with ``centres (B, V, 3)``, ``pos_c (B, V)``,
            ``gate_hard (B, V)`` (values > 0.5 count as selected).
    Returns:
        :class:`QuerySelection`.

    >>> from types import SimpleNamespace
    >>> c = torch.arange(12.0).reshape(1, 4, 3)
    >>> o = SimpleNamespace(centres=c, pos_c=torch.tensor([[1, 1, 1, 0]]),
    ...                     gate_hard=torch.tensor([[1, 0, 0, 1]]))
    >>> sel = select_queries(torch.zeros(1, 5, 3), o)
    >>> sel.source, sel.queries.shape, int(sel.num_pips_s[0])
    (['pips_c'], torch.Size([1, 3, 3]), 1)
    """
    pos_c = out.pos_c > 0.5
    # use_pips_s=False: the PIPS-C-only variant queries all of P_C (w/o PIPS-S ablation)
    pos_s = ((out.gate_hard > 0.5) if use_pips_s else torch.ones_like(pos_c)) & pos_c
    chosen, source = [], []
    for b in range(points.shape[0]):
        if int(pos_s[b].sum()) >= MIN_QUERIES:
            chosen.append(out.centres[b, pos_s[b]])
            source.append("pips_s")
        elif int(pos_c[b].sum()) >= MIN_QUERIES:
            log.warning(
                "object %d: PIPS-S selected %d points (< %d); using the %d PIPS-C points",
                b, int(pos_s[b].sum()), MIN_QUERIES, int(pos_c[b].sum()),
            )  # fmt: skip
            chosen.append(out.centres[b, pos_c[b]])
            source.append("pips_c")
        else:
            log.warning(
                "object %d: PIPS-C found %d positive voxels (< %d); using the observed points",
                b, int(pos_c[b].sum()), MIN_QUERIES,
            )  # fmt: skip
            chosen.append(points[b])
            source.append("observed")
    Q = max(c.shape[0] for c in chosen)
    queries = torch.stack([torch.cat([c, c[:1].expand(Q - c.shape[0], 3)]) for c in chosen])
    ar = torch.arange(Q, device=points.device)
    valid = torch.stack([ar < c.shape[0] for c in chosen])
    return QuerySelection(
        queries.to(points.dtype), valid, pos_c.sum(-1).long(), pos_s.sum(-1).long(), source
    )


def perturb_queries(
    sel: QuerySelection, noise_std: float, dropout: float, generator: torch.Generator
) -> QuerySelection:
    """The robustness study's test-time perturbation of the chosen points: each valid
    point dropped with probability ``dropout`` (at least 3 kept per object), then
    ``N(0, noise_std^2)`` added to every coordinate.

    Args:
        sel: ``queries (B, Q, 3)``, ``valid (B, Q)``.
        noise_std: metres. dropout: in ``[0, 1)``.
    Returns:
        The same selection with perturbed ``queries`` and ``valid``.
    """
    q, valid = sel.queries, sel.valid
    if dropout > 0:
        u = torch.rand(valid.shape, generator=generator).to(valid.device)
        keep = valid & (u >= dropout)
        # keep the 3 valid points with the largest u wherever fewer than 3 survive
        few = keep.sum(-1) < MIN_QUERIES
        if bool(few.any()):
            score = torch.where(valid, u, torch.full_like(u, -1.0))
            top = score.topk(min(MIN_QUERIES, score.shape[1]), dim=-1).indices
            forced = torch.zeros_like(keep).scatter_(1, top, True) & valid
            keep = torch.where(few[:, None], forced, keep)
        valid = keep
    if noise_std > 0:
        eps = torch.randn(q.shape, generator=generator, dtype=q.dtype).to(q.device)
        q = q + noise_std * eps
    return sel._replace(queries=q, valid=valid)


def dense_queries(
    centre: torch.Tensor, side: float, count: int, generator: torch.Generator
) -> torch.Tensor:
    """``(B, count, 3)`` points uniform in the cubes of side ``side`` centred at
    ``centre (B, 3)`` (the dense baseline's test-time queries)."""
    u = torch.rand(centre.shape[0], count, 3, generator=generator, dtype=centre.dtype)
    return centre[:, None] + (u.to(centre.device) - 0.5) * side
