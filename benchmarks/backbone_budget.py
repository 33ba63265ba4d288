"""Accuracy per CPU budget of the field backbones: one teacher of a backbone trained
with the ``cpu`` recipe (pooled points with occlusion cut-outs and depth noise, 3/4 of
the queries near or inside the object, fixed input scale, cosine schedule) for a fixed
process-CPU budget, validated on the test splits of another dataset seed.

    python3 benchmarks/backbone_budget.py --train D0 --val D1 --out OUT --name vn \
        --backbone vn --channels 16,32,32,64 --k 12 --budget 480
    python3 benchmarks/backbone_budget.py ... --name so3-I --backbone so3 --group I \
        --channels 16,16,32,32,64 --k 10 --support 7 --budget 480

``--budget S`` times two steps first and sets the step count so the run takes about S
CPU-seconds; validation every fifth of the run (``OUT/<name>/teacher/log.csv``, plotted
by ``scripts/plot_curves.py``). Run each with ``OMP_NUM_THREADS=1``. The 3D-GCN is
trained with random rotations (it is not equivariant), as in the ablation.
"""

from __future__ import annotations

import argparse
import time

import torch

from pipspose.configs import field_preset
from pipspose.training.augment import CloudAugment
from pipspose.training.data import load_training_set
from pipspose.training.stages import TeacherStage
from pipspose.training.trainer import TrainerConfig, step_generator, train
from pipspose.training.validation import validation_metrics

SPLITS = ("test_holdout_pose", "test_novel_shape", "test_occlusion")


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(c) for c in text.split(","))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--train", required=True, help="training dataset root (seed 0)")
    ap.add_argument("--val", required=True, help="validation dataset root (another seed)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--name", required=True)
    ap.add_argument("--cat", default="bottle")
    ap.add_argument("--backbone", default="vn", choices=("vn", "so3", "gcn3d"))
    ap.add_argument("--channels", default="16,32,32,64")
    ap.add_argument("--k", type=int, default=12)
    ap.add_argument("--prop", default="64,64")
    ap.add_argument("--head", default="128,128")
    ap.add_argument("--group", default="I")
    ap.add_argument(
        "--global-context", action="store_true", help="vn: the global-concatenation layer"
    )
    ap.add_argument("--support", type=int, default=7)
    ap.add_argument("--n", type=int, default=384, help="observed points N (pool 2N)")
    ap.add_argument("--q", type=int, default=512, help="queries per object and step")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=1000, help="steps without --budget")
    ap.add_argument("--budget", type=float, default=0.0, help="process CPU seconds")
    ap.add_argument("--val-every", type=int, default=200)
    a = ap.parse_args(argv)

    data = load_training_set(
        a.train, "train", a.cat, a.n, torch.Generator().manual_seed(0), pool_points=2 * a.n
    )
    vals = {
        s: load_training_set(
            a.val, s, a.cat, a.n, torch.Generator().manual_seed(1), diagonal=data.diagonal
        )
        for s in SPLITS
    }
    kw = dict(
        backbone=a.backbone,
        channels=_ints(a.channels),
        neighbors=a.k,
        prop_channels=_ints(a.prop),
        head_hidden=_ints(a.head),
        input_scale=data.diagonal / 2,
    )
    if a.global_context:
        kw.update(global_context=True)
    if a.backbone == "so3":
        kw.update(group=a.group, num_support=a.support)
    cfg = field_preset("tiny").replace(**kw)

    class Stage(TeacherStage):
        def validate(self, model: torch.nn.Module) -> dict[str, float]:
            out = {}
            for split, v in vals.items():
                for k, x in validation_metrics(model, v, self.device).items():
                    out[f"{split}/{k}"] = x
            return out

    stage = Stage(
        data=data,
        field_cfg=cfg,
        batch_size=a.batch,
        num_queries=a.q,
        augment=CloudAugment(occlusion_prob=0.6, min_visible=0.08, depth_noise=0.008),
        query_mix=(0.5, 0.25),
        rotation_augment=a.backbone == "gcn3d",
    )
    steps, val_every = a.steps, a.val_every
    if a.budget:
        model = stage.build_model()
        opt = torch.optim.Adam(model.parameters())
        for i in range(3):
            if i == 1:
                t0 = time.process_time()
            b = stage.batch(i, step_generator(0, i), 0, 1)
            stage.loss_dict(model, b, step_generator(0, i, 1))["loss"].backward()
            opt.step()
            opt.zero_grad()
        per = (time.process_time() - t0) / 2
        steps = max(20, int(a.budget / (per * 1.08)))
        val_every = max(10, steps // 5)
        print(f"{a.name}: {per:.3f} CPU-s a step -> {steps} steps", flush=True)
    params = sum(p.numel() for p in stage.build_model().parameters())
    print(f"{a.name}: {params} parameters", flush=True)
    tc = TrainerConfig(
        max_steps=steps,
        lr=1e-3,
        lr_schedule="cosine",
        warmup_steps=min(50, steps // 10),
        log_every=50,
        ckpt_every=10**9,
        ckpt_every_s=300,
        val_every=val_every,
        progress=False,
        tensorboard=False,
    )
    train(stage, tc, f"{a.out}/{a.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
