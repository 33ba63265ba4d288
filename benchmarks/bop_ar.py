"""Benchmark: BOP19 AR with VSD over ~1,500 instances on a synthetic BOP dataset.

Builds a seeded dataset in the official layout (procedural trimesh meshes, 640 x 480,
five objects per image, one with a continuous and one with a discrete symmetry), writes
perturbed estimates as a results CSV, then times :func:`evaluate_bop19` split into VSD
render, VSD score, MSSD, MSPD and matching. Prints and writes JSON.

    python3 benchmarks/bop_ar.py --instances 1500 --json-out /tmp/bop_ar_bench.json
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from pipspose.data.bop_io import (
    CameraInfo,
    ContinuousSymmetry,
    GtInfo,
    GtPose,
    ModelInfo,
    Target,
    depth_path,
    model_path,
    models_info_path,
    scene_dir,
    write_depth_png,
    write_models_info,
    write_ply_model,
    write_scene_camera,
    write_scene_gt,
    write_scene_gt_info,
    write_targets,
)
from pipspose.evaluation.bop_ar import evaluate_bop19
from pipspose.evaluation.bop_results import BopEstimate, write_bop_results

W, H = 640, 480
K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
PER_IMAGE = 5


def _meshes() -> dict[int, tuple[np.ndarray, np.ndarray, ModelInfo]]:
    import trimesh

    def info(m: trimesh.Trimesh, **sym: object) -> ModelInfo:
        from scipy.spatial.distance import pdist

        v = np.asarray(m.vertices)
        lo, hi = v.min(0), v.max(0)
        return ModelInfo(float(pdist(v).max()), lo, hi - lo, **sym)  # type: ignore[arg-type]

    box = trimesh.creation.box(extents=(90.0, 60.0, 40.0)).subdivide().subdivide().subdivide()
    cyl = trimesh.creation.cylinder(radius=30.0, height=90.0, sections=64).subdivide()
    caps = trimesh.creation.capsule(height=60.0, radius=22.0, count=(32, 32))
    ico = trimesh.creation.icosphere(subdivisions=3, radius=40.0)
    ico.vertices *= [1.0, 0.7, 0.5]  # an ellipsoid: no symmetry declared
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])[None]
    z_axis = (ContinuousSymmetry(np.array([0.0, 0.0, 1.0]), np.zeros(3)),)
    out = {}
    for obj_id, (m, sym) in enumerate(
        [
            (box, {"symmetries_discrete": flip}),
            (cyl, {"symmetries_continuous": z_axis}),
            (caps, {}),
            (ico, {}),
        ],
        start=1,
    ):
        out[obj_id] = (np.asarray(m.vertices), np.asarray(m.faces), info(m, **sym))
    return out


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _small_rotation(rng: np.random.Generator, deg: float) -> np.ndarray:
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    th = math.radians(rng.normal() * deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(th) * k + (1 - math.cos(th)) * (k @ k)


def build(root: Path, instances: int, seed: int) -> tuple[Path, float]:
    """Write the dataset and a results CSV; return (csv path, seconds)."""
    from pipspose.render import render_depth

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    meshes = _meshes()
    write_models_info(models_info_path(root), {o: m[2] for o, m in meshes.items()})
    for o, (v, f, _) in meshes.items():
        write_ply_model(model_path(root, o), v, f)
    n_images = math.ceil(instances / PER_IMAGE)
    d = scene_dir(root, "test", 1)
    gts, infos, cams, targets, ests = {}, {}, {}, [], []
    for im in range(n_images):
        objs = rng.integers(1, len(meshes) + 1, size=PER_IMAGE)
        depth = np.full((H, W), 1500.0)
        gts[im], infos[im] = [], []
        for obj in objs:
            R = _rotation(rng)
            t = np.array([rng.uniform(-180, 180), rng.uniform(-120, 120), rng.uniform(600, 1100)])
            gts[im].append(GtPose(int(obj), R, t))
            r = render_depth(meshes[obj][0], meshes[obj][1], K, R, t, W, H)
            depth = np.where((r > 0) & (r < depth), r, depth)
            infos[im].append(GtInfo(np.zeros(4, int), np.zeros(4, int), 1, 1, 1, 1.0))
            # Mostly good estimates; every 7th is a gross error.
            bad = rng.random() < 1 / 7
            R_e = _small_rotation(rng, 40.0 if bad else 3.0) @ R
            t_e = t + rng.normal(size=3) * (60.0 if bad else 4.0)
            ests.append(BopEstimate(1, im, int(obj), float(rng.random()), R_e, t_e, 0.1))
        cams[im] = CameraInfo(K, 1.0)
        for obj, c in zip(*np.unique(objs, return_counts=True)):
            targets.append(Target(1, im, int(obj), int(c)))
        write_depth_png(depth_path(root, "test", 1, im), depth)
    write_scene_camera(d / "scene_camera.json", cams)
    write_scene_gt(d / "scene_gt.json", gts)
    write_scene_gt_info(d / "scene_gt_info.json", infos)
    write_targets(root / "test_targets_bop19.json", targets)
    csv = root / "bench_synthetic-test.csv"
    write_bop_results(csv, ests)
    return csv, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--instances", type=int, default=1500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json-out", default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        csv, t_build = build(Path(tmp), args.instances, args.seed)
        s = evaluate_bop19(tmp, csv)
    out = {
        "instances": s.n_targets,
        "estimates": s.n_estimates,
        "image_size": [W, H],
        "build_dataset_s": t_build,
        "timings_s": s.timings,
        "ms_per_estimate": {k: 1e3 * v / max(1, s.n_estimates) for k, v in s.timings.items()},
        "renders": s.n_renders,
        "ms_per_render": 1e3 * s.timings["vsd_render"] / max(1, s.n_renders),
        "AR": s.ar,
        "AR_VSD": s.ar_vsd,
        "AR_MSSD": s.ar_mssd,
        "AR_MSPD": s.ar_mspd,
        "machine": f"{platform.processor() or platform.machine()}, {platform.python_version()}",
    }
    text = json.dumps(out, indent=1)
    print(text)
    if args.json_out:
        Path(args.json_out).write_text(text + "\n")


if __name__ == "__main__":
    main()
