"""One generic training loop for every stage (teacher, sampler, student, baselines).

A stage supplies ``build_model()``, ``batch(step, generator, rank, world_size)`` and
``loss_dict(model, batch, generator)`` (a dict of scalar tensors whose ``"loss"`` entry
is optimised); the loop supplies everything else: the optimiser, atomic checkpoints
every ``ckpt_every`` steps and at the end, exact resume (the batch of a step is a pure
function of ``(seed, step)``, and RNG states are saved), a CSV and TensorBoard events
of every logged value, a progress bar with loss and speed, a NaN/inf guard that stops
with a clear message and keeps the last good checkpoint, and DDP when launched by
torchrun (each rank takes its share of the step's global batch, so 2 processes give the
gradients of 1 process with the combined batch).
"""

from __future__ import annotations

import copy
import csv
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from tqdm import tqdm

from pipspose.configs.trainer_config import TrainerConfig
from pipspose.errors import InputError, PipsposeError
from pipspose.training.checkpoint import (
    capture_rng_state,
    load_checkpoint,
    restore_rng_state,
    save_checkpoint,
)
from pipspose.training.distributed import (
    DistInfo,
    all_reduce_mean,
    barrier,
    unwrap_model,
    wrap_model,
)

log = logging.getLogger(__name__)


class TrainingDivergedError(PipsposeError):
    """A loss became NaN or infinite; the last good checkpoint is kept."""


class Stage(Protocol):
    """What a training stage supplies to :func:`train`."""

    name: str

    def build_model(self) -> torch.nn.Module: ...

    def batch(self, step: int, generator: torch.Generator, rank: int, world_size: int) -> Any: ...

    def loss_dict(
        self, model: torch.nn.Module, batch: Any, generator: torch.Generator
    ) -> dict[str, torch.Tensor]: ...

    def config_dict(self) -> dict[str, Any]: ...


@dataclass
class TrainResult:
    """What :func:`train` returns."""

    model: torch.nn.Module
    steps: int
    resumed_from: int
    last_losses: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0
    checkpoint: Path | None = None


def step_generator(seed: int, step: int, rank: int = 0, device: str = "cpu") -> torch.Generator:
    """The generator of one step: a pure function of ``(seed, step, rank)``."""
    g = torch.Generator(device=device)
    g.manual_seed((seed * 1_000_003 + step * 7919 + rank * 104_729) % (2**63 - 1))
    return g


