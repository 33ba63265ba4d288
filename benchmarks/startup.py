"""Start-up time of the ``pipspose`` command: ``--help``, ``predict --help`` and, given
a frame, one cold ``pipspose predict`` (a fresh process each run, the shipped model).

    python3 benchmarks/startup.py --repeats 5
    python3 benchmarks/startup.py --repeats 3 --frame D/CAMERA/test_holdout_pose/00000/0000 \
        --category bottle

``--frame F`` is a synthetic frame prefix (``F_color.png``, ``F_depth.png``,
``F_mask.png``, ``F_gt.json``, depth packed as ``nocs_camera``, instance 1). Each
command runs ``--repeats`` times in a fresh process with no thread variables set; one
JSON line per command with the median, minimum and maximum wall seconds (beside a bare
``import torch``, the floor of any command that estimates), and the modules
a bare ``--help`` imported that make start-up slow (none expected).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

HEAVY = ("torch", "trimesh", "scipy", "numba", "matplotlib", "open3d")


def _time(cmd: list[str], repeats: int) -> dict[str, float]:
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
        walls.append(time.perf_counter() - t0)
    return {
        "median_s": round(statistics.median(walls), 3),
        "min_s": round(min(walls), 3),
        "max_s": round(max(walls), 3),
    }


def heavy_modules_of_help() -> list[str]:
    """Heavy modules that building the CLI parser imports (the guard of ``--help``)."""
    code = (
        "import sys; import pipspose.cli as c; c.build_parser(); "
        f"print([m for m in {HEAVY!r} if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return list(json.loads(out.stdout.strip().replace("'", '"')))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--frame", default=None, help="synthetic frame prefix for a cold predict")
    ap.add_argument("--category", default="bottle")
    a = ap.parse_args(argv)
    exe = [sys.executable, "-m", "pipspose"]
    rows = [
        {
            "command": "python3 -c 'import torch' (the floor)",
            **_time([sys.executable, "-c", "import torch"], a.repeats),
        },
        {"command": "pipspose --help", **_time([*exe, "--help"], a.repeats)},
        {"command": "pipspose predict --help", **_time([*exe, "predict", "--help"], a.repeats)},
    ]
    if a.frame:
        f = a.frame
        with tempfile.TemporaryDirectory() as out:
            cmd = [*exe, "predict", "--rgb", f"{f}_color.png", "--depth", f"{f}_depth.png",
                   "--depth-encoding", "nocs_camera", "--mask", f"{f}_mask.png",
                   "--instance", "1", "--camera", f"{f}_gt.json", "--category", a.category,
                   "--out", out]  # fmt: skip
            rows.append({"command": "pipspose predict (one frame, cold)", **_time(cmd, a.repeats)})
    for r in rows:
        print(json.dumps(r), flush=True)
    print(json.dumps({"help_imports_heavy": heavy_modules_of_help(), "cpus": os.cpu_count()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
