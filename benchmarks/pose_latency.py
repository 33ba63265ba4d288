"""Inference latency of the PIPS pose estimator per object, split sampler / field / fit.

    python3 benchmarks/pose_latency.py --preset tiny --preset medium --batch 1,8 --json
    python3 benchmarks/pose_latency.py --run /tmp/run_tiny --data /tmp/tiny  # a trained run

Random weights: the field and sampler of each preset (``field_preset``,
``sampler_preset``) on synthetic ellipsoid clouds of the preset's ``N``; an untrained
PIPS-S keeps almost nothing, so the field is queried at ``P_C`` (the fallback), which
makes the field and fit figures an upper bound of a trained run's. A trained run uses
its own estimator on the synthetic test objects. Each call estimates ``B`` objects
(``--batch``, a comma list); per-object figures are the call's
:class:`~pipspose.pose.estimator.Timings` divided by ``B``; median and 90th percentile
over ``--repeats`` calls after ``--warmup``. With ``--json`` one object per line and
(model, batch)::

    {"model", "batch", "sampler_median_ms", "sampler_p90_ms", "field_median_ms",
     "field_p90_ms", "fit_median_ms", "fit_p90_ms", "total_median_ms", "total_p90_ms",
     "queries_median", "cpu_ms_per_object", "threads", "load_avg_1min", "clock"}

The split measures process CPU time by default (``--clock cpu``: with one thread, the
latency on an idle core, and robust to other jobs on a shared box; ``--clock wall``:
wall clock). ``cpu_ms_per_object``: process CPU time per object over the whole calls.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pipspose.configs import field_preset
from pipspose.models.field import ImplicitField
from pipspose.models.sampler import PipsNet, sampler_preset
from pipspose.pose import estimator as estimator_module
from pipspose.pose.estimator import EstimatorConfig, PoseEstimator
from pipspose.utils.atomic import atomic_write_json


def _clouds(n: int, count: int, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    axes = torch.tensor([0.35, 0.25, 0.15])
    out = []
    for _ in range(count):
        d = torch.randn(n, 3, generator=g)
        d = d / d.norm(dim=-1, keepdim=True)
        out.append((d * axes + torch.tensor([0.0, 0.0, 2.0]))[None])
    return out


class _CpuClock:
    """Stands in for the ``time`` module inside :mod:`pipspose.pose.estimator` so that
    its :class:`Timings` measure process CPU time (``--clock cpu``)."""

    perf_counter = staticmethod(time.process_time)


def _measure(
    est: PoseEstimator, clouds: list[torch.Tensor], warmup: int, batch: int
) -> dict[str, object]:
    # ``clouds``: single objects (1, N, 3); each call stacks ``batch`` of them.
    calls = [
        torch.cat([clouds[(i * batch + j) % len(clouds)] for j in range(batch)])
        for i in range(len(clouds))
    ]
    for p in calls[:warmup]:
        est.estimate(p)
    rows, nq = [], []
    c0 = time.process_time()
    for p in calls[warmup:]:
        out = est.estimate(p)
        rows.append(tuple(out.timings.per_object(batch)))
        nq.extend(int(n) for n in out.num_queries)
    cpu = (time.process_time() - c0) / max(1, len(rows) * batch)
    a = np.asarray(rows) * 1000
    res: dict[str, object] = {"batch": batch}
    tot = a.sum(1)
    for i, name in enumerate(("sampler", "field", "fit", "total")):
        col = tot if name == "total" else a[:, i]
        res[f"{name}_median_ms"] = float(np.median(col))
        res[f"{name}_p90_ms"] = float(np.quantile(col, 0.9))
    res["queries_median"] = float(np.median(nq))
    res["cpu_ms_per_object"] = 1000 * cpu
    res["threads"] = torch.get_num_threads()
    res["load_avg_1min"] = round(os.getloadavg()[0], 2)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--preset", action="append", default=None, help="field preset: tiny, vn, medium, paper"
    )
    ap.add_argument("--run", default=None, help="a trained run (RUN/<category>/...)")
    ap.add_argument("--data", default=None, help="with --run: the synthetic data")
    ap.add_argument("--category", default=None, help="with --run: the category (default first)")
    ap.add_argument("--batch", default="1,8", help="comma list of objects per call")
    ap.add_argument("--repeats", type=int, default=20, help="measured calls per batch size")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (1: stable timings on a shared box; 0: torch default)",
    )
    ap.add_argument("--clock", default="cpu", choices=["cpu", "wall"],
                    help="what the sampler / field / fit split measures: process CPU time "
                         "(with --threads 1 the latency on an idle core; robust on a shared "
                         "box) or wall clock")  # fmt: skip
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    ap.add_argument("--json-out", default=None, help="also write all rows to this file")
    args = ap.parse_args(argv)
    try:
        batches = [int(b) for b in args.batch.split(",") if b]
    except ValueError:
        ap.error(f"--batch must be a comma list of positive ints, got {args.batch!r}")
    if not batches or min(batches) < 1 or args.repeats < 1 or args.warmup < 0:
        ap.error("--batch values and --repeats must be >= 1, --warmup >= 0")
    if args.run and not args.data:
        ap.error("--run needs --data (the synthetic dataset its test objects come from)")
    if args.threads:
        torch.set_num_threads(args.threads)
    if not args.json:
        print(f"load average {os.getloadavg()}, torch threads {torch.get_num_threads()}")
    models: list[tuple[str, PoseEstimator, list[torch.Tensor]]] = []
    count = args.repeats + args.warmup
    if args.run:
        from pipspose.runs.evaluate import synth_samples
        from pipspose.runs.run_folder import find_categories

        cat = args.category or find_categories(Path(args.run))[0]
        est = PoseEstimator.from_run(args.run, category=cat)
        n = est.config.n_points
        clouds = []
        for _, s in synth_samples(Path(args.data), ["test_holdout_pose", "test_noise"], n):
            if s.category == cat:
                clouds.append(torch.as_tensor(s.points)[None])
            if len(clouds) == count:
                break
        models.append((f"run:{cat}", est, clouds))
    for name in args.preset or ([] if args.run else ["tiny", "medium"]):
        torch.manual_seed(0)
        fcfg = field_preset(name)
        scfg = sampler_preset({"medium": "cpu"}.get(name, name)).replace(grid_diagonal=0.5)
        est = PoseEstimator(
            ImplicitField(fcfg), PipsNet(scfg), EstimatorConfig(object_scale=0.5)
        ).eval()
        models.append((f"random:{name}", est, _clouds(fcfg.num_points, count)))
    if args.clock == "cpu":
        estimator_module.time = _CpuClock  # type: ignore[assignment]
    rows = []
    for model, est, clouds in models:
        for b in batches:
            warm = min(args.warmup, max(0, len(clouds) - 1))
            row = {"model": model, **_measure(est, clouds, warm, b), "clock": args.clock}
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
            else:
                parts = "  ".join(
                    f"{p} {row[p + '_median_ms']:.1f}/{row[p + '_p90_ms']:.1f}"
                    for p in ("sampler", "field", "fit", "total")
                )
                print(
                    f"{model:<14} B={b:<2} per object median/p90 ms: {parts}  "
                    f"Q~{row['queries_median']:.0f}  cpu {row['cpu_ms_per_object']:.1f} ms",
                    flush=True,
                )
    estimator_module.time = time
    if args.json_out:
        atomic_write_json(Path(args.json_out), rows)
    return 0


if __name__ == "__main__":
    # The untrained sampler's fallback warning would fill the screen.
    logging.getLogger("pipspose.pose.estimator").setLevel(logging.ERROR)
    sys.exit(main())
