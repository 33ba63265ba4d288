"""Where and how one ``pipspose experiment`` call runs (:class:`ExperimentContext`),
and the synthetic data preset each run preset trains on."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from pipspose.configs.run_presets import RUN_PRESETS, SYNTH_PRESET
from pipspose.configs.synth_presets import PRESETS
from pipspose.errors import InputError
from pipspose.utils.device import check_device

__all__ = ["SYNTH_PRESET", "ExperimentContext"]


@dataclass
class ExperimentContext:
    """Where and how an experiment runs (one per ``pipspose experiment`` call)."""

    name: str
    preset: str
    seeds: list[int]
    out_dir: Path
    work_dir: Path
    device: str = "cpu"
    max_steps: int | None = None
    categories: tuple[str, ...] | None = None
    """Categories to train; None: the run preset's."""
    progress: bool = False
    command: str = ""
    """The exact command line, written into the report."""
    skip: tuple[str, ...] = ()
    """Row labels to leave out (``--skip``; only experiments that list their rows)."""
    test_frames: int | None = None
    """Frames in every test split instead of the data preset's (``--test-frames``)."""
    teacher_seed: int | None = None
    """Every seed's runs use this seed's teacher (trained once, hard-linked into the
    others; ``--teacher-seed``), so the seeds vary the pseudo ground truth, the sampler
    and the students only. None: each seed trains its own teacher."""
    started: float = field(default_factory=time.perf_counter)
    runs: set[Path] = field(default_factory=set, compare=False)
    """Run folders :func:`train_variant` trained or reused for this page (their training
    thread counts go into the page header)."""

    def __post_init__(self) -> None:
        if self.preset not in RUN_PRESETS:
            raise InputError(f"preset must be one of {sorted(RUN_PRESETS)}, got {self.preset!r}")
        if not self.seeds or any(isinstance(s, bool) or not isinstance(s, int) for s in self.seeds):
            raise InputError(f"seeds must be a non-empty list of ints, got {self.seeds!r}")
        if self.teacher_seed is not None and (
            isinstance(self.teacher_seed, bool)
            or not isinstance(self.teacher_seed, int)
            or self.teacher_seed < 0
        ):
            raise InputError(f"teacher_seed must be an int >= 0 or None, got {self.teacher_seed!r}")
        if self.test_frames is not None:  # the data preset's own check, before any training
            PRESETS[SYNTH_PRESET[self.preset]].with_test_frames(self.test_frames)
        check_device(self.device)  # before any data is rendered
        self.out_dir, self.work_dir = Path(self.out_dir), Path(self.work_dir)

    def wall_s(self) -> float:
        """Seconds since the context was made."""
        return time.perf_counter() - self.started
