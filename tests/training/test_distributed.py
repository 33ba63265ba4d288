"""DDP helpers that need no process group: batch-norm synchronisation is chosen by
device, keeps the optimizer's parameters and the checkpoint keys."""

import torch

from pipspose.training.distributed import DistInfo, sync_batch_norm


def _net() -> torch.nn.Module:
    return torch.nn.Sequential(torch.nn.Conv1d(3, 4, 1), torch.nn.BatchNorm1d(4))


def test_cuda_world_of_two_gets_sync_batch_norm_in_place() -> None:
    net = _net()
    params, keys = list(net.parameters()), list(net.state_dict())
    out = sync_batch_norm(net, DistInfo(world_size=2, device=torch.device("cuda", 0)))
    assert out is net and isinstance(net[1], torch.nn.SyncBatchNorm)
    assert all(a is b for a, b in zip(params, net.parameters()))
    assert list(net.state_dict()) == keys  # checkpoints load into the plain model
    _net().load_state_dict(net.state_dict())


def test_cpu_or_one_process_keeps_plain_batch_norm() -> None:
    for info in (DistInfo(world_size=2), DistInfo(world_size=1, device=torch.device("cuda"))):
        net = sync_batch_norm(_net(), info)
        assert type(net[1]) is torch.nn.BatchNorm1d
