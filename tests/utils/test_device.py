"""Checked device names (utils/device.py) and the commands that take ``--device``: a
bad name or a CUDA device on a machine without CUDA is refused up front, in one line."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
import torch

from pipspose.cli import main
from pipspose.errors import InputError
from pipspose.experiments.common import ExperimentContext
from pipspose.utils.device import check_device, device_arg

NO_CUDA = not torch.cuda.is_available()


def test_check_device_accepts_cpu_and_names_what_is_wrong() -> None:
    assert check_device("cpu") == torch.device("cpu")
    assert check_device(torch.device("cpu")) == torch.device("cpu")
    with pytest.raises(InputError, match=r"--device 'gpu0' is not a torch device; expected cpu"):
        check_device("gpu0", "--device")
    with pytest.raises(InputError, match="only cpu and cuda devices are supported"):
        check_device("meta")
    assert device_arg("cpu") == "cpu"
    with pytest.raises(argparse.ArgumentTypeError, match="not a torch device"):
        device_arg("gpu0")


@pytest.mark.skipif(not NO_CUDA, reason="checks the refusal on a machine without CUDA")
def test_cuda_without_cuda_is_refused() -> None:
    with pytest.raises(InputError, match="torch sees no CUDA device on this machine"):
        check_device("cuda:0")


@pytest.mark.gpu
def test_cuda_index_past_the_devices_is_refused(device: torch.device) -> None:
    n = torch.cuda.device_count()
    assert check_device(f"cuda:{n - 1}").index == n - 1
    with pytest.raises(InputError, match=f"only {n} CUDA device"):
        check_device(f"cuda:{n}")


@pytest.mark.parametrize(
    "argv",
    [
        ["experiment", "main", "--preset", "tiny"],
        ["demo"],
        ["train", "all", "--preset", "tiny", "--data", "D", "--out", "O"],
        ["eval", "synth", "--run", "R", "--data", "D"],
        ["calibrate", "--run", "R", "--data", "D"],
        ["report", "R"],
        ["predict", "--depth", "d.png", "--mask", "m.png", "--camera", "c.json", "--run", "R"],
    ],
)
def test_commands_refuse_a_bad_device_before_any_work(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--device", "gpu0"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "argument --device: device 'gpu0' is not a torch device" in err
    assert "Traceback" not in err and list(tmp_path.iterdir()) == []  # nothing written


def test_experiment_context_checks_its_device(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not a torch device"):
        ExperimentContext("t", "tiny", [0], tmp_path / "o", tmp_path / "w", device="gpu0")
    if NO_CUDA:
        with pytest.raises(InputError, match="no CUDA device"):
            ExperimentContext("t", "tiny", [0], tmp_path / "o", tmp_path / "w", device="cuda")
    assert not (tmp_path / "w").exists()
