"""A mini synthetic NOCS dataset (mugs, 2 frames per split) and a run folder of
random-weight networks in the trainer's checkpoint format: what the ``--run`` command
tests (eval, calibrate) work on."""

from __future__ import annotations

from pathlib import Path

import torch

from pipspose.configs import field_preset
from pipspose.data.synthetic import generate as gen
from pipspose.models.field import ImplicitField
from pipspose.models.sampler import PipsNet, sampler_preset
from pipspose.training.checkpoint import save_checkpoint

MINI = gen.SynthPreset(
    "mini_eval",
    ("mug",),
    gen._frames(2, 2),
    width=64,
    height=48,
    instances=1,
    test_instances=1,
    chamfer_points=200,
)
N_POINTS = 200


def make_mini_data(folder: Path) -> Path:
    """Generate :data:`MINI` (NOCS format, seed 3) into ``folder``."""
    gen.generate_dataset(folder, MINI, "nocs", seed=3, workers=1, progress=False, figure=False)
    return folder


def make_random_run(
    run: Path,
    seed: int = 0,
    diagonal: float = 1.0,
    sampler_h: int | None = None,
    category: str = "mug",
) -> Path:
    """``RUN/<category>/{student,sampler}/checkpoint.pt`` with random weights (tiny
    presets): ``diagonal`` is the category's mean diagonal in metres, ``sampler_h``
    overrides the sampler's voxels per side."""
    torch.manual_seed(seed)
    fcfg = field_preset("tiny")
    scfg = sampler_preset("tiny").replace(grid_diagonal=diagonal)
    if sampler_h is not None:
        scfg = scfg.replace(h=sampler_h)
    data = {"category": category, "num_objects": 2, "num_points": N_POINTS, "diagonal": diagonal}
    save_checkpoint(
        run / category / "student" / "checkpoint.pt",
        model=ImplicitField(fcfg).state_dict(),
        step=2,
        config={"stage": {"kind": "field", "field": fcfg.to_dict(), "data": data}},
    )
    save_checkpoint(
        run / category / "sampler" / "checkpoint.pt",
        model=PipsNet(scfg).state_dict(),
        step=2,
        config={"stage": {"sampler": scfg.to_dict()}},
    )
    return run
