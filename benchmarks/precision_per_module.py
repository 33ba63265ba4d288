"""Where float32 loses the digits: every module of the implicit field run in float32 and
in float64 (the same weights) on the same camera-frame cloud, and the difference of
each module's output (issue 4, the fp32 equivariance bound at the cpu preset).

    python3 benchmarks/precision_per_module.py --preset cpu --json
    python3 benchmarks/precision_per_module.py --preset cpu --offset 0   # cloud at the origin

One JSON object per module (``{"preset", "offset_m", "cloud_dtype", "module",
"max_abs", "rel", "rms"}``; ``rel`` = max abs difference / RMS of the float64 output),
then one ``"module": "pooled"`` row per downsampling with the number of pooled vectors
that differ by more than 1e-2 (a swapped winner of the max-pool, not rounding). The
float32 model gets the cloud as float32 (``--cloud-dtype fp32``, rounded at the camera
distance) or as float64 (``fp64``: centred in float64, then cast, as the field allows).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from typing import Any

import torch

import pipspose.models.field as field_module
from pipspose.configs import field_preset
from pipspose.models.field import ImplicitField


def _cloud(n: int, q: int, offset: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(1, n, 3, generator=g, dtype=torch.float64)
    p = p * torch.tensor([1.0, 0.7, 0.4], dtype=torch.float64)
    p = p - p.mean(1, keepdim=True)
    p = p / p.square().sum(-1).mean().sqrt() * 0.05  # 5 cm RMS radius
    p = p + torch.tensor([0.1, -0.05, 1.0], dtype=torch.float64) * offset
    queries = p[:, :q] + 0.02 * torch.randn(1, q, 3, generator=g, dtype=torch.float64)
    return p, queries


def _record(net: torch.nn.Module, store: dict[str, list[torch.Tensor]]) -> None:
    def hook(name: str) -> Any:
        def f(_m: torch.nn.Module, _i: Any, out: Any) -> None:
            if isinstance(out, tuple) and hasattr(out, "vectors"):
                out = out.vectors  # SO(3) conv output: the vector part feeds the next layer
            if isinstance(out, torch.Tensor):
                store.setdefault(name, []).append(out.detach().double())

        return f

    for name, m in net.named_modules():
        if name and name.count(".") <= 2 and "norms" not in name:
            m.register_forward_hook(hook(name))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="medium", help="field preset")
    ap.add_argument("--offset", type=float, default=0.7, help="cloud distance from the camera (m)")
    ap.add_argument("--cloud-dtype", choices=("fp32", "fp64"), default="fp32")
    ap.add_argument("--queries", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    cfg = field_preset(args.preset)
    net32 = ImplicitField(cfg).eval()
    net64 = copy.deepcopy(net32).double()
    p, q = _cloud(cfg.num_points, args.queries, args.offset, args.seed)
    outs32: dict[str, list[torch.Tensor]] = {}
    outs64: dict[str, list[torch.Tensor]] = {}
    _record(net32, outs32)
    _record(net64, outs64)
    pooled: list[torch.Tensor] = []
    original = field_module.vn_neighborhood_max_pool

    def spy(*a: Any) -> Any:
        r = original(*a)
        pooled.append(r[1].detach().double())
        return r

    field_module.vn_neighborhood_max_pool = spy  # the encoder looks it up at call time
    try:
        with torch.no_grad():
            cloud = (p, q) if args.cloud_dtype == "fp64" else (p.float(), q.float())
            net32(*cloud)
            net64(p, q)
    finally:
        field_module.vn_neighborhood_max_pool = original
    rows = []
    for name, a in outs32.items():
        b = outs64.get(name)
        if b is None or a[0].shape != b[0].shape:
            continue
        err = float((a[0] - b[0]).abs().max())
        rms = float(b[0].square().mean().sqrt())
        rows.append({"module": name, "max_abs": err, "rel": err / max(rms, 1e-30), "rms": rms})
    half = len(pooled) // 2
    for i in range(half):
        diff = (pooled[i] - pooled[i + half]).norm(dim=2)
        rows.append({"module": f"pooled[{i}]", "max_abs": float(diff.max()),
                     "swapped": int((diff > 1e-2).sum()), "vectors": int(diff.numel())})  # fmt: skip
    for r in rows:
        r = {"preset": args.preset, "offset_m": args.offset, "cloud_dtype": args.cloud_dtype, **r}
        if args.json:
            print(json.dumps(r), flush=True)
        else:
            extra = f"swapped {r['swapped']} of {r['vectors']}" if "swapped" in r else (
                f"rel {r['rel']:.2e}")  # fmt: skip
            print(f"{r['module']:<24} max|diff| {r['max_abs']:.2e}  {extra}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
