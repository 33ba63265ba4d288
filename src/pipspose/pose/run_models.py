"""The trained networks of one category folder of a run: the field a command
estimates with and the sampler its student was trained on (:func:`load_run_models`),
and where that sampler lives (:func:`sampler_path`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from pipspose.errors import DataFormatError

__all__ = ["load_run_models", "sampler_path"]


def sampler_path(folder: str | Path, stage: dict[str, Any]) -> Path:
    """The checkpoint of the sampler a student was trained on, from its stage record:
    ``<folder>/sampler_no_c/checkpoint.pt`` for the ``pips_s_no_c`` strategy (the
    ablation's PIPS-S without PIPS-C, which gates every voxel at test time too), else
    ``<folder>/sampler/checkpoint.pt``."""
    from pipspose.training.stages import sampler_folder

    return Path(folder) / sampler_folder(str(stage.get("strategy", ""))) / "checkpoint.pt"


def load_run_models(
    folder: str | Path, device: torch.device, student: str = "student"
) -> tuple[nn.Module, nn.Module | None, dict[str, Any]]:
    """The student field, the sampler and the student's stage record of one category
    folder of a run (``<folder>/<student>/checkpoint.pt``, and the sampler the student was
    trained on, :func:`sampler_path`: ``<folder>/sampler/checkpoint.pt``, or
    ``sampler_no_c/`` for the w/o-PIPS-C ablation's student).
    ``student`` names a baseline field folder (``field_dense`` ...) or ``teacher``
    instead of the student; the returned record is the stage config (``data``,
    ``strategy``...). A missing sampler is returned as ``None`` (fields that query the
    cube or the observed points do not use it; :meth:`PoseEstimator.from_run` says when
    one is needed).

    Raises:
        DataFormatError: the field's checkpoint is missing (naming the command that makes
            it), or a checkpoint is corrupt or of the wrong kind.
    """
    from pipspose.training.checkpoint import load_checkpoint
    from pipspose.training.sampler_stage import load_sampler
    from pipspose.training.stages import load_field

    folder = Path(folder)
    paths = {"student": folder / student / "checkpoint.pt"}
    if not paths["student"].is_file():
        raise DataFormatError(
            paths["student"], "missing student checkpoint; make it with `pipspose train student`"
        )
    field = load_field(paths["student"], map_location=device)
    stage = load_checkpoint(paths["student"], map_location="cpu").config["stage"]
    data = stage.get("data")
    if not isinstance(data, dict) or "num_points" not in data:
        raise DataFormatError(paths["student"], "config.stage.data.num_points is missing")
    paths["sampler"] = sampler_path(folder, stage)
    if not paths["sampler"].is_file():
        return field, None, stage
    sampler = load_sampler(paths["sampler"], map_location=device)
    return field, sampler.to(device).eval(), stage
