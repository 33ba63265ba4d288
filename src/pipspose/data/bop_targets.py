"""Which ground-truth instances a BOP19 target covers (the rule the loader and the
scoring share)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["valid_gt_mask"]


def valid_gt_mask(
    obj_ids: Sequence[int], visib_fracts: Sequence[float], inst_counts: Mapping[int, int]
) -> np.ndarray:
    """The GT instances of one image that its targets cover: per object, its
    ``inst_count`` most visible instances (a stable sort, so ties keep ``gt_id`` order),
    as the toolkit's BOP19 scoring does with ``visib_gt_min = -1``
    (``scripts/eval_calc_scores.py``). Objects without a target cover nothing.

    Args:
        obj_ids: ``(G,)`` the ``obj_id`` of each GT, in ``scene_gt.json`` order.
        visib_fracts: ``(G,)`` their ``visib_fract`` (``scene_gt_info.json``).
        inst_counts: ``{obj_id: inst_count}`` of the image's targets.
    Returns:
        ``(G,)`` bool.

    >>> valid_gt_mask([1, 1, 2], [0.2, 0.9, 0.5], {1: 1})
    array([False,  True, False])
    """
    order = sorted(range(len(obj_ids)), key=lambda g: visib_fracts[g], reverse=True)
    left = dict(inst_counts)
    valid = np.zeros(len(obj_ids), dtype=bool)
    for g in order:
        o = obj_ids[g]
        if left.get(o, 0) > 0:
            valid[g] = True
            left[o] -= 1
    return valid
