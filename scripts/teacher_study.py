"""Does a teacher learn pose? Train only the teacher of a run preset with a few settings
changed, then evaluate it with dense cube queries on the synthetic test subsets (the
study in docs/results.md, "Why the tiny field does not learn rotation").

    python3 scripts/teacher_study.py --data D --out DIR --steps 2000 --group I
    python3 scripts/teacher_study.py --data D --out DIR --steps 2000 --no-augment
    python3 scripts/teacher_study.py --data D --out DIR --steps 2000 --loss mse_detached

``--loss mse_detached`` trains the coordinates on plain MSE and Sigma on Eq. (adv2) with
the coordinates detached (the check for the heteroscedastic-loss pitfall). Prints one
JSON line and appends it to ``DIR/rows.jsonl``; the run goes to ``DIR/<name>`` and resumes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import torch

import pipspose.training.stages as stages
from pipspose.configs.run_presets import RUN_PRESETS, run_preset
from pipspose.losses.uncertainty import anisotropic_kl_loss
from pipspose.models.heads import covariance_factors
from pipspose.runs.evaluate import evaluate_synth
from pipspose.runs.train import run_training

KEYS = ("rot_err_median_deg", "rot_err_mean_deg", "trans_err_median_cm", "acc_5deg5cm",
        "acc_10deg10cm")  # fmt: skip


def _mse_detached_loss(original: Any) -> Any:
    def loss(
        model, points, queries, target, sym_rotations, uncertainty, prior_std=None, rgb_feats=None
    ):  # type: ignore[no-untyped-def]
        prior = stages.DEFAULT_PRIOR_STD if prior_std is None else prior_std
        if uncertainty != "anisotropic":
            return original(
                model, points, queries, target, sym_rotations, uncertainty, prior, rgb_feats
            )
        out = model(points, queries, rgb_feats)
        tgt = stages.symmetric_target(out.coords, target, sym_rotations)
        mse = stages.coordinate_mse(out.coords, tgt).mean()
        scales = covariance_factors(out.scale_raw, out.quat, model.cfg.sigma_eps).scales
        nll = anisotropic_kl_loss(out.coords.detach(), tgt, scales, out.quat, prior).mean()
        return {"loss": mse + nll, "coord_mse": mse,
                "trace": (scales**2).sum(-1).mean().detach()}  # fmt: skip

    return loss


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="a `pipspose data synth` folder")
    ap.add_argument("--out", type=Path, required=True, help="study folder")
    ap.add_argument("--preset", default="tiny", choices=sorted(RUN_PRESETS))
    ap.add_argument("--steps", type=int, default=None, help="teacher steps (default: preset)")
    ap.add_argument("--group", default=None, help="conv group T|O|I (default: preset)")
    ap.add_argument("--no-augment", action="store_true", help="no rotation augmentation")
    ap.add_argument("--loss", choices=("adv2", "mse_detached"), default="adv2")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = run_preset(args.preset, data=str(args.data.resolve()))
    steps = args.steps or cfg.teacher.max_steps
    cfg = cfg.replace(
        rotation_augment=cfg.rotation_augment and not args.no_augment,
        teacher=dataclasses.replace(cfg.teacher, max_steps=steps, ckpt_every=max(100, steps // 4)),
    )
    if args.group:
        cfg = cfg.replace(field=cfg.field.replace(group=args.group))
    if args.loss == "mse_detached":
        stages.field_loss = _mse_detached_loss(stages.field_loss)  # looked up at call time
    name = f"{args.preset}_{cfg.field.group}_{steps}_{'aug' if cfg.rotation_augment else 'noaug'}"
    name += "" if args.loss == "adv2" else f"_{args.loss}"
    run = args.out / name
    t0 = time.time()
    run_training(cfg, "teacher", run, "cpu", progress=False)
    train_s = time.time() - t0
    summary = evaluate_synth(run, args.data, student="teacher")
    row = {
        "name": name, "group": cfg.field.group, "steps": steps,
        "augment": cfg.rotation_augment, "loss": args.loss, "train_s": round(train_s, 1),
        **{k: summary.get(k) for k in KEYS},
        "per_split_rot_median": {
            s: v.get("rot_err_median_deg") for s, v in summary["per_split"].items()
        },
    }  # fmt: skip
    print(json.dumps(row), flush=True)
    with open(args.out / "rows.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
