"""``benchmarks/startup.py``: times the commands in fresh processes and reports that
``--help`` imports no heavy module."""

from __future__ import annotations

import json

import pytest

from tests.benchmarks.conftest import load_script


def test_startup_times_help_and_finds_no_heavy_import(
    capsys: pytest.CaptureFixture[str],
) -> None:
    mod = load_script("startup")
    assert mod.main(["--repeats", "1"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    names = [r["command"] for r in lines[:3]]
    assert names[1:] == ["pipspose --help", "pipspose predict --help"]
    assert names[0].startswith("python3 -c 'import torch'")
    assert all(r["median_s"] > 0 for r in lines[:3])
    assert lines[-1]["help_imports_heavy"] == []
