"""Tiny synthetic datasets and run folders that tests build in a few seconds.

* :func:`mini_preset`: a :class:`~pipspose.configs.synth_presets.SynthPreset` of one
  shape instance per pool, a few small frames per split (:data:`MINI_EVAL`: mugs,
  2 frames per split, 64x48).
* :func:`make_mini_data`: render a preset in the NOCS layout (one worker, no figure).
* :func:`make_random_run`: ``RUN/<category>/{student,sampler}/checkpoint.pt`` of
  random-weight tiny networks in the trainer's checkpoint format, no training (what the
  ``--run`` command tests, eval, calibrate and predict, read).
* :func:`make_trained_run`: ``pipspose train <what> --preset tiny --max-steps 2`` on a
  rendered mini preset, with fewer queries where a test asks; every file a real run
  leaves is there, the numbers are meaningless.

The heavy modules (renderer, networks, trainer) are imported inside the builders, so
``import pipspose.testing`` stays as light as its equivariance helpers.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from pipspose.configs.synth_presets import SynthPreset, _frames

__all__ = [
    "MINI_EVAL",
    "N_POINTS",
    "MiniRun",
    "make_mini_data",
    "make_random_run",
    "make_trained_run",
    "mini_preset",
]

#: Observed points per object (``N``) that :func:`make_random_run` records in the
#: student's data config; tests sample the mini data at this size.
N_POINTS = 200


def mini_preset(
    name: str,
    categories: tuple[str, ...] = ("mug",),
    train: int = 2,
    test: int = 2,
    width: int = 64,
    height: int = 48,
    instances: int = 1,
    chamfer_points: int = 200,
) -> SynthPreset:
    """``train`` frames in the training split and ``test`` in each test split of
    ``width`` x ``height`` pixels, ``instances`` shape instances per category in the
    training pool (one in the test pools), ``chamfer_points`` Chamfer points per mesh.

    >>> p = mini_preset("mini_report", ("laptop",), train=4, test=2, width=96, height=72)
    >>> dict(p.frames)["train"], dict(p.frames)["test_noise"], p.instances
    (4, 2, 1)
    """
    return SynthPreset(
        name,
        categories,
        _frames(train, test),
        width=width,
        height=height,
        instances=instances,
        test_instances=1,
        chamfer_points=chamfer_points,
    )


#: The ``--run`` command tests' dataset: mugs, 2 frames per split, 64x48.
MINI_EVAL = mini_preset("mini_eval")


def make_mini_data(folder: Path, preset: SynthPreset = MINI_EVAL, seed: int = 3) -> Path:
    """Render ``preset`` (NOCS layout, ``seed``, one worker, no figure) into ``folder``;
    returns ``folder``."""
    from pipspose.data.synthetic.generate import generate_dataset

    generate_dataset(folder, preset, "nocs", seed=seed, workers=1, progress=False, figure=False)
    return folder


def make_random_run(
    run: Path,
    seed: int = 0,
    diagonal: float = 1.0,
    sampler_h: int | None = None,
    category: str = "mug",
) -> Path:
    """``RUN/<category>/{student,sampler}/checkpoint.pt`` with random weights (tiny
    presets, ``torch.manual_seed(seed)``, step 2): ``diagonal`` is the category's mean
    diagonal in metres, ``sampler_h`` overrides the sampler's voxels per side. Calling
    it again on the same folder overwrites both checkpoints (a retrained run)."""
    import torch

    from pipspose.configs import field_preset
    from pipspose.models.field import ImplicitField
    from pipspose.models.sampler import PipsNet, sampler_preset
    from pipspose.training.checkpoint import save_checkpoint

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


class MiniRun(NamedTuple):
    """Folders of :func:`make_trained_run` (unpacks as ``run, data = ...``)."""

    run: Path
    data: Path


def make_trained_run(
    root: Path,
    preset: SynthPreset,
    what: str = "all",
    *,
    seed: int = 0,
    max_steps: int = 2,
    teacher_queries: int | None = None,
    student_queries: int | None = None,
    pgt_queries: int | None = None,
    threads: int | None = 1,
) -> MiniRun:
    """Render ``preset`` into ``ROOT/data`` (:func:`make_mini_data` with ``seed``) and
    train the stages ``what`` (teacher | sampler | student | all) of the tiny run preset
    on its categories for ``max_steps`` steps on the CPU into ``ROOT/run``.

    ``teacher_queries``, ``student_queries`` and ``pgt_queries`` (the sampler's
    pseudo-ground-truth queries) replace the preset's where given; ``threads`` is torch's
    intra-op thread count while training (:func:`~pipspose.testing.torch_threads`),
    ``None`` leaves it as it is.
    """
    import contextlib

    from pipspose.runs.train import resolve_config, run_training
    from pipspose.testing.threads import torch_threads

    data, run = make_mini_data(root / "data", preset, seed), root / "run"
    cfg = resolve_config("tiny", data, list(preset.categories), max_steps)
    changes: dict[str, object] = {}
    if pgt_queries is not None:
        changes["sampler"] = cfg.sampler.replace(pgt_queries=pgt_queries)
    if teacher_queries is not None:
        changes["teacher_queries"] = teacher_queries
    if student_queries is not None:
        changes["student_queries"] = student_queries
    if changes:
        cfg = cfg.replace(**changes)
    with torch_threads(threads) if threads is not None else contextlib.nullcontext():
        run_training(cfg, what, run, "cpu", False)
    return MiniRun(run, data)
