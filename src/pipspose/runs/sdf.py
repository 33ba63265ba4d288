"""The cross-task pipeline: signed-distance fields trained on a run's data with the
dense or the PIPS-C query strategy (paper Sec. "Cross-task generality"; the
``crosstask`` experiment compares them)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from pipspose.configs.run_presets import RunConfig
from pipspose.runs.train_inputs import build_pips_cache
from pipspose.training.data import load_training_set
from pipspose.training.distributed import DistInfo
from pipspose.training.sdf_stage import SdfStage, meshes_for
from pipspose.training.trainer import train
from pipspose.utils.atomic import atomic_write_json

__all__ = ["train_sdf_fields"]


def train_sdf_fields(
    cfg: RunConfig,
    run_dir: Path,
    cat: str,
    strategies: Sequence[str],
    device: str = "cpu",
    progress: bool = False,
    curve_points: int = 10,
) -> dict[str, Any]:
    """Train one SDF field per query strategy for category ``cat`` of the run
    ``run_dir`` (resuming; ``pips_c`` reads the run's sampler), logging the SDF error
    about ``curve_points`` times per run: ``{strategy: {"folder", "wall_s" (summed over
    resumed calls, RUN/<cat>/sdf_<strategy>/wall.json), "queries", "diagonal"}}``."""
    dev = torch.device(device)
    tset = load_training_set(cfg.data, cfg.train_split, cat, cfg.n_points,
                             torch.Generator().manual_seed(cfg.seed), fmt="nocs",
                             sym_steps=cfg.sym_steps)  # fmt: skip
    meshes = meshes_for(tset, cfg.data)
    pips = build_pips_cache(run_dir / cat / "sampler" / "checkpoint.pt", tset, "pips_c")
    out = {}
    steps = cfg.student.max_steps
    every = max(1, steps // curve_points)
    for strategy in strategies:
        stage = SdfStage(
            data=tset, field_cfg=cfg.field.replace(sdf=True, uncertainty="none"),
            strategy=strategy, name=f"sdf_{strategy}", batch_size=cfg.batch_size,
            num_queries=cfg.student_queries, noise=cfg.noise,
            pips=pips if strategy == "pips_c" else None, meshes=meshes,
            eval_every=every, final_step=steps, device=dev,
        )  # fmt: skip
        # log (and evaluate) about 10 times per run, and at the end: the training curve
        tcfg = dataclasses.replace(cfg.student, seed=cfg.seed, progress=progress,
                                   log_every=every)  # fmt: skip
        res = train(stage, tcfg, run_dir / cat, DistInfo(device=dev))
        wall_path = run_dir / cat / stage.name / "wall.json"
        old = json.loads(wall_path.read_text())["wall_s"] if wall_path.is_file() else 0.0
        if res.steps > res.resumed_from:
            atomic_write_json(wall_path, {"wall_s": old + res.wall_s})
        out[strategy] = {
            "folder": run_dir / cat / stage.name,
            "wall_s": old + (res.wall_s if res.steps > res.resumed_from else 0.0),
            "queries": float(pips.count.float().mean())
            if strategy == "pips_c"
            else float(cfg.student_queries),
            "diagonal": float(tset.diagonal),
        }
    return out
