"""Equivariance error per layer and for the whole implicit field, under random SO(3)
rotations (not group elements) and, for contrast, under every element of the conv's
finite group (issue 4, "measured beyond it").

    python3 benchmarks/equivariance_error.py --json                      # tiny + cpu
    python3 benchmarks/equivariance_error.py --presets tiny --num-random 4 --dtypes fp64

One JSON object per line and (preset, dtype, layer, output)::

    {"preset", "dtype", "layer", "output", "kind", "group", "group_size",
     "group_max_abs", "group_rel_max",
     "so3_rel_median", "so3_rel_max", "so3_entry_rel_max", "so3_abs_median", "so3_abs_max",
     "num_random", "seconds"}

For each rotation g the check (:func:`pipspose.testing.equivariance.equivariance_report`)
compares ``f(g x)`` with ``g f(x)`` (vectors and points rotated, scalars left alone;
transforms in float64, ``f`` in ``dtype``). Per rotation it gives the largest absolute
difference and the mean / largest per-entry error relative to the RMS size of the
reference output. ``so3_rel_median`` / ``so3_rel_max`` are the median and max over the
random rotations of the mean relative error; ``so3_entry_rel_max`` the worst single
entry; ``so3_abs_*`` the same statistics of the largest absolute difference. The group
columns are the max over every element of the preset's group (``T``, 12 elements, for
``tiny``; ``I``, 60, for ``cpu``) of the absolute and worst relative error.

Layers (sizes from the field preset: N, K, U, group, channels): the vector-neuron linear,
leaky-ReLU, norm batch norm, max pool and mean pool; the field's FPS + kNN pooling; the
SO(3) surface conv (first layer) and graph conv (a later layer, soft and hard
selection) with kNN searched on the rotated input; the plain 3D-GCN surface and graph
conv (not equivariant by construction, for contrast); the VN feature propagation; the VN
invariant layer; and the whole field (canonical coordinates and Sigma, both invariant;
input also translated), once with its camera-frame cloud (0.7 m away) cast to ``dtype``
(``field``) and once passed in float64 to the ``dtype`` model (``field_input64``): in
float32 the cloud's rounding at 0.7 m (6e-8 m, 1e-6 of the object's radius) is what the
network amplifies, not its own arithmetic.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from pipspose.configs import field_preset
from pipspose.configs.field_presets import FieldConfig
from pipspose.geometry.rotations import random_rotations, rotation_group
from pipspose.models.field import ImplicitField, vn_neighborhood_max_pool
from pipspose.nn.gcn3d import GCN3DGraphConv, GCN3DSurfaceConv
from pipspose.nn.pointops import farthest_point_sampling, gather_points, knn
from pipspose.nn.propagation import VNFeaturePropagation
from pipspose.nn.so3_conv import SO3GraphConv, SO3SurfaceConv
from pipspose.nn.vn import (
    VNBatchNorm,
    VNInvariant,
    VNLeakyReLU,
    VNLinear,
    VNMaxPool,
    vn_mean_pool,
)
from pipspose.testing.equivariance import equivariance_report

DTYPES = {"fp64": torch.float64, "fp32": torch.float32}


class _Probe(nn.Module):
    """A module (so the checker casts its parameters) around a forward function; runs
    without autograd (the fast conv then keeps no backward state)."""

    def __init__(self, fwd: Callable[..., Any], **mods: nn.Module) -> None:
        super().__init__()
        self.mods = nn.ModuleDict(mods)
        self.fwd = fwd

    def forward(self, **kw: torch.Tensor) -> Any:
        with torch.no_grad():
            return self.fwd(self.mods, **kw)


# A layer case: (module, inputs {name: (tensor, kind)}, output names, output kinds,
# translate the points too).
Case = tuple[nn.Module, dict[str, tuple[torch.Tensor, str]], tuple[str, ...], tuple[str, ...], bool]


def _cloud(B: int, N: int, g: torch.Generator) -> torch.Tensor:
    # An anisotropic blob of unit RMS radius: distinct kNN / FPS decisions, like the
    # field's normalised input.
    p = torch.randn(B, N, 3, generator=g, dtype=torch.float64) * torch.tensor(
        [1.0, 0.7, 0.4], dtype=torch.float64
    )
    p = p - p.mean(1, keepdim=True)
    return p / p.square().sum(-1).mean().sqrt()


def _vn_bn(cfg: FieldConfig) -> bool:
    # The propagation and invariant probes use batch norm exactly when the field does.
    return bool(getattr(cfg, "vn_batch_norm", True))


def _vectors(B: int, C: int, N: int, g: torch.Generator) -> torch.Tensor:
    return torch.randn(B, C, 3, N, generator=g, dtype=torch.float64)


#: Every probed layer, in output order.
LAYERS = (
    "vn_linear", "vn_leaky_relu", "vn_batch_norm", "vn_max_pool", "vn_mean_pool",
    "pool_fps_knn", "so3_surface_conv", "so3_graph_conv_soft", "so3_graph_conv_hard",
    "gcn3d_surface_conv", "gcn3d_graph_conv", "vn_propagation", "vn_invariant", "field",
    "field_input64",
)  # fmt: skip


def build_cases(
    cfg: FieldConfig, batch: int, queries: int, seed: int = 0, only: set[str] | None = None
) -> dict[str, Case]:
    """The probed layers of the preset ``cfg`` (all of :data:`LAYERS`, or ``only``),
    with seeded inputs and weights.

    Args:
        cfg: a field preset (sizes of every layer).
        batch: ``B`` of the layer inputs (the whole field uses ``B = 1``).
        queries: ``Q`` query points of the propagation and the field.
        only: layer names to build (the whole field is the costly one).
    Returns:
        ``name -> (module, inputs, output names, output kinds, translate)``.
    """
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    B, N, K, U, G = batch, cfg.num_points, cfg.neighbors, cfg.num_support, cfg.group
    c0, c1, _, _, _ = cfg.channels
    p = _cloud(B, N, g)
    x = _vectors(B, c1, N, g)
    x0 = _vectors(B, c0, N, g)
    s0 = torch.randn(B, c0, N, generator=g, dtype=torch.float64)
    pts = {"points": (p, "points")}
    vec = {"x": (x, "vectors")}
    cases: dict[str, Case] = {
        "vn_linear": (_Probe(lambda m, x: m["l"](x), l=VNLinear(c1, c1)), vec, ("out",),
                      ("vectors",), False),
        "vn_leaky_relu": (_Probe(lambda m, x: m["l"](x), l=VNLeakyReLU(c1)), vec, ("out",),
                          ("vectors",), False),
        "vn_batch_norm": (_Probe(lambda m, x: m["l"](x), l=VNBatchNorm(c1)), vec, ("out",),
                          ("vectors",), False),
        "vn_max_pool": (_Probe(lambda m, x: m["l"](x), l=VNMaxPool(c1)), vec, ("out",),
                        ("vectors",), False),
        "vn_mean_pool": (_Probe(lambda m, x: vn_mean_pool(x)), vec, ("out",), ("vectors",),
                         False),
        "pool_fps_knn": (
            _Probe(lambda m, points, x: vn_neighborhood_max_pool(
                points, x, -(-points.shape[1] // cfg.pool_ratio), K)),
            {**pts, **vec}, ("points", "features"), ("points", "vectors"), False,
        ),
        "so3_surface_conv": (
            _Probe(lambda m, points: tuple(m["c"](points, knn(points, K))),
                   c=SO3SurfaceConv(c0, U, group=G, selection=cfg.selection, tau=cfg.tau)),
            pts, ("scalars", "vectors"), ("scalars", "vectors"), False,
        ),
    }  # fmt: skip
    for sel in ("soft", "hard"):
        conv = SO3GraphConv(c0, c1, U, group=G, selection=sel, tau=cfg.tau)
        cases[f"so3_graph_conv_{sel}"] = (
            _Probe(lambda m, points, f: tuple(m["c"](points, f, knn(points, K))), c=conv),
            {**pts, "f": (x0, "vectors")}, ("scalars", "vectors"), ("scalars", "vectors"), False,
        )  # fmt: skip
    cases["gcn3d_surface_conv"] = (
        _Probe(lambda m, points: m["c"](points, knn(points, K)), c=GCN3DSurfaceConv(c0, U)),
        pts, ("scalars",), ("scalars",), False,
    )  # fmt: skip
    cases["gcn3d_graph_conv"] = (
        _Probe(lambda m, points, f: m["c"](points, f, knn(points, K)),
               c=GCN3DGraphConv(c0, c1, U)),
        {**pts, "f": (s0, "scalars")}, ("scalars",), ("scalars",), False,
    )  # fmt: skip
    # Propagation from three levels (FPS subsets of the cloud) to queries near it.
    levels = (c1, cfg.channels[3], cfg.channels[4])
    n1 = -(-N // cfg.pool_ratio)
    n2 = -(-n1 // cfg.pool_ratio)
    q = p[:, :queries] + 0.1 * torch.randn(B, min(queries, N), 3, generator=g, dtype=p.dtype)

    def propagate(m: nn.ModuleDict, query, points, f0, f1, f2):  # type: ignore[no-untyped-def]
        p1 = gather_points(points, farthest_point_sampling(points, n1))
        p2 = gather_points(p1, farthest_point_sampling(p1, n2))
        return m["fp"](query, (points, p1, p2), (f0, f1, f2)).features

    cases["vn_propagation"] = (
        _Probe(propagate, fp=VNFeaturePropagation(
            levels, cfg.prop_channels, cfg.prop_neighbors, batch_norm=_vn_bn(cfg))),
        {"query": (q, "points"), **pts, "f0": (_vectors(B, levels[0], N, g), "vectors"),
         "f1": (_vectors(B, levels[1], n1, g), "vectors"),
         "f2": (_vectors(B, levels[2], n2, g), "vectors")},
        ("out",), ("vectors",), False,
    )  # fmt: skip
    hid = cfg.prop_channels[-1]
    cases["vn_invariant"] = (
        _Probe(lambda m, x: m["l"](x),
               l=VNInvariant(hid, normalize_frame=True, batch_norm=_vn_bn(cfg))),
        {"x": (_vectors(B, hid, N, g), "vectors")}, ("out",), ("scalars",), False,
    )  # fmt: skip
    if only is not None and not {"field", "field_input64"} & only:
        return {k: v for k, v in cases.items() if k in only}
    # The whole field on one object ~0.7 m in front of the camera, camera-frame units.
    field = ImplicitField(cfg).double()
    obj = p[:1] * 0.05 + torch.tensor([0.1, -0.05, 0.7], dtype=torch.float64)
    fq = obj[:, :queries] + 0.02 * torch.randn(1, min(queries, N), 3, generator=g,
                                               dtype=torch.float64)  # fmt: skip
    with torch.no_grad():
        for _ in range(3):  # non-trivial batch-norm running statistics, then eval
            field(obj, fq)
    field.eval()
    cases["field"] = (
        _Probe(lambda m, points, queries: tuple(m["f"](points, queries)[:2]), f=field),
        {"points": (obj, "points"), "queries": (fq, "points")},
        ("coords", "cov"), ("scalars", "scalars"), True,
    )  # fmt: skip
    cases["field_input64"] = cases["field"]  # the same, the cloud passed in float64
    return {k: v for k, v in cases.items() if only is None or k in only}


def measure(
    name: str, case: Case, dtype_name: str, group: str, num_random: int, seed: int
) -> list[dict[str, Any]]:
    """Rows (one per output) of one layer in one dtype."""
    module, inputs, names, kinds, translate = case
    dtype = DTYPES[dtype_name]
    t0 = time.perf_counter()
    gen = torch.Generator().manual_seed(seed + 1)
    rots = random_rotations(num_random, gen, dtype=torch.float64)
    # field_input64: the model in ``dtype``, the camera-frame cloud in float64 (the
    # field centres it in float64 before the cast, as ImplicitField.forward documents)
    in64 = torch.float64 if name == "field_input64" else None
    common = dict(translation=translate, dtype=dtype, generator=gen, input_dtype=in64)
    rnd = equivariance_report(module, inputs, kinds, rotations=rots, **common)
    G = rotation_group(group, dtype=torch.float64)
    grp = equivariance_report(module, inputs, kinds, rotations=G, **common)
    rows = []
    for i, (out, kind) in enumerate(zip(names, kinds)):
        rel, ab = rnd.rel_mean[:, i].tolist(), rnd.max_abs[:, i].tolist()
        rows.append(
            {
                "layer": name,
                "output": out,
                "kind": kind,
                "dtype": dtype_name,
                "group": group,
                "group_size": int(G.shape[0]),
                "group_max_abs": float(grp.max_abs[:, i].max()),
                "group_rel_max": float(grp.rel_max[:, i].max()),
                "so3_rel_median": statistics.median(rel),
                "so3_rel_max": max(rel),
                "so3_entry_rel_max": float(rnd.rel_max[:, i].max()),
                "so3_abs_median": statistics.median(ab),
                "so3_abs_max": max(ab),
                "num_random": num_random,
            }
        )
    secs = round(time.perf_counter() - t0, 2)
    for r in rows:
        r["seconds"] = secs
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--presets", default="tiny,medium", help="comma list of field presets")
    ap.add_argument("--dtypes", default="fp64,fp32", help="comma list of fp64, fp32")
    ap.add_argument("--layers", default="", help="comma list of layer names (default: all)")
    ap.add_argument("--num-random", type=int, default=20, help="random SO(3) rotations")
    ap.add_argument("--batch", type=int, default=2, help="B of the layer inputs")
    ap.add_argument("--queries", type=int, default=128, help="Q of propagation and field")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (1: no spinning threads on a shared box; 0: default)",
    )
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    dtypes = [d for d in args.dtypes.split(",") if d]
    for d in dtypes:
        if d not in DTYPES:
            ap.error(f"--dtypes: unknown {d!r}; expected {list(DTYPES)}")
    if args.num_random < 1:
        ap.error(f"--num-random must be >= 1, got {args.num_random}")
    wanted = {w for w in args.layers.split(",") if w}
    unknown = sorted(wanted - set(LAYERS))
    if unknown:
        ap.error(f"--layers: unknown {unknown}; expected a subset of {list(LAYERS)}")
    for preset in args.presets.split(","):
        cfg = field_preset(preset)
        cases = build_cases(cfg, args.batch, args.queries, args.seed, wanted or None)
        for name, case in cases.items():
            for d in dtypes:
                for row in measure(name, case, d, cfg.group, args.num_random, args.seed):
                    row = {"preset": preset, **row, "load_avg_1min": round(os.getloadavg()[0], 2)}
                    if args.json:
                        print(json.dumps(row), flush=True)
                    else:
                        print(
                            f"{preset:<5} {d} {name:<20} {row['output']:<8} "
                            f"{row['group']}({row['group_size']}) max|err| "
                            f"{row['group_max_abs']:.1e}  SO(3) rel median "
                            f"{row['so3_rel_median']:.3g} max {row['so3_rel_max']:.3g} "
                            f"(worst entry {row['so3_entry_rel_max']:.3g})",
                            flush=True,
                        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
