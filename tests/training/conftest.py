"""Shared fixtures of the training tests: a mini synthetic dataset (2 categories, 4
training objects each, rendered in about 2 s) and a small run config on it."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipspose.configs.run_presets import RunConfig, run_preset
from pipspose.testing import make_mini_data, mini_preset

#: 8 training frames (laptop and mug alternate: 4 objects each), 2 per test split,
#: 96x72 so every object keeps >= 400 depth pixels (N = 160 or 256 points).
MINI = mini_preset(
    "mini_stages", ("laptop", "mug"), train=8, test=2, width=96, height=72, instances=2,
    chamfer_points=300,
)  # fmt: skip


def make_mini_dataset(out: Path) -> Path:
    """Render :data:`MINI` in the NOCS layout into ``out`` (seed 3)."""
    return make_mini_data(out, MINI, seed=3)


def small_run_config(data: Path, **changes: object) -> RunConfig:
    """The tiny preset shrunk so that every stage step takes well under a second."""
    cfg = run_preset(
        "tiny",
        data=str(data),
        n_points=160,
        teacher_queries=64,
        student_queries=32,
        batch_size=2,
        sampler_batch=2,
        sampler_warmup=0,
    ).with_max_steps(2)
    # h = 8 (not the tiny preset's 16): 512 voxels keep the tests fast
    cfg = cfg.replace(sampler=cfg.sampler.replace(h=8, pgt_queries=128, pgt_batch=4))
    return cfg.replace(**changes) if changes else cfg  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def mini_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The mini dataset, rendered once per session."""
    return make_mini_dataset(tmp_path_factory.mktemp("mini_nocs"))
