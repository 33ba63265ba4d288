"""Where the holdout-pose split fails: each object's camera elevation (above the
object's horizon) beside its rotation error and coordinate RMS, from ``eval synth
--json-out`` files, summarised per elevation band.

    python3 scripts/errors_by_elevation.py eval_bottle.json eval_laptop.json ...

Training views have elevations in [10, 60] deg; the holdout-pose split takes [-20, 0]
(from below: surfaces never seen in training appear, e.g. a mug's closed bottom) and
[70, 85] (from above). A rotation error above 150 deg is a near half-turn (a flip).

    python3 scripts/errors_by_elevation.py eval_mug.json --by handle

groups every split's mugs by the frame's ``gt_handle_visibility`` instead (read from
each object's ``<frame>_gt.json``, so the dataset must still be where the eval found
it); a hidden handle is scored as symmetric about y (the NOCS rule).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

BANDS = ((-90.0, -10.0), (-10.0, 10.0), (10.0, 60.0), (60.0, 90.0))


def elevation_deg(M_gt: np.ndarray) -> float:
    """Angle of the object-to-camera ray above the object's horizontal (NOCS x-z) plane."""
    R = M_gt[:3, :3] / np.linalg.norm(M_gt[:3, 0])
    to_cam = -M_gt[:3, 3] / np.linalg.norm(M_gt[:3, 3])
    return float(np.degrees(np.arcsin(np.clip(R[:, 1] @ to_cam, -1, 1))))


def rotation_error_deg(M_pred: np.ndarray, M_gt: np.ndarray, axis_only: bool) -> float:
    """Geodesic angle, or the up-axis angle for a category symmetric about it."""
    P = M_pred[:3, :3] / np.linalg.norm(M_pred[:3, 0])
    G = M_gt[:3, :3] / np.linalg.norm(M_gt[:3, 0])
    if axis_only:
        return float(np.degrees(np.arccos(np.clip(P[:, 1] @ G[:, 1], -1, 1))))
    return float(np.degrees(np.arccos(np.clip((np.trace(P.T @ G) - 1) / 2, -1, 1))))


def handle_visible(source: str) -> int:
    """``gt_handle_visibility`` of the object ``<frame path>#inst<id>`` (its _gt.json)."""
    frame, inst = source.split("#inst")
    gt = json.loads(Path(frame + "_gt.json").read_text())
    return int(gt["gt_handle_visibility"][gt["inst_ids"].index(int(inst))])


def _errors(o: dict, axis_only: bool) -> tuple[float, float, float]:
    G, P = np.array(o["M_gt"]), np.array(o["M_pred"])
    cm = float(np.linalg.norm(P[:3, 3] - G[:3, 3])) * 100
    return rotation_error_deg(P, G, axis_only), cm, o["coord_rms"]


def _row(label: str, groups: str, rows: list[tuple[float, float, float]]) -> str:
    a = np.array(rows)
    hit = float(np.mean((a[:, 0] <= 5) & (a[:, 1] <= 5)))
    return (f"| {label} | {groups} | {len(a)} | {hit:.2f} | {int((a[:, 0] > 150).sum())} | "
            f"{np.median(a[:, 1]):.1f} | {np.median(a[:, 2]):.3f} |")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("evals", nargs="+", type=Path)
    ap.add_argument("--split", default="test_holdout_pose", help="with --by elevation")
    ap.add_argument("--by", choices=("elevation", "handle"), default="elevation")
    args = ap.parse_args(argv)
    head = "elevation band (deg)" if args.by == "elevation" else "split, handle"
    print(f"| category | {head} | objects | 5deg5cm | flips (> 150 deg) | cm median | "
          "coord_rms median |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for path in args.evals:
        objs = [o for o in json.loads(path.read_text())["objects"] if o["M_pred"] is not None]
        if args.by == "handle":
            for split in sorted({o["split"] for o in objs}):
                for hv, name in ((1, "visible"), (0, "hidden")):
                    rows = [_errors(o, hv == 0) for o in objs
                            if o["split"] == split and handle_visible(o["source"]) == hv]  # fmt: skip
                    if rows:
                        print(_row(objs[0]["category"], f"{split}, {name}", rows))
            continue
        objs = [o for o in objs if o["split"] == args.split]
        for lo, hi in BANDS:
            rows = [_errors(o, o["category"] in ("bottle", "bowl", "can")) for o in objs
                    if lo <= elevation_deg(np.array(o["M_gt"])) < hi]  # fmt: skip
            if rows:
                print(_row(objs[0]["category"], f"[{lo:g}, {hi:g})", rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
