"""A ``pipspose`` command on an idle CPU and beside a busy process, with the CLI's
default threads and with explicit ``--threads``: how much a neighbour slows it down.

    pipspose data synth --preset tiny --out /tmp/bench/tiny
    python3 benchmarks/busy_cpu.py --data /tmp/bench/tiny --out /tmp/bench/busy

The command is a short teacher training on the tiny data (``pipspose train teacher
--preset tiny --category bottle --max-steps S``, a fresh run folder each time), run
with no thread environment variables, exactly as the README runs commands. The busy
neighbour is what issue 21 measured with: one single-threaded process multiplying
torch matrices in a loop. Every setting runs ``--repeats`` times, interleaved (idle,
busy, idle, ...), and the median wall time is reported with the ratio busy / idle per
thread setting. One JSON line per setting, then a summary line.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

BUSY = (
    "import torch; torch.set_num_threads(1); a = torch.randn(384, 384)\n"
    "while True: a = (a @ a).tanh()\n"
)
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in THREAD_VARS}


def _run(cmd: list[str], busy: bool) -> float:
    neighbour = None
    if busy:
        neighbour = subprocess.Popen([sys.executable, "-c", BUSY], env=_env())
        time.sleep(1.0)  # let it start its loop
    try:
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, env=_env(), stdout=subprocess.DEVNULL)
        return time.perf_counter() - t0
    finally:
        if neighbour is not None:
            neighbour.kill()
            neighbour.wait()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="tiny synthetic dataset root")
    ap.add_argument("--out", required=True, help="scratch folder for the run folders")
    ap.add_argument("--category", default="bottle")
    ap.add_argument("--steps", type=int, default=60, help="teacher steps per run")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument(
        "--threads", default="default,2", help="settings: 'default' (no flag) and/or counts"
    )
    a = ap.parse_args(argv)
    out = Path(a.out)
    rows = []
    for setting in a.threads.split(","):
        flag = [] if setting == "default" else ["--threads", setting]
        times: dict[str, list[float]] = {"idle": [], "busy": []}
        for rep in range(a.repeats):
            for cond in ("idle", "busy"):
                run = out / f"{setting}_{cond}_{rep}"
                shutil.rmtree(run, ignore_errors=True)
                cmd = [
                    "pipspose", *flag, "train", "teacher", "--preset", "tiny",
                    "--data", a.data, "--out", str(run), "--category", a.category,
                    "--max-steps", str(a.steps), "--no-progress",
                ]  # fmt: skip
                times[cond].append(_run(cmd, cond == "busy"))
        row = {
            "threads": setting,
            "steps": a.steps,
            "idle_s": round(statistics.median(times["idle"]), 2),
            "busy_s": round(statistics.median(times["busy"]), 2),
            "all_s": {k: [round(x, 2) for x in v] for k, v in times.items()},
        }
        row["busy_over_idle"] = round(row["busy_s"] / row["idle_s"], 2)
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(
        json.dumps(
            {"summary": {r["threads"]: r["busy_over_idle"] for r in rows}, "cpus": os.cpu_count()}
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