class _ScalarLog:
    """CSV (``step,name,value``) and TensorBoard logging; on resume, rows after the
    checkpoint's step are dropped so the log has no duplicates."""

    def __init__(self, folder: Path, resume_step: int, tensorboard: bool) -> None:
        self.path = folder / "log.csv"
        rows: list[list[str]] = []
        if self.path.exists() and resume_step > 0:
            with self.path.open(newline="") as f:
                rows = [r for r in csv.reader(f)][1:]
            rows = [r for r in rows if len(r) == 3 and int(r[0]) <= resume_step]
        with self.path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["step", "name", "value"])
            w.writerows(rows)
        self._file = self.path.open("a", newline="")
        self._csv = csv.writer(self._file)
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(log_dir=str(folder / "tb"), purge_step=resume_step + 1)

    def write(self, step: int, values: dict[str, float]) -> None:
        for k, v in values.items():
            self._csv.writerow([step, k, f"{v:.8g}"])
            if self._tb is not None:
                self._tb.add_scalar(k, v, step)
        self._file.flush()

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def train(
    stage: Stage,
    cfg: TrainerConfig,
    out_dir: str | Path,
    info: DistInfo | None = None,
    on_step: Callable[[int, dict[str, float]], None] | None = None,
) -> TrainResult:
    """Train ``stage`` for ``cfg.max_steps`` steps into ``out_dir/<stage.name>/``,
    resuming from ``checkpoint.pt`` there if it exists (the checkpoint's config must
    match, else a :class:`~pipspose.errors.DataFormatError` names the differing fields).
    """
    info = info or DistInfo()
    folder = Path(out_dir) / stage.name
    folder.mkdir(parents=True, exist_ok=True)
    ckpt_path = folder / "checkpoint.pt"
    full_config = {"stage": stage.config_dict(), "trainer": asdict(cfg)}
    ignore = ("trainer",)  # max_steps / logging may change between runs; the stage may not

    torch.manual_seed(cfg.seed)
    model = stage.build_model().to(info.device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    ema = WeightAverage(model, cfg.ema_decay) if cfg.ema_decay > 0 else None
    start, cpu_before = 0, 0.0
    if ckpt_path.exists():
        ck = load_checkpoint(ckpt_path, expected_config=full_config, ignore_keys=ignore)
        raw = ck.extra.get(RAW_WEIGHTS_KEY)
        model.load_state_dict(raw if raw is not None else ck.model)
        if ema is not None:
            # a checkpoint written without averaging starts the average at its weights
            ema.model.load_state_dict(ck.model)
            ema.updates = int(ck.extra.get("ema_updates", 0))
        if ck.optimizer is not None:
            opt.load_state_dict(ck.optimizer)
            for group in opt.param_groups:  # the config's lr, not the checkpoint's
                group["lr"] = cfg.lr
        if ck.rng is not None:
            restore_rng_state(ck.rng)
        start = ck.step
        cpu_before = float(ck.extra.get("cpu_s", 0.0))
        if info.is_main:
            log.info("%s: resuming from %s at step %d", stage.name, ckpt_path, start)
    ddp_model = wrap_model(model, info)
    logger = _ScalarLog(folder, start, cfg.tensorboard) if info.is_main else None

    def checkpoint(step: int, losses: dict[str, float]) -> None:
        if info.is_main:
            # the stage's process CPU so far, so that a resumed log.csv's cpu_s continues
            extra: dict[str, Any] = {"losses": losses, "cpu_s": cpu_s()}
            weights = unwrap_model(model).state_dict()
            if ema is not None:  # inference loads `model`: the average
                extra[RAW_WEIGHTS_KEY] = weights
                extra["ema_updates"] = ema.updates
                weights = ema.model.state_dict()
            save_checkpoint(
                ckpt_path,
                model=weights,
                optimizer=opt.state_dict(),
                step=step,
                config=full_config,
                rng=capture_rng_state(),
                extra=extra,
            )
        barrier(info)

    def snapshot(step: int) -> None:
        if info.is_main:
            weights = (ema.model if ema is not None else unwrap_model(model)).state_dict()
            save_checkpoint(
                snapshot_path(folder, step),
                model=weights,
                step=step,
                config=full_config,
                extra={"cpu_s": cpu_s()},
            )

    t0 = time.perf_counter()
    cpu0 = time.process_time()

    def cpu_s() -> float:
        return cpu_before + time.process_time() - cpu0

    last_ckpt_t = t0
    validate = getattr(stage, "validate", None)
    last: dict[str, float] = {}
    bar = tqdm(
        total=cfg.max_steps,
        initial=start,
        desc=stage.name,
        disable=not (cfg.progress and info.is_main),
        dynamic_ncols=True,
    )
    try:
        for step in range(start, cfg.max_steps):
            # The global batch of a step is the same on every rank (each takes its share);
            # the noise inside the loss differs per rank.
            batch = stage.batch(step, step_generator(cfg.seed, step), info.rank, info.world_size)
            ddp_model.train()
            losses = stage.loss_dict(
                ddp_model, batch, step_generator(cfg.seed, step, 1 + info.rank)
            )
            loss = losses["loss"]
            vals = {k: float(v.detach()) for k, v in losses.items()}
            bad = {k: v for k, v in vals.items() if not math.isfinite(v)}
            if bad:
                raise TrainingDivergedError(
                    f"stage {stage.name}: loss {', '.join(f'{k}={v}' for k, v in bad.items())} at "
                    f"step {step + 1}; the last good checkpoint ({ckpt_path}, step "
                    f"{_last_ckpt_step(start, step, cfg)}) is kept; lower the learning rate or "
                    "check the data"
                )
            for group in opt.param_groups:
                group["lr"] = cfg.lr_at(step)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            gnorm = torch.nn.utils.clip_grad_norm_(
                model.parameters(), cfg.grad_clip if cfg.grad_clip is not None else math.inf
            )
            if not math.isfinite(float(gnorm)):
                raise TrainingDivergedError(
                    f"stage {stage.name}: gradient norm {float(gnorm)} at step {step + 1} "
                    f"(the loss was finite: {vals['loss']:.6g}); the last good checkpoint "
                    f"({ckpt_path}, step {_last_ckpt_step(start, step, cfg)}) is kept; lower "
                    "the learning rate or check the data"
                )
            opt.step()
            if ema is not None:
                ema.update(model)
            done = step + 1
            if done % cfg.log_every == 0 or done == cfg.max_steps:
                last = {k: float(all_reduce_mean(v.detach(), info)) for k, v in losses.items()}
                last["steps_per_s"] = (done - start) / max(time.perf_counter() - t0, 1e-9)
                last["lr"] = cfg.lr_at(step)
                last["cpu_s"] = cpu_s()
                if logger is not None:
                    logger.write(done, last)
                if on_step is not None:
                    on_step(done, last)
                bar.set_postfix(loss=f"{last['loss']:.4g}", it_s=f"{last['steps_per_s']:.2f}")
            bar.update(1)
            if (
                validate is not None
                and cfg.val_every > 0
                and (done % cfg.val_every == 0 or done == cfg.max_steps)
            ):
                ddp_model.eval()
                with torch.no_grad():
                    vals_v = validate(unwrap_model(model) if ema is None else ema.model)
                    raw_v = validate(unwrap_model(model)) if ema is not None else {}
                ddp_model.train()
                row = {f"val/{k}": float(v) for k, v in vals_v.items()}
                row.update({f"val_raw/{k}": float(v) for k, v in raw_v.items()})
                row["cpu_s"] = cpu_s()
                if logger is not None:
                    logger.write(done, row)
                if info.is_main:
                    log.info("%s step %d: %s", stage.name, done, row)
            now = time.perf_counter()
            # by wall clock only in one process: ranks' clocks differ, and every rank
            # must reach the checkpoint's barrier at the same step
            timed = (
                info.world_size == 1
                and cfg.ckpt_every_s > 0
                and now - last_ckpt_t >= cfg.ckpt_every_s
            )
            if cfg.snapshot_every > 0 and (done % cfg.snapshot_every == 0 or done == cfg.max_steps):
                snapshot(done)
            if done % cfg.ckpt_every == 0 or done == cfg.max_steps or timed:
                checkpoint(done, last)
                last_ckpt_t = time.perf_counter()
    finally:
        bar.close()
        if logger is not None:
            logger.close()
    return TrainResult(
        model=unwrap_model(model) if ema is None else ema.model,
        steps=cfg.max_steps,
        resumed_from=start,
        last_losses=last,
        wall_s=time.perf_counter() - t0,
        checkpoint=ckpt_path if ckpt_path.exists() else None,
    )


def snapshot_path(stage_dir: str | Path, step: int) -> Path:
    """``<stage_dir>/snapshots/step_<step:06d>.pt`` (:attr:`TrainerConfig.snapshot_every`).

    >>> snapshot_path("RUN/mug/student", 500).as_posix()
    'RUN/mug/student/snapshots/step_000500.pt'
    """
    return Path(stage_dir) / "snapshots" / f"step_{int(step):06d}.pt"


def list_snapshots(stage_dir: str | Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of every snapshot of a stage folder, by step."""
    found = []
    for p in (Path(stage_dir) / "snapshots").glob("step_*.pt"):
        tail = p.stem[5:]
        if tail.isdigit():
            found.append((int(tail), p))
    return sorted(found)


#: Checkpoint ``extra`` key of the raw (non-averaged) weights of a run with ``ema_decay``.
RAW_WEIGHTS_KEY = "train_model"


class WeightAverage:
    """Exponential moving average of a model's parameters and buffers.

    After update ``t`` (1-based) the average moves by ``1 - d_t`` toward the weights,
    ``d_t = min(decay, t / (9 + t))``: the first updates follow the weights closely, so
    an early average is not dragged toward the initialisation.

    >>> m = torch.nn.Linear(1, 1, bias=False)
    >>> _ = m.weight.data.fill_(0.0)
    >>> avg = WeightAverage(m, 0.5)
    >>> _ = m.weight.data.fill_(1.0)
    >>> avg.update(m)  # d_1 = min(0.5, 1 / 10)
    >>> round(float(avg.model.weight), 6)
    0.9
    """

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        if not 0 < decay < 1:
            raise InputError(f"decay must be in (0, 1), got {decay}")
        self.decay = decay
        # never trained: eval mode, so validating it reads (and does not update) the
        # batch-norm running statistics it averages
        self.model = copy.deepcopy(unwrap_model(model)).requires_grad_(False).eval()
        self.updates = 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """Move the average toward ``model``'s current weights (one optimiser step)."""
        self.updates += 1
        d = min(self.decay, self.updates / (9 + self.updates))
        src = unwrap_model(model).state_dict()
        for name, avg in self.model.state_dict().items():
            cur = src[name].detach()
            if avg.dtype.is_floating_point:
                avg.mul_(d).add_(cur, alpha=1 - d)
            else:
                avg.copy_(cur)


def _last_ckpt_step(start: int, step: int, cfg: TrainerConfig) -> int:
    """Step of the last checkpoint written before ``step`` (0: none yet)."""
    return max(start, (step // cfg.ckpt_every) * cfg.ckpt_every)
