"""What the field stages of ``pipspose train`` read besides the training set: the
field config with the run's input normalisation, the validation objects and the
student's cached PIPS points.

:func:`scaled_field` sets ``FieldConfig.input_scale`` from the training set;
:func:`validation_sets` loads every ``test_*`` split of ``RunConfig.val_data``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch

from pipspose.configs.field_presets import FieldConfig
from pipspose.configs.run_presets import RunConfig
from pipspose.errors import DataFormatError
from pipspose.models.sampler import select_points
from pipspose.training.data import TrainingSet, load_training_set
from pipspose.training.sampler_stage import load_sampler
from pipspose.training.stages import PipsQueryCache

log = logging.getLogger("pipspose.runs.train")  # the messages users know

__all__ = ["build_pips_cache", "data_test_splits", "scaled_field", "validation_sets"]


def scaled_field(field: FieldConfig, cfg: RunConfig, data: TrainingSet) -> FieldConfig:
    """``field`` with the run's input normalisation: ``input_scale = diagonal / 2`` of
    the training set (the category mean; instance level: the object's own)."""
    if cfg.input_scale == "rms":
        return field
    diag = data.diagonal if data.diagonal == data.diagonal else float(data.s.mean())
    return field.replace(input_scale=round(diag / 2, 6))


def validation_sets(
    cfg: RunConfig, category: str, data: TrainingSet
) -> dict[str, TrainingSet] | None:
    """The objects of every test split of ``cfg.val_data`` (``None`` without one)."""
    if not cfg.val_data:
        return None
    return {
        split: load_training_set(
            cfg.val_data,
            split,
            category,
            cfg.n_points,
            torch.Generator().manual_seed(cfg.seed + 1),
            fmt=cfg.fmt,
            diagonal=None if data.diagonal != data.diagonal else data.diagonal,
            sym_steps=cfg.sym_steps,
            rgb=cfg.rgb,
        )
        for split in data_test_splits(Path(cfg.val_data), cfg.fmt)
    }


def data_test_splits(root: Path, fmt: str) -> list[str]:
    base = root / "CAMERA" if fmt == "nocs" and (root / "CAMERA").is_dir() else root
    found = sorted(p.name for p in base.iterdir() if p.is_dir() and p.name.startswith("test"))
    if not found:
        raise DataFormatError(root, f"no test_* split folders under {base} to validate on")
    return found


def build_pips_cache(
    sampler_ckpt: Path, data: TrainingSet, strategy: str, batch: int = 8
) -> PipsQueryCache:
    """Run the trained sampler once on every training object and cache its points
    (``pips_c``: P_C; ``pips_s``/``pips_s_no_c``: P_S, falling back to P_C with fewer
    than 3, as at inference)."""

    if not sampler_ckpt.is_file():
        raise DataFormatError(
            sampler_ckpt,
            "sampler checkpoint not found; run `pipspose train sampler` with the same options first",
        )
    net = load_sampler(sampler_ckpt)
    S = len(data)
    chunks: list[torch.Tensor] = []
    sets: list[torch.Tensor] = []
    codes: list[int] = []
    code_of = {"pips_s": 0, "pips_c": 1, "top_c": 2}
    with torch.no_grad():
        for a in range(0, S, batch):
            sl = slice(a, min(a + batch, S))
            out = net(data.points[sl], data.grid_centre[sl], data.grid_side[sl])
            for sel in select_points(out):
                if strategy == "pips_c":
                    pts = sel.p_c if sel.p_c.shape[0] >= 3 else sel.queries
                    code = 0 if sel.p_c.shape[0] >= 3 else 2
                else:
                    pts, code = sel.queries, code_of[sel.source]
                sets.append(pts)
                codes.append(code)
    width = max(p.shape[0] for p in sets)
    padded = torch.zeros(S, width, 3)
    for i, p in enumerate(sets):
        padded[i, : p.shape[0]] = p
    chunks.append(padded)
    count = torch.tensor([p.shape[0] for p in sets], dtype=torch.int64)
    src = torch.tensor(codes, dtype=torch.int64)
    n_fb = int((src > 0).sum())
    if n_fb:
        log.warning(
            "%s: %d of %d objects had fewer than 3 points and fell back (P_S -> P_C -> "
            "the most certain voxels)",
            strategy,
            n_fb,
            S,
        )
    log.info("%s: %.1f points per object on average", strategy, float(count.float().mean()))
    return PipsQueryCache(chunks[0], count, src)
