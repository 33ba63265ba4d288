"""The CUDA path, end to end (``pytest -m gpu --device cuda``; skipped without CUDA):
every training stage runs on the device, its checkpoints load on a CPU-only machine,
and the device's networks and pose estimates agree with the CPU's on the same weights.

The comparisons are against the same weights evaluated on the CPU, so they test the
device code (no ``.cuda()`` assumptions, generators and tensors on one device), not
float rounding: the field's coordinates to 1e-3 of the canonical cube, poses to 1 deg.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from pipspose.data.nocs import NocsDataset
from pipspose.geometry.rotations import geodesic_angle
from pipspose.pose.estimator import PoseEstimator
from pipspose.runs.train import run_training
from pipspose.training.checkpoint import load_checkpoint

from .conftest import make_mini_dataset, small_run_config

pytestmark = pytest.mark.gpu


@pytest.fixture(scope="module")
def device_run(
    tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest
) -> tuple[Path, Path, torch.device]:
    dev = torch.device(request.config.getoption("--device"))
    root = tmp_path_factory.mktemp("device_path")
    data = make_mini_dataset(root / "data")
    cfg = small_run_config(data, categories=("laptop",))
    rows = run_training(cfg, "all", root / "run", str(dev), False)
    trained = [r for r in rows if "steps" in r]
    assert {r["stage"] for r in trained} >= {"teacher", "sampler", "student"}
    assert all(torch.isfinite(torch.tensor(r["last_losses"]["loss"])) for r in trained)
    return data, root / "run", dev


def test_device_checkpoints_load_on_the_cpu(device_run) -> None:
    _, run, dev = device_run
    env = json.loads((run / "train_summary.json").read_text())[-1]["env"]
    assert env["device"] == str(dev)
    for stage in ("teacher", "sampler", "student"):
        ck = load_checkpoint(run / "laptop" / stage / "checkpoint.pt", map_location="cpu")
        assert ck.step == 2
        assert all(v.device.type == "cpu" for v in ck.model.values() if torch.is_tensor(v))


def test_device_estimates_match_the_cpu(device_run) -> None:
    data, run, dev = device_run
    cpu = PoseEstimator.from_run(run, category="laptop", device="cpu")
    gpu = PoseEstimator.from_run(run, category="laptop", device=dev)
    assert next(gpu.field.parameters()).device.type == dev.type
    ds = NocsDataset(data / "CAMERA" / "test_noise", kind="camera", n_points=cpu.config.n_points)
    pts = torch.stack([torch.from_numpy(ds[i].points) for i in range(len(ds))])
    q = pts[:, :64]
    with torch.no_grad():
        a = cpu.field(pts, q).coords
        b = gpu.field(pts.to(dev), q.to(dev)).coords.cpu()
    assert (a - b).abs().max() < 1e-3
    ea, eb = cpu.estimate(pts), gpu.estimate(pts.to(dev))
    assert eb.R.device.type == dev.type
    assert torch.rad2deg(geodesic_angle(ea.R.double(), eb.R.cpu().double())).max() < 1.0
    assert (ea.t - eb.t.cpu()).norm(dim=-1).max() < 1e-3
