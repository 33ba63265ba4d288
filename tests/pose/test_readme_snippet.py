"""The README's "From Python" snippet runs as written on a demo-style frame (a tiny
synthetic NOCS set and a random-weight run laid out as ``pipspose_demo/``), and input
errors name what the caller typed: keyword arguments (``depth_encoding=``) from Python,
flags (``--depth-encoding``) from ``pipspose predict``."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
from pathlib import Path

import pytest

import pipspose
from pipspose.cli import main
from pipspose.errors import DataFormatError, InputError
from pipspose.testing import make_mini_data, make_random_run, mini_preset

ROOT = Path(__file__).resolve().parents[2]
FRAME = "CAMERA/test_holdout_pose/00000/0001"


def readme_python_snippet() -> str:
    """The first ``python`` code block after "From Python" in README.md."""
    text = (ROOT / "README.md").read_text()
    start = text.index("From Python")
    m = re.search(r"```python\n(.*?)```", text[start:], re.S)
    assert m is not None, "no python block after 'From Python' in README.md"
    return m.group(1)


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``DIR/pipspose_demo/{data,run}`` as ``pipspose demo`` leaves them, at a tiny size:
    laptops at 160x120 (as the tiny preset) and a random-weight laptop run."""
    root = tmp_path_factory.mktemp("readme")
    preset = mini_preset("mini_laptop", ("laptop",), width=160, height=120)
    make_mini_data(root / "pipspose_demo" / "data", preset, seed=3)
    make_random_run(root / "pipspose_demo" / "run", diagonal=1.0, sampler_h=4, category="laptop")
    return root


def test_readme_python_snippet_runs_on_a_demo_frame(demo: Path) -> None:
    code = readme_python_snippet()
    assert "instance=" in code and "depth_encoding=" in code  # what a demo frame needs
    out = io.StringIO()
    cwd = os.getcwd()
    os.chdir(demo)  # the snippet's paths are relative to the clone, as the demo's
    try:
        with contextlib.redirect_stdout(out):
            exec(compile(code, "README.md", "exec"), {})
    finally:
        os.chdir(cwd)
    rec = json.loads(out.getvalue())
    assert rec["category"] == "laptop" and len(rec["R"]) == 3 and rec["num_points"] > 0
    assert rec["depth_units"] == "uint16 millimetres"


def test_api_errors_name_keywords_and_cli_errors_name_flags(
    demo: Path, capsys: pytest.CaptureFixture
) -> None:
    f = demo / "pipspose_demo" / "data" / FRAME
    files = {
        "rgb": f"{f}_color.png",
        "depth": f"{f}_depth.png",
        "mask": f"{f}_mask.png",
        "K": f"{f}_gt.json",
    }
    run = demo / "pipspose_demo" / "run"
    est = pipspose.PoseEstimator.from_run(run, category="laptop")
    # Packed CAMERA depth read as raw depth; an id mask (background 255) without an id.
    with pytest.raises(DataFormatError) as e:
        est.predict(**files, instance=1)
    assert "pass depth_encoding='nocs_camera'" in str(e.value) and "--" not in str(e.value)
    with pytest.raises(InputError) as e:
        est.predict(**files, depth_encoding="nocs_camera")
    assert "Pass instance=ID" in str(e.value) and "--" not in str(e.value)

    base = ["predict", "--rgb", files["rgb"], "--depth", files["depth"], "--mask",
            files["mask"], "--camera", files["K"], "--run", str(run),
            "--out", str(demo / "preds")]  # fmt: skip
    assert main([*base, "--instance", "1"]) == 2
    err = capsys.readouterr().err
    assert "pass --depth-encoding nocs_camera" in err and "depth_encoding=" not in err
    assert main([*base, "--depth-encoding", "nocs_camera"]) == 2
    err = capsys.readouterr().err
    assert "Pass --instance ID" in err and "instance=" not in err
