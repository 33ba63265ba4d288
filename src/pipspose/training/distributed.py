"""Distributed data parallel (DDP) set-up, in one place.

Launch with ``torchrun --nproc-per-node N pipspose train ...``: torchrun sets ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK`` and the rendezvous variables; :func:`init_distributed`
reads them and joins the process group with ``gloo`` on the CPU or ``nccl`` on CUDA.
Without those variables everything runs as a single process (rank 0 of 1).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from pipspose.utils.device import check_device

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DistInfo:
    """Where this process stands: ``rank`` of ``world_size``, and its device."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        """Rank 0 writes checkpoints, logs and progress bars."""
        return self.rank == 0


def init_distributed(device: str = "cpu", init_method: str | None = None) -> DistInfo:
    """Join the process group if launched by torchrun (or given ``init_method``).

    Args:
        device: ``"cpu"``, ``"cuda"`` or ``"cuda:N"`` (with several processes, each uses
            ``cuda:LOCAL_RANK``).
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    dev = check_device(device)
    if dev.type == "cuda":
        if world > 1:
            dev = torch.device("cuda", local)
            torch.cuda.set_device(dev)
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if dev.type == "cuda" else "gloo"
        dist.init_process_group(
            backend, init_method=init_method or "env://", rank=rank, world_size=world
        )
    return DistInfo(rank=rank, world_size=world, local_rank=local, device=dev)


def sync_batch_norm(model: torch.nn.Module, info: DistInfo) -> torch.nn.Module:
    """Make ``model``'s batch norms take their statistics over every process's share of
    the batch (``torch.nn.SyncBatchNorm``), so that N processes train what one process
    trains on the combined batch. In place (the parameters stay the same objects, so an
    optimizer made before still holds them; the state-dict keys do not change).

    Only on CUDA with several processes: PyTorch's SyncBatchNorm has no CPU kernel, so
    with gloo on the CPU each rank normalises over its own share (measured on the
    teacher, 2 ranks x 1 object: parameters 0.22 apart in L2 after 2 steps, where one
    step moves them 1.0; 8e-7 with the batch norms taken out).
    """
    if info.world_size == 1 or info.device.type != "cuda":
        return model
    return torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)


def wrap_model(model: torch.nn.Module, info: DistInfo) -> torch.nn.Module:
    """Wrap ``model`` in DDP when running with several processes (batch norms
    synchronised on CUDA, see :func:`sync_batch_norm`)."""
    if info.world_size == 1:
        return model
    from torch.nn.parallel import DistributedDataParallel

    if info.device.type == "cuda":
        model = sync_batch_norm(model, info)
    elif info.is_main:
        _warn_per_rank_batch_norm(model)
    ids = [info.device.index] if info.device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=ids)


def _warn_per_rank_batch_norm(model: torch.nn.Module) -> None:
    if any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in model.modules()):
        log.warning(
            "DDP on the CPU: batch norms take their statistics over each process's share "
            "of the batch (PyTorch has no CPU SyncBatchNorm), so the run is close to, not "
            "equal to, one process on the combined batch"
        )


def unwrap_model(model: torch.nn.Module) -> torch.nn.Module:
    """The module inside a DDP wrapper (or the module itself)."""
    return getattr(model, "module", model)


def all_reduce_mean(value: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Mean of ``value`` over processes (for logging)."""
    if info.world_size == 1:
        return value
    v = value.detach().clone()
    dist.all_reduce(v, op=dist.ReduceOp.SUM)
    return v / info.world_size


def barrier(info: DistInfo) -> None:
    """Wait for every process (no-op for one process)."""
    if info.world_size > 1:
        dist.barrier()


def share_outcome(info: DistInfo, error: str | None = None) -> str | None:
    """Rank 0's outcome of a step the other ranks wait for: rank 0 passes ``None`` (done)
    or its error message, every rank returns that value. A collective like
    :func:`barrier`, so the waiting ranks learn why rank 0 stopped. At a plain barrier
    they died with gloo's bare "connection closed by peer" traceback once rank 0's process
    exited (measured), or waited for the 30-minute timeout while it lived on."""
    if info.world_size == 1:
        return error
    box = [error if info.is_main else None]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def shutdown(info: DistInfo) -> None:
    """Leave the process group, after every process has reached this point.

    Without the barrier a rank that finishes first tears its gloo connections down while
    another rank is still writing (rank 0 saves checkpoints); the peer's gloo thread then
    aborts the process ("terminate called without an active exception", measured: 1 of 40
    two-process runs under CPU load, 0 of 80 with the barrier).
    """
    if info.world_size > 1 and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
