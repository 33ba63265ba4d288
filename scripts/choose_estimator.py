"""Choose a trained field's test-time query points and RANSAC inlier threshold on
validation data, and store them with the field (``estimator.json``, read by
``PoseEstimator.from_run``).

    python3 scripts/choose_estimator.py RUN VAL_DATA CATEGORY [--field teacher]

Candidates: the observed points at RANSAC thresholds 0.05 / 0.1 / 0.2 (canonical units)
and the dense cube at 0.1; every test_* split of VAL_DATA (generate it with another
``--seed`` than the test data). The best 5deg5cm wins, ties go to the lower rotation
median. Run with ``OMP_NUM_THREADS=1`` on a shared machine.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipspose.pose.settings import write_settings
from pipspose.runs.evaluate import evaluate_synth

CANDIDATES = (("observed", 0.05), ("observed", 0.1), ("observed", 0.2), ("dense", 0.1))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path, help="validation dataset root")
    ap.add_argument("category")
    ap.add_argument("--field", default="teacher")
    args = ap.parse_args(argv)
    cands = {}
    for queries, thr in CANDIDATES:
        p = evaluate_synth(
            args.run, args.data, args.field, [args.category], None, "cpu", 8, 0, False,
            False, queries=queries, ransac_threshold=thr,
        )  # fmt: skip
        row = {s: round(v["acc_5deg5cm"], 3) for s, v in p["per_split"].items()}
        row.update(
            all=round(p["acc_5deg5cm"], 4),
            deg=round(p["rot_err_median_deg"], 2),
            cm=round(p["trans_err_median_cm"], 2),
        )
        cands[f"{queries}@{thr}"] = row
        print(args.category, queries, thr, row, flush=True)
    best = max(cands, key=lambda k: (cands[k]["all"], -cands[k]["deg"]))
    queries, thr = best.split("@")
    path = write_settings(
        args.run / args.category / args.field,
        {"queries": queries, "ransac_threshold": float(thr)},
        chosen_on=f"{args.data}, all test_* splits",
        metric="5deg5cm, then rotation median",
        candidates=cands,
    )
    print("chose", best, "->", path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
