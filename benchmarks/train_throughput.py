"""Training throughput of each PIPS stage (teacher, pseudo ground truth, sampler, PIPS
cache, student): steps/s and objects/s at the run presets' batch and query sizes.

    python3 -m pipspose data synth --preset tiny --format nocs --out /tmp/bench/data
    python3 benchmarks/train_throughput.py --data /tmp/bench/data --presets tiny,small,medium --json

The stages are the ones ``pipspose train all`` runs (:class:`TeacherStage`,
:func:`compute_pseudo_gt`, :class:`SamplerStage`, :func:`build_pips_cache`,
:class:`StudentStage`), driven by the generic :func:`pipspose.training.trainer.train`
for ``--warmup + --steps`` steps each, on the first ``--objects`` training objects of
one category, checkpointing only at the end. Each step is timed between consecutive
trainer callbacks (``log_every = 1``: data, forward, backward, optimiser step, CSV
row); the ``--warmup`` first steps are dropped. The weights are whatever those few
steps give, so the sampler keeps ~all voxels (the student then trains on the P_C
fallback): the sampler and student costs per step do not depend on that beyond the
number of PIPS points, which is printed.

One JSON object per line and (preset, stage)::

    {"preset", "stage", "batch", "queries", "steps", "step_median_s", "steps_per_s",
     "objects_per_s", "cpu_s_per_step", "cpu_steps_per_s", "cpu_objects_per_s",
     "device", "threads", "load_avg_1min"}

``steps_per_s`` is ``1 / step_median_s`` (wall clock); ``cpu_s_per_step`` the mean
process CPU time per measured step (all threads) and ``cpu_*_per_s`` its inverse: with
one thread, the throughput of one uncontended core, the figure that survives a shared
box. ``--device cuda`` runs the stages on the GPU, each step timed after a
``torch.cuda.synchronize``. The one-off stages (``pseudo_gt``, ``pips_cache``) report ``wall_s``, ``cpu_s``
and ``objects_per_s`` instead.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from pipspose.configs.run_presets import RunConfig, run_preset
from pipspose.runs.train import build_pips_cache
from pipspose.training.data import TrainingSet, load_training_set
from pipspose.training.distributed import DistInfo
from pipspose.training.pseudo_gt import compute_pseudo_gt
from pipspose.training.sampler_stage import SamplerStage
from pipspose.training.stages import StudentStage, TeacherStage
from pipspose.training.trainer import TrainerConfig, train
from pipspose.utils.device import device_arg

CPU = torch.device("cpu")


class _Clock:
    """Wall and CPU time at every trainer callback (after the device's queued work)."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.marks: list[tuple[float, float]] = []

    def __call__(self, step: int, values: dict[str, float]) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        self.marks.append((time.perf_counter(), time.process_time()))


def _train_timed(
    stage: Any,
    out: Path,
    warmup: int,
    steps: int,
    batch: int,
    queries: int,
    device: torch.device = CPU,
) -> tuple[dict[str, Any], Any]:
    clock = _Clock(device)
    tcfg = TrainerConfig(
        max_steps=warmup + steps,
        log_every=1,
        ckpt_every=10**9,  # only the final checkpoint, after the last timed step
        progress=False,
        tensorboard=False,
    )
    res = train(stage, tcfg, out, DistInfo(device=device), on_step=clock)
    # marks[i] is the end of step i + 1, so the timed steps run from marks[warmup - 1].
    marks = clock.marks[warmup - 1 :]
    walls = [b[0] - a[0] for a, b in zip(marks[:-1], marks[1:])]
    cpus = [b[1] - a[1] for a, b in zip(marks[:-1], marks[1:])]
    med = statistics.median(walls)
    row = {
        "stage": stage.name,
        "batch": batch,
        "queries": queries,
        "steps": len(walls),
        "step_median_s": med,
        "steps_per_s": 1.0 / med,
        "objects_per_s": batch / med,
        "cpu_s_per_step": statistics.fmean(cpus),
        "cpu_steps_per_s": 1.0 / statistics.fmean(cpus),
        "cpu_objects_per_s": batch / statistics.fmean(cpus),
    }
    return row, res


def _timed(fn: Any) -> tuple[Any, float, float]:
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def preset_rows(
    cfg: RunConfig,
    data: TrainingSet,
    out: Path,
    warmup: int,
    steps: int,
    student_queries: list[int] | None = None,
    device: torch.device = CPU,
) -> list[dict[str, Any]]:
    """Time every stage of ``cfg`` on ``data`` (training artefacts go to ``out``) on
    ``device``; the student once per entry of ``student_queries`` (default: the preset's)."""
    rows = []
    # As `pipspose train all` does (the field `rotation_augment` is newer than some runs).
    augment = bool(getattr(cfg, "rotation_augment", False))
    teacher = TeacherStage(
        data,
        cfg.field,
        batch_size=cfg.batch_size,
        num_queries=cfg.teacher_queries,
        prior_std=cfg.prior_std,
        rotation_augment=augment,
        device=device,
    )
    row, res = _train_timed(
        teacher, out, warmup, steps, cfg.batch_size, cfg.teacher_queries, device
    )
    rows.append(row)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    pgt, wall, cpu = _timed(
        lambda: compute_pseudo_gt(res.model.eval(), data, cfg.sampler, gen, teacher_step=res.steps)
    )
    rows.append(
        {
            "stage": "pseudo_gt",
            "objects": len(data),
            "queries": cfg.sampler.pgt_queries,
            "wall_s": wall,
            "cpu_s": cpu,
            "objects_per_s": len(data) / wall,
            "voxel_positive_fraction": pgt.meta.get("voxel_positive_fraction"),
        }
    )
    sampler = SamplerStage(cfg.sampler, data, pgt, batch_size=cfg.sampler_batch, warmup_steps=0)
    row, _ = _train_timed(sampler, out, warmup, steps, cfg.sampler_batch, 0, device)
    rows.append(row)
    strategy = cfg.student_strategy
    pips, wall, cpu = _timed(
        lambda: build_pips_cache(out / "sampler" / "checkpoint.pt", data, strategy)
    )
    rows.append(
        {
            "stage": f"pips_cache_{strategy}",
            "objects": len(data),
            "wall_s": wall,
            "cpu_s": cpu,
            "objects_per_s": len(data) / wall,
            "points_per_object": float(pips.count.float().mean()),
        }
    )
    for q in student_queries or [cfg.student_queries]:
        student = StudentStage(
            data,
            cfg.student_field(),
            strategy=strategy,
            batch_size=cfg.batch_size,
            num_queries=q,
            prior_std=cfg.prior_std,
            noise=cfg.noise,
            rotation_augment=augment or cfg.student_backbone == "gcn3d",
            pips=pips,
            device=device,
        )
        where = out if student_queries is None else out / f"student_q{q}"
        row, _ = _train_timed(student, where, warmup, steps, cfg.batch_size, q, device)
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", required=True, help="a `pipspose data synth --format nocs` folder")
    ap.add_argument("--presets", default="tiny,small", help="comma list of run presets")
    ap.add_argument("--category", default="laptop")
    ap.add_argument("--objects", type=int, default=16, help="training objects used (first S)")
    ap.add_argument("--steps", type=int, default=3, help="timed steps per stage")
    ap.add_argument("--warmup", type=int, default=1, help="untimed first steps per stage")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1: stable timings)")
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    ap.add_argument("--device", default="cpu", type=device_arg,
                    help="cpu | cuda | cuda:N (timed after a sync)")  # fmt: skip
    ap.add_argument("--student-queries", default=None,
                    help="comma list of student query counts to time (default: the preset's)")  # fmt: skip
    args = ap.parse_args(argv)
    if args.steps < 1 or args.warmup < 1 or args.objects < 1:
        ap.error("--steps, --warmup and --objects must be >= 1 (a step is timed from the end "
                 "of the one before it)")  # fmt: skip
    try:
        queries = (
            [int(q) for q in args.student_queries.split(",")] if args.student_queries else None
        )
    except ValueError:
        ap.error(f"--student-queries {args.student_queries!r}: expected a comma list of ints")
    if queries and min(queries) < 1:
        ap.error(f"--student-queries {args.student_queries!r}: every count must be >= 1")
    device = torch.device(args.device)
    if not Path(args.data).is_dir():
        ap.error(f"--data {args.data}: no such folder (make it with `pipspose data synth`)")
    torch.set_num_threads(args.threads)
    logging.getLogger("pipspose").setLevel(logging.ERROR)
    with tempfile.TemporaryDirectory() as tmp:
        scratch = Path(args.out) if args.out else Path(tmp)
        for preset in args.presets.split(","):
            cfg = run_preset(preset, data=str(Path(args.data).resolve()))
            full = load_training_set(
                cfg.data, cfg.train_split, args.category, cfg.n_points,
                torch.Generator().manual_seed(cfg.seed), fmt=cfg.fmt, sym_steps=cfg.sym_steps,
            )  # fmt: skip
            data = full.index(torch.arange(min(args.objects, len(full))))
            out = scratch / preset
            out.mkdir(parents=True, exist_ok=True)
            for row in preset_rows(cfg, data, out, args.warmup, args.steps, queries, device):
                row = {
                    "preset": preset,
                    **row,
                    "device": str(device),
                    "threads": torch.get_num_threads(),
                    "load_avg_1min": round(os.getloadavg()[0], 2),
                }
                if args.json:
                    print(json.dumps(row), flush=True)
                else:
                    print(
                        " ".join(
                            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                            for k, v in row.items()
                        ),
                        flush=True,
                    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
