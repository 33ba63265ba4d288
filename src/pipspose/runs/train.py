"""The training pipeline behind ``pipspose train teacher|sampler|student|all``: the three
PIPS training stages, per category, into one run folder.

Run folder (``RUN``)::

    run_config.json           the resolved RunConfig (written atomically)
    train_summary.json        wall time, steps and last losses of every stage run
    <category>/teacher/       checkpoint.pt, log.csv, tb/
    <category>/pseudo_gt.pt   the teacher's pseudo ground truth
    <category>/sampler/       PIPS-C + PIPS-S (sampler_no_c/ for the ablation)
    <category>/student/       the student field; baselines in field_<variant>/

Every stage resumes: a finished stage is skipped (its checkpoint is at its last step),
an interrupted one continues from its checkpoint, so rerunning the same command after
a crash or ``kill -9`` gives the result of an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import logging
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from pipspose.configs.run_presets import RUN_PRESETS, TRAIN_WHAT, RunConfig, run_preset
from pipspose.errors import DataFormatError, InputError, PipsposeError
from pipspose.runs.run_folder import check_run_config
from pipspose.runs.train_inputs import build_pips_cache, scaled_field, validation_sets
from pipspose.runs.train_summary import append_summary, training_env
from pipspose.training.checkpoint import load_checkpoint
from pipspose.training.data import TrainingSet, load_training_set
from pipspose.training.distributed import (
    DistInfo,
    barrier,
    init_distributed,
    share_outcome,
    shutdown,
)
from pipspose.training.pseudo_gt import compute_pseudo_gt, load_pseudo_gt, save_pseudo_gt
from pipspose.training.sampler_stage import SamplerStage
from pipspose.training.stages import (
    PIPS_STRATEGIES,
    PipsQueryCache,
    StudentStage,
    TeacherStage,
    load_field,
    sampler_folder,
)
from pipspose.training.trainer import TrainerConfig, train
from pipspose.utils.atomic import atomic_write_bytes, atomic_write_json

__all__ = [
    "run_training",
    "resolve_config",
    "student_stage_name",
    "build_pips_cache",
]

log = logging.getLogger(__name__)


def resolve_config(
    preset: str,
    data: Path,
    categories: list[str] | None = None,
    max_steps: int | None = None,
) -> RunConfig:
    """The run's config: the preset with the data folder, the categories and the
    step cap applied."""
    cfg = run_preset(preset, data=str(Path(data).resolve()))
    if categories:
        cfg = cfg.replace(categories=tuple(categories))
    if max_steps is not None:
        cfg = cfg.with_max_steps(max_steps)
    return cfg


def student_stage_name(cfg: RunConfig) -> str:
    """``student`` for the preset's student, else ``field_<strategy>[_<unc>][_<bb>]``.

    >>> from pipspose.configs.run_presets import run_preset
    >>> student_stage_name(run_preset("tiny")), student_stage_name(
    ...     run_preset("tiny", student_strategy="dense"))
    ('student', 'field_dense')
    >>> student_stage_name(run_preset("cpu", student_strategy="dense", student_backbone="gcn3d"))
    'field_dense_gcn3d'

    """
    base = RUN_PRESETS[cfg.preset] if cfg.preset in RUN_PRESETS else RunConfig()
    same = (
        cfg.student_strategy,
        cfg.student_uncertainty,
        cfg.student_backbone,
        cfg.noise,
        cfg.pips_dropout,
    ) == (
        base.student_strategy,
        base.student_uncertainty,
        base.student_backbone,
        base.noise,
        base.pips_dropout,
    )
    if same:
        return "student"
    name = f"field_{cfg.student_strategy}"
    if cfg.student_uncertainty != "anisotropic":
        name += f"_{cfg.student_uncertainty}"
    if cfg.student_backbone != base.student_backbone:  # so3 in the older presets
        name += f"_{cfg.student_backbone}"
    if cfg.noise != base.noise:
        name += f"_noise{cfg.noise:g}"
    if cfg.pips_dropout != base.pips_dropout:
        name += f"_drop{cfg.pips_dropout:g}"
    return name


def _finished(ckpt: Path, max_steps: int) -> int | None:
    """The step of a checkpoint if it reached ``max_steps``, else None."""

    if not ckpt.is_file():
        return None
    step = load_checkpoint(ckpt).step
    return step if step >= max_steps else None


def _saved_step(ckpt: Path) -> int | None:
    """The step of the checkpoint at ``ckpt``, or None when there is none (readable)."""

    try:
        return load_checkpoint(ckpt).step if ckpt.is_file() else None
    except (PipsposeError, OSError):
        return None


def command_line(what: str, cfg: RunConfig, out: Path, category: str | None = None) -> str:
    """The ``pipspose train`` command that runs ``what`` of ``cfg`` into ``out`` (used in
    error messages, so the user can copy it).

    >>> from pipspose.configs.run_presets import run_preset
    >>> command_line("teacher", run_preset("tiny", data="/d").with_max_steps(2), Path("R"), "mug")
    'pipspose train teacher --preset tiny --data /d --out R --category mug --max-steps 2'
    """
    parts = ["pipspose", "train", what, "--preset", cfg.preset, "--data", cfg.data, "--out"]
    parts.append(str(out))
    if category is not None:
        parts += ["--category", category]
    base = RUN_PRESETS.get(cfg.preset)
    if base is not None and cfg.teacher.max_steps != base.teacher.max_steps:
        parts += ["--max-steps", str(cfg.teacher.max_steps)]
    return " ".join(parts)


def _need_teacher(cat_dir: Path, cfg: RunConfig, out: Path) -> int:
    ckpt = cat_dir / "teacher" / "checkpoint.pt"
    make = command_line("teacher", cfg, out, cat_dir.name)
    if not ckpt.is_file():
        raise DataFormatError(
            ckpt,
            f"teacher checkpoint not found; run `pipspose train teacher` with the same options "
            f"(`{make}`) first",
        )
    step = _finished(ckpt, cfg.teacher.max_steps)
    if step is None:
        raise DataFormatError(
            ckpt,
            f"teacher is not finished (fewer than {cfg.teacher.max_steps} steps); rerun "
            f"`{make}` to complete it",
        )
    return step


def _finished_stage(folder: Path, stage: Any, max_steps: int) -> Any:
    """The checkpoint of a stage that already reached ``max_steps`` with this stage's
    config (None when it has to run). A checkpoint of another config or a corrupt one
    raises :class:`DataFormatError` naming it, exactly as a resume would."""

    path = folder / stage.name / "checkpoint.pt"
    if not path.is_file():
        return None
    # The trainer records {"stage": ..., "trainer": ...}; the trainer part (steps,
    # logging) may change between calls, the stage part may not.
    ck = load_checkpoint(
        path, expected_config={"stage": stage.config_dict()}, ignore_keys=("trainer",)
    )
    return ck if ck.step >= max_steps else None


def _train_category(
    cfg: RunConfig,
    what: str,
    out: Path,
    category: str,
    info: DistInfo,
    progress: bool,
    record: Callable[[dict[str, Any]], None],
) -> None:
    """Train ``what`` for one category; every row (load, each stage, pseudo GT, PIPS
    cache) goes to ``record`` as soon as that step is done."""

    device = info.device
    progress = progress and info.is_main
    cat_dir = out / category
    t0 = time.perf_counter()
    data = load_training_set(
        cfg.data,
        cfg.train_split,
        category,
        cfg.n_points,
        torch.Generator().manual_seed(cfg.seed),
        fmt=cfg.fmt,
        sym_steps=cfg.sym_steps,
        progress=progress,
        rgb=cfg.rgb,
        pool_points=cfg.pool_points,
    )
    val = validation_sets(cfg, category, data)
    record(
        {
            "category": category,
            "stage": "load",
            "wall_s": time.perf_counter() - t0,
            "objects": len(data),
        }
    )

    def run(stage: Any, tcfg: TrainerConfig) -> None:
        done = _finished_stage(cat_dir, stage, tcfg.max_steps)
        if done is not None:  # skip it: no new log rows, event files or checkpoint
            record(
                {
                    "category": category,
                    "stage": stage.name,
                    "steps": done.step,
                    "resumed_from": done.step,
                    "skipped": True,
                    "wall_s": 0.0,
                    "steps_per_s": 0.0,
                    "last_losses": dict(done.extra.get("losses", {})),
                }
            )
            return
        tcfg = dataclasses.replace(tcfg, seed=cfg.seed, progress=progress)
        t_stage = time.perf_counter()
        try:
            res = train(stage, tcfg, cat_dir, info)
        except KeyboardInterrupt:
            # An interrupt keeps its wall time and the step it saved, so the run's
            # totals (train_summary.stage_totals) cover the whole run; a refused or
            # diverged call (PipsposeError) leaves the record as it found it.
            ckpt = cat_dir / stage.name / "checkpoint.pt"
            saved = _saved_step(ckpt)
            record(
                {
                    "category": category,
                    "stage": stage.name,
                    "steps": saved,
                    "interrupted": True,
                    "wall_s": time.perf_counter() - t_stage,
                }
            )
            raise
        record(
            {
                "category": category,
                "stage": stage.name,
                "steps": res.steps,
                "resumed_from": res.resumed_from,
                "wall_s": res.wall_s,
                "steps_per_s": (res.steps - res.resumed_from) / max(res.wall_s, 1e-9),
                "last_losses": res.last_losses,
            }
        )

    if what in ("teacher", "all"):
        run(
            TeacherStage(
                data,
                scaled_field(cfg.field, cfg, data),
                batch_size=cfg.batch_size,
                num_queries=cfg.teacher_queries,
                prior_std=cfg.prior_std,
                rotation_augment=cfg.rotation_augment,
                device=device,
                rgb=cfg.rgb,
                augment=cfg.augment(),
                query_mix=cfg.query_mix,
                dense_near_sigma=cfg.dense_near_sigma,
                coord_weight=cfg.coord_weight,
                val_data=val,
                sym_steps=cfg.sym_steps,
            ),
            cfg.teacher,
        )
    sampler_cfgs = [("sampler", cfg.sampler)]
    if cfg.student_strategy == "pips_s_no_c":
        sampler_cfgs.append((sampler_folder("pips_s_no_c"), cfg.sampler.replace(use_pips_c=False)))
    if what in ("sampler", "all"):
        pgt, row = _pseudo_gt(cfg, out, cat_dir, data, info, progress)
        record(row)
        for name, scfg in sampler_cfgs:
            stage = SamplerStage(
                scfg,
                data,
                pgt,
                batch_size=cfg.sampler_batch,
                warmup_steps=cfg.sampler_warmup,
                name=name,
            )
            run(stage, cfg.sampler_train)
    if what in ("student", "all"):
        strategy = cfg.student_strategy
        S = len(data)
        # A stand-in PIPS cache until we know the stage has to run (building the real
        # one runs the sampler on every object; its config does not enter the stage's).
        stand_in = PipsQueryCache(
            torch.zeros(S, 1, 3),
            torch.ones(S, dtype=torch.int64),
            torch.zeros(S, dtype=torch.int64),
        )
        sstage = StudentStage(
            data,
            scaled_field(cfg.student_field(), cfg, data),
            strategy=strategy,
            name=student_stage_name(cfg),
            batch_size=cfg.batch_size,
            num_queries=cfg.student_queries,
            prior_std=cfg.prior_std,
            noise=cfg.noise,
            near_surface_sigma=cfg.near_surface_sigma,
            rotation_augment=cfg.rotation_augment or cfg.student_backbone == "gcn3d",
            pips_dropout=cfg.pips_dropout,
            pips=stand_in if strategy in PIPS_STRATEGIES else None,
            device=device,
            rgb=cfg.rgb,
            augment=cfg.augment(),
            coord_weight=cfg.coord_weight,
            val_data=val,
            sym_steps=cfg.sym_steps,
        )
        if strategy in PIPS_STRATEGIES and (
            _finished_stage(cat_dir, sstage, cfg.student.max_steps) is None
        ):
            sck = cat_dir / sampler_folder(strategy) / "checkpoint.pt"
            if _finished(sck, cfg.sampler_train.max_steps) is None:
                make = command_line("sampler", cfg, out, category)
                pgt_path = cat_dir / "pseudo_gt.pt"
                if not pgt_path.is_file():
                    raise DataFormatError(
                        pgt_path,
                        f"pseudo ground truth not found, and strategy {strategy!r} needs the "
                        f"sampler trained on it: run `{make}` (it makes both) first",
                    )
                raise DataFormatError(
                    sck,
                    f"sampler checkpoint is missing or not finished (fewer than "
                    f"{cfg.sampler_train.max_steps} steps); strategy {strategy!r} needs it: "
                    f"run `{make}` first",
                )
            t2 = time.perf_counter()
            sstage.pips = build_pips_cache(sck, data, strategy)
            record(
                {
                    "category": category,
                    "stage": f"pips_cache_{strategy}",
                    "wall_s": time.perf_counter() - t2,
                    "points_per_object": float(sstage.pips.count.float().mean()),
                    "fallbacks": int((sstage.pips.source > 0).sum()),
                }
            )
        run(sstage, cfg.student)


def _pseudo_gt(
    cfg: RunConfig,
    out: Path,
    cat_dir: Path,
    data: TrainingSet,
    info: DistInfo,
    progress: bool,
) -> tuple[Any, dict[str, Any]]:
    """The category's pseudo ground truth: read from ``pseudo_gt.pt`` when it is there
    (checked against the run's ``h``, ``omega``, the training objects and, when the
    teacher is there, its step), else made with the finished teacher and saved (with
    several processes rank 0 makes it, the others wait and read it).

    Without a teacher an existing artifact is used as it is (it can be shipped as a
    dataset artifact); without both, the error names the artifact and the commands
    that make it."""

    pgt_path = cat_dir / "pseudo_gt.pt"
    teacher_ckpt = cat_dir / "teacher" / "checkpoint.pt"
    t1 = time.perf_counter()
    expected: dict[str, Any] = {
        "h": cfg.h,
        "omega": cfg.omega,
        "omega_mode": cfg.sampler.omega_mode,
        "sources": list(data.sources),
    }
    if not teacher_ckpt.is_file() and not pgt_path.is_file():
        raise DataFormatError(
            pgt_path,
            "pseudo ground truth not found, and there is no trained teacher "
            f"({teacher_ckpt}) to make it from; run `pipspose train teacher` with the same "
            f"options (`{command_line('teacher', cfg, out, cat_dir.name)}`), then this command "
            "again (or `pipspose train all`)",
        )
    if teacher_ckpt.is_file():
        expected["teacher_step"] = _need_teacher(cat_dir, cfg, out)
    if not pgt_path.is_file() and not info.is_main:
        # rank 0 makes it (below), then shares whether that worked
        failed = share_outcome(info)
        if failed is not None:
            raise DataFormatError(pgt_path, f"rank 0 failed making the pseudo GT: {failed}")
    reused = pgt_path.is_file()
    if reused:
        pgt = load_pseudo_gt(pgt_path, expected=expected)
    else:
        try:
            teacher = load_field(teacher_ckpt, map_location=info.device)
            pgt = compute_pseudo_gt(
                teacher,
                data,
                cfg.sampler,
                torch.Generator().manual_seed(cfg.seed + 1),
                teacher_step=expected["teacher_step"],
                progress=progress,
            )
            save_pseudo_gt(pgt_path, pgt)
        except BaseException as err:
            share_outcome(info, f"{type(err).__name__}: {err}")
            raise
        share_outcome(info)
    row = {
        "category": cat_dir.name,
        "stage": "pseudo_gt",
        "skipped": reused,  # read from pseudo_gt.pt, as a finished stage is skipped
        "wall_s": time.perf_counter() - t1,
        "query_positive_fraction": pgt.meta.get("query_positive_fraction"),
        "voxel_positive_fraction": pgt.meta.get("voxel_positive_fraction"),
    }
    return pgt, row


def run_training(
    cfg: RunConfig,
    what: str,
    out: Path | str,
    device: str = "cpu",
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run the stages ``what`` (teacher | sampler | student | all) for every category
    of ``cfg`` into ``out``; returns one summary row per stage run (also appended to
    ``out/train_summary.json``)."""
    if what not in TRAIN_WHAT:
        raise InputError(f"what must be one of {list(TRAIN_WHAT)}, got {what!r}")
    data = Path(cfg.data)
    if not data.is_dir():
        raise DataFormatError(data, "dataset folder not found (make one: pipspose data synth)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    joins = torch.distributed.is_available() and not torch.distributed.is_initialized()
    info = init_distributed(device)
    check_run_config(out, cfg)
    rc_path = out / "run_config.json"
    previous = rc_path.read_bytes() if rc_path.is_file() else None
    had_artifacts = any(p.is_dir() for p in out.iterdir())
    barrier(info)  # every rank has checked the folder before rank 0 claims it
    if info.is_main:
        atomic_write_json(rc_path, cfg.to_dict())
    rows: list[dict[str, Any]] = []
    env = training_env(info.world_size, info.device)
    entry = {"what": what, "call": uuid.uuid4().hex, "env": env, "rows": rows}

    def record(row: dict[str, Any]) -> None:
        # The summary is rewritten after every stage, so an interrupted call keeps the
        # records of the stages it finished; a call that fails before any stage did work
        # (only "load" rows and skipped stages) leaves the file as it was.
        rows.append(row)
        if info.is_main and row["stage"] != "load" and not row.get("skipped"):
            append_summary(out / "train_summary.json", entry)

    try:
        for category in cfg.categories:
            _train_category(cfg, what, out, category, info, progress, record)
    except PipsposeError:
        # A refused or diverged call leaves the folder's record as it found it, so that
        # the command that made the folder still runs; a new folder keeps this call's
        # record (it claims the folder for this config).
        if info.is_main:
            if previous is not None:
                atomic_write_bytes(rc_path, previous)
            elif had_artifacts:
                rc_path.unlink(missing_ok=True)
        raise
    if info.is_main:
        append_summary(out / "train_summary.json", entry)
    if joins:  # leave a process group only if this call joined it
        shutdown(info)
    return rows
