"""How many objects each PIPS-S inference rule leaves without a selection: the
noiseless threshold ``l > 0`` against the expected-size top-k (``expected_size_gate``),
for the trained samplers of one or more run folders, on their training objects (the
set the PIPS-S student's query cache is built from).

    python3 scripts/gate_rule_study.py --data D RUN [RUN ...]

Prints one Markdown row per (run, category): #P_C, #P_S under each rule (mean), the
objects with fewer than 3 P_S points (which fall back to P_C), and the mean share of
the threshold rule's P_S that the top-k set keeps.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from pipspose.training.data import load_training_set
from pipspose.training.sampler_stage import load_sampler


def study(run: Path, data: Path, category: str, batch: int = 8) -> dict[str, float]:
    cfg = json.loads((run / "run_config.json").read_text())
    net = load_sampler(run / category / "sampler" / "checkpoint.pt")
    ts = load_training_set(data, "train", category, int(cfg["n_points"]), torch.Generator())
    n_c, n_thr, n_exp, kept = [], [], [], []
    with torch.no_grad():
        for a in range(0, len(ts), batch):
            sl = slice(a, min(a + batch, len(ts)))
            args = (ts.points[sl], ts.grid_centre[sl], ts.grid_side[sl])
            thr = net(*args, gate_rule="threshold")
            exp = net(*args, gate_rule="expected")
            s_thr, s_exp = thr.gate_hard > 0.5, exp.gate_hard > 0.5
            n_c += thr.pos_c.sum(-1).tolist()
            n_thr += s_thr.sum(-1).tolist()
            n_exp += s_exp.sum(-1).tolist()
            for i in range(s_thr.shape[0]):
                if int(s_thr[i].sum()):
                    kept.append(float((s_thr[i] & s_exp[i]).sum() / s_thr[i].sum()))
    mean = lambda x: sum(x) / len(x) if x else float("nan")  # noqa: E731
    return {
        "objects": len(n_c),
        "n_c": mean(n_c),
        "n_s_threshold": mean(n_thr),
        "n_s_expected": mean(n_exp),
        "fallbacks_threshold": sum(n < 3 for n in n_thr),
        "fallbacks_expected": sum(n < 3 for n in n_exp),
        "threshold_kept": mean(kept),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--data", type=Path, required=True)
    args = ap.parse_args()
    print(
        "| run | category | objects | #P_C | #P_S threshold | #P_S expected | fallbacks threshold | fallbacks expected | threshold P_S kept |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        for cat in sorted(p.parent.parent.name for p in run.glob("*/sampler/checkpoint.pt")):
            r = study(run, args.data, cat)
            print(
                f"| {run.name} | {cat} | {r['objects']} | {r['n_c']:.0f} | {r['n_s_threshold']:.1f} "
                f"| {r['n_s_expected']:.1f} | {r['fallbacks_threshold']} | {r['fallbacks_expected']} "
                f"| {r['threshold_kept']:.2f} |"
            )


if __name__ == "__main__":
    main()
