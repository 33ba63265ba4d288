"""Where the holdout-pose split fails: each object's camera elevation (above the
object's horizon) beside its rotation error and coordinate RMS, from ``eval synth
--json-out`` files, summarised per elevation band.

    python3 scripts/errors_by_elevation.py eval_bottle.json eval_laptop.json ...

Training views have elevations in [10, 60] deg; the holdout-pose split takes [-20, 0]
(from below: surfaces never seen in training appear, e.g. a mug's closed bottom) and
[70, 85] (from above). A rotation error above 150 deg is a near half-turn (a flip).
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("evals", nargs="+", type=Path)
    ap.add_argument("--split", default="test_holdout_pose")
    args = ap.parse_args(argv)
    print(
        "| category | elevation band (deg) | objects | 5deg5cm | flips (> 150 deg) | coord_rms median |"
    )
    print("|---|---|---|---|---|---|")
    for path in args.evals:
        objs = [o for o in json.loads(path.read_text())["objects"] if o["split"] == args.split]
        for lo, hi in BANDS:
            rows = []
            for o in objs:
                if o["M_pred"] is None:
                    continue
                G, P = np.array(o["M_gt"]), np.array(o["M_pred"])
                el = elevation_deg(G)
                if not lo <= el < hi:
                    continue
                deg = rotation_error_deg(P, G, o["category"] in ("bottle", "bowl", "can"))
                cm = float(np.linalg.norm(P[:3, 3] - G[:3, 3])) * 100
                rows.append((deg, cm, o["coord_rms"]))
            if not rows:
                continue
            a = np.array(rows)
            hit = float(np.mean((a[:, 0] <= 5) & (a[:, 1] <= 5)))
            print(f"| {objs[0]['category']} | [{lo:g}, {hi:g}) | {len(a)} | {hit:.2f} | "
                  f"{int((a[:, 0] > 150).sum())} | {np.median(a[:, 2]):.3f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
