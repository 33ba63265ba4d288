"""The printed table and the JSON record of a NOCS mAP result
(:class:`pipspose.evaluation.nocs_map.NocsMapResult`), as ``pipspose eval nocs`` shows
and writes them."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pipspose.evaluation.nocs_map import HEADLINE_KEYS, NocsMapResult

__all__ = ["format_table", "result_to_json"]

_IOU_LABEL = {
    "legacy": "legacy (the published NOCS IoU, per-corner max/min bug included)",
    "corrected": "corrected (axis-aligned camera-frame boxes)",
}


def _fmt(x: float | None) -> str:
    if x is None:
        return "-"
    return "nan" if math.isnan(x) else f"{x:.4f}"


def format_table(r: NocsMapResult) -> str:
    """The per-class headline table, with the settings that produced it."""
    matching = (
        f"pose matched only among pairs matched at IoU {r.iou_pose_threshold:g} (standard)"
        if r.use_matches_for_pose
        else "pose matched over all predictions and ground truths"
    )
    lines = [
        "NOCS mAP; values are fractions in [0, 1]",
        f"IoU variant: {_IOU_LABEL[r.iou_variant]}",
        f"grid: {r.grid}; {matching}",
        "",
        f"{'class':<8}" + "".join(f"{k:>9}" for k in HEADLINE_KEYS) + f"{'#gt':>7}{'#pred':>7}",
    ]
    head = r.headline()
    for i, name in enumerate((*r.classes, "mean")):
        counts = f"{r.num_gt[i]:>7}{r.num_pred[i]:>7}" if name != "mean" else ""
        vals = "".join(f"{_fmt(head[name][k]):>9}" for k in HEADLINE_KEYS)
        lines.append(f"{name:<8}{vals}{counts}")
    if r.excluded:
        lines.append(f"excluded from the mean (no ground truth): {', '.join(r.excluded)}")
    return "\n".join(lines)


def _nan_to_none(x: Any) -> Any:
    if isinstance(x, float) and math.isnan(x):
        return None
    if isinstance(x, list):
        return [_nan_to_none(v) for v in x]
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    return x


def result_to_json(r: NocsMapResult, source: str) -> dict[str, Any]:
    """Everything the table shows plus the full AP arrays; NaN becomes ``null``."""
    rows = [*r.classes, "mean"]
    return _nan_to_none(
        {
            "headline": r.headline(),
            "settings": {**r.settings(), "results": source},
            "classes": rows,
            "iou_thresholds": r.iou_thresholds.tolist(),
            "degree_thresholds": r.degree_thresholds.tolist(),
            "shift_thresholds_cm": r.shift_thresholds.tolist(),
            "iou_ap": {n: r.iou_ap[i].tolist() for i, n in enumerate(rows)},
            "pose_ap": {n: r.pose_ap[i].tolist() for i, n in enumerate(rows)},
            "num_gt": dict(zip(r.classes, np.asarray(r.num_gt).tolist())),
            "num_pred": dict(zip(r.classes, np.asarray(r.num_pred).tolist())),
            "excluded_from_mean": list(r.excluded),
        }
    )
