"""The classical registration baseline: FPFH features + RANSAC + ICP (Open3D, optional
extra ``classical``), category level with the category's mean shape, instance level
with the true CAD model.

Pipeline of one object (observed points ``P (N, 3)``, camera frame, metres; a model
point cloud ``M`` in metres, centred at its box centre):

1. voxel-downsample both at ``voxel = voxel_fraction x diagonal``, normals (radius
   2 voxels), FPFH (radius 5 voxels);
2. global registration: RANSAC on mutual FPFH matches (3-point hypotheses, edge-length
   and distance checkers, inlier distance 1.5 voxels), seeded. This step is ours
   (:func:`ransac_rigid`, numpy), not Open3D's
   ``registration_ransac_based_on_feature_matching``: that one is not reproducible
   even with ``o3d.utility.random.seed`` (isl-org/Open3D#7475; measured here: two
   calls in one process gave rotation medians of 145 and 162 deg on the same 20
   objects);
3. refinement: point-to-point ICP (inlier distance 1 voxel) from the RANSAC pose.

The result is a rigid ``T`` with ``x_cam = T (s x)``, written as the learned estimator's
record (:class:`pipspose.runs.evaluate.ObjectResult`, ``M_pred = [s R_T | t_T]``),
so the same metric code scores both.

**Scale at category level** (the model's size is unknown): the mean shape (canonical,
diagonal 1) is scaled to the category's mean training diagonal, the same prior the
learned estimator's grid uses; a scale search over ``scale_factors`` keeps the scale
whose ICP result explains the most observed points (fitness, to 0.01), then has the
smallest observed-to-model RMSE. **Mean shape**: the medoid of
the category's training meshes (the one with the smallest mean Chamfer distance to the
others), since the synthetic set ships no SPD-style mean shape.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipspose.data.nocs import read_nocs_model
from pipspose.data.sdf import chamfer_distance, sample_surface
from pipspose.errors import DataFormatError, InputError
from pipspose.experiments.common import base_config
from pipspose.geometry.similarity import umeyama_batched
from pipspose.runs.evaluate import ObjectResult, default_splits, summarize_results, synth_samples
from pipspose.training.data import load_training_set

__all__ = [
    "ClassicalConfig",
    "category_mean_shape",
    "evaluate_classical",
    "register",
    "require_open3d",
    "estimate_classical",
    "feature_matches",
    "ransac_rigid",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ClassicalConfig:
    """Settings of the FPFH + RANSAC + ICP baseline (fractions of the diagonal)."""

    voxel_fraction: float = 0.05
    ransac_iters: int = 100_000
    ransac_confidence: float = 0.999
    icp_iters: int = 50
    icp_starts: int = 1
    """ICP runs from this many of the best RANSAC poses; the best ICP fitness wins (on
    the cpu test set 5 and 10 starts did not help: rotation median 175 / 172 deg vs
    170 with one)."""
    model_points: int = 2048
    """Surface samples of the model before downsampling."""
    scale_factors: tuple[float, ...] = (0.9, 1.0, 1.1)
    """Category level: scales tried around the category mean diagonal."""
    seed: int = 0


def require_open3d() -> Any:
    """The ``open3d`` module, or :class:`ImportError` with the install line."""
    try:
        import open3d as o3d
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            f"open3d is not installed ({err}): pip install 'pipspose[classical]'"
        ) from None
    return o3d


def _cloud(o3d: Any, pts: np.ndarray, voxel: float) -> tuple[Any, Any]:
    reg = o3d.pipelines.registration
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pts, np.float64)))
    pc = pc.voxel_down_sample(voxel)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    fpfh = reg.compute_fpfh_feature(
        pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
    )
    return pc, fpfh


def register(
    model: np.ndarray,
    observed: np.ndarray,
    diagonal: float,
    cfg: ClassicalConfig = ClassicalConfig(),
) -> tuple[np.ndarray, float, float]:
    """Rigid pose of ``model`` in the observation.

    Args:
        model: ``(M, 3)`` model points, metres. observed: ``(N, 3)`` camera frame, metres.
        diagonal: the object's diagonal in metres (sets the voxel size).
    Returns:
        ``T (4, 4)`` with ``observed ~ T model``, the ICP fitness (fraction of the
        observed points with a model point within one voxel) and its inlier RMSE (m).
    """
    o3d = require_open3d()
    reg = o3d.pipelines.registration
    if len(observed) < 3 or len(model) < 3:
        raise InputError(f"need >= 3 points, got model {len(model)}, observed {len(observed)}")
    voxel = cfg.voxel_fraction * float(diagonal)
    src, src_f = _cloud(o3d, model, voxel)
    dst, dst_f = _cloud(o3d, observed, voxel)
    dist = 1.5 * voxel
    i, j = feature_matches(np.asarray(src_f.data).T, np.asarray(dst_f.data).T)
    starts = ransac_rigid(
        np.asarray(src.points)[i],
        np.asarray(dst.points)[j],
        dist,
        np.random.default_rng(cfg.seed),
        cfg.ransac_iters,
        cfg.ransac_confidence,
        keep=cfg.icp_starts,
    )
    # ICP from the observation to the model (every observed point should lie on it),
    # from each kept RANSAC pose; the most observed points explained wins.
    icp = max(
        (_icp(reg, dst, src, voxel, np.linalg.inv(T0), cfg.icp_iters) for T0 in starts),
        key=lambda r: (round(float(r.fitness), 2), -float(r.inlier_rmse)),
    )
    T = np.linalg.inv(np.asarray(icp.transformation))
    rmse = float(icp.inlier_rmse) if icp.fitness > 0 else float("inf")
    return T, float(icp.fitness), rmse


def _icp(reg: Any, dst: Any, src: Any, voxel: float, init: np.ndarray, iters: int) -> Any:
    return reg.registration_icp(
        dst, src, voxel, init,
        reg.TransformationEstimationPointToPoint(False),
        reg.ICPConvergenceCriteria(max_iteration=iters),
    )  # fmt: skip


def feature_matches(
    src_f: np.ndarray, dst_f: np.ndarray, min_mutual: int = 30
) -> tuple[np.ndarray, np.ndarray]:
    """Correspondences ``(i, j)`` between feature rows ``src_f (Ns, F)`` and ``dst_f
    (Nd, F)``: the mutual nearest neighbours, or every source point's nearest target
    point when fewer than ``min_mutual`` are mutual (as Open3D's mutual filter does)."""
    from scipy.spatial import cKDTree

    if len(src_f) == 0 or len(dst_f) == 0:
        raise InputError(f"no features to match ({len(src_f)} source, {len(dst_f)} target)")
    fwd = cKDTree(dst_f).query(src_f)[1]  # (Ns,) nearest target of each source point
    back = cKDTree(src_f).query(dst_f)[1]  # (Nd,)
    i = np.arange(len(src_f))
    mutual = back[fwd] == i
    if int(mutual.sum()) >= min_mutual:
        return i[mutual], fwd[mutual]
    return i, fwd


def ransac_rigid(
    src: np.ndarray,
    dst: np.ndarray,
    dist: float,
    rng: np.random.Generator,
    iters: int = 100_000,
    confidence: float = 0.999,
    edge_ratio: float = 0.9,
    keep: int = 1,
    chunk: int = 10_000,
) -> np.ndarray:
    """Rigid poses ``T (k, 4, 4)``, ``dst ~ T src``, from putative matches ``src, dst
    (C, 3)``, best first (``k <= keep``).

    Hypotheses are 3 random matches whose pairwise edge lengths agree to ``edge_ratio``
    and that each land within ``dist`` after the fit (Open3D's edge-length and distance
    checkers); a hypothesis scores the matches within ``dist`` (ties: the smaller
    inlier residual sum). The ``keep`` best are refitted on their inliers. Stops after
    ``iters`` hypotheses, or once ``confidence`` is reached for the best inlier ratio
    ``w`` (``log(1 - confidence) / log(1 - w^3)`` hypotheses). Deterministic for
    ``rng``'s state. ``[identity]`` if no hypothesis passes the checks.
    """
    C = len(src)
    if C < 3:
        return np.eye(4)[None]
    S, D = torch.as_tensor(src, dtype=torch.float64), torch.as_tensor(dst, dtype=torch.float64)
    pool: list[tuple[tuple[int, float], torch.Tensor, torch.Tensor]] = []
    needed, done = iters, 0
    while done < min(iters, needed):
        n = min(chunk, iters - done)
        done += n
        idx = torch.as_tensor(rng.integers(0, C, size=(n, 3)))
        a, b = S[idx], D[idx]  # (n, 3, 3)
        ok = (idx[:, 0] != idx[:, 1]) & (idx[:, 1] != idx[:, 2]) & (idx[:, 0] != idx[:, 2])
        for p, q in ((0, 1), (1, 2), (0, 2)):
            la, lb = (a[:, p] - a[:, q]).norm(dim=-1), (b[:, p] - b[:, q]).norm(dim=-1)
            ok &= (la >= edge_ratio * lb) & (lb >= edge_ratio * la)
        if not bool(ok.any()):
            continue
        fit = umeyama_batched(a[ok], b[ok], torch.ones(int(ok.sum()), 3, dtype=S.dtype), False)
        tf = fit.transform
        ok3 = (tf.apply(a[ok]) - b[ok]).norm(dim=-1).lt(dist).all(-1)
        ok3 &= ~(fit.src_degenerate | fit.cross_degenerate)
        if not bool(ok3.any()):
            continue
        R, t = tf.R[ok3], tf.t[ok3]
        res = ((S @ R.transpose(1, 2)) + t[:, None] - D).norm(dim=-1)  # (h, C)
        inl = res < dist
        count = inl.sum(-1)
        score = torch.where(inl, res, torch.zeros_like(res)).sum(-1)
        order = torch.argsort(count.double() * 1e6 - score, descending=True)[:keep]
        pool += [((int(count[k]), -float(score[k])), R[k], t[k]) for k in order.tolist()]
        pool = sorted(pool, key=lambda e: e[0], reverse=True)[:keep]
        w = pool[0][0][0] / C
        needed = 0 if w >= 1 else int(np.ceil(np.log(1 - confidence) / np.log(1 - w**3)))
    if not pool:
        return np.eye(4)[None]
    out = np.tile(np.eye(4), (len(pool), 1, 1))
    for n, (_key, R, t) in enumerate(pool):
        inl = ((S @ R.T) + t - D).norm(dim=-1) < dist
        m = int(inl.sum())
        ref = umeyama_batched(S[inl][None], D[inl][None], torch.ones(1, m, dtype=S.dtype), False)
        if m >= 3 and not bool(ref.src_degenerate[0] | ref.cross_degenerate[0]):
            R, t = ref.transform.R[0], ref.transform.t[0]
        out[n, :3, :3], out[n, :3, 3] = R.numpy(), t.numpy()
    return out


def category_mean_shape(
    data: Path, category: str, n: int = 2048, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """The medoid training mesh of a category, as ``(surface points (n, 3), extents
    (3,))`` in canonical units (diagonal 1)."""
    info = Path(data) / "synth_info.json"
    try:
        synset = json.loads(info.read_text())["classes"][category]["synset"]
    except (OSError, KeyError, json.JSONDecodeError) as err:
        raise DataFormatError(info, f"no synset for category {category!r} ({err})") from None
    paths = sorted((Path(data) / "obj_models" / "train" / synset).glob("*/model.obj"))
    if not paths:
        raise DataFormatError(Path(data) / "obj_models" / "train", f"no {category} meshes")
    models = [read_nocs_model(p, style="camera") for p in paths]
    clouds = [sample_surface(m.vertices, m.faces, 1024, seed) for m in models]
    cost = [np.mean([chamfer_distance(a, b) for b in clouds]) for a in clouds]
    best = models[int(np.argmin(cost))]
    ext = best.vertices.max(0) - best.vertices.min(0)
    return sample_surface(best.vertices, best.faces, n, seed), ext / np.linalg.norm(ext)


def _record(
    sample: Any, split: str, M: np.ndarray, extents: np.ndarray, fitness: float, secs: float
) -> Any:
    return ObjectResult(sample, split, M, np.asarray(extents, np.float64), np.eye(6), 0, 0,
                        "classical", float(fitness), (0.0, 0.0, secs))  # fmt: skip


def estimate_classical(
    sample: Any,
    split: str,
    model_canonical: np.ndarray,
    extents: np.ndarray,
    diagonal: float,
    scales: tuple[float, ...],
    cfg: ClassicalConfig = ClassicalConfig(),
) -> Any:
    """One object's :class:`~pipspose.runs.evaluate.ObjectResult`: the best of the
    registrations of ``model_canonical (M, 3) x diagonal x factor`` over ``scales``."""
    t0 = time.perf_counter()
    best: tuple[tuple[float, float], np.ndarray, float, float] | None = None
    for f in scales:
        s = diagonal * f
        T, fit, rmse = register(model_canonical * s, sample.points, s, cfg)
        key = (round(fit, 2), -rmse)  # most observed points explained, then tightest
        if best is None or key > best[0]:
            best = (key, T, s, fit)
    assert best is not None
    _key, T, s, fit = best
    M = np.eye(4)
    M[:3, :3] = s * T[:3, :3]
    M[:3, 3] = T[:3, 3]
    return _record(sample, split, M, extents, fit, time.perf_counter() - t0)


def evaluate_classical(ctx: Any, data: Path, splits: list[str] | None = None) -> dict[str, Any]:
    """``{"all": summary, "per_split": {...}}`` (``experiments.common.evaluate``'s
    format) of the category-level baseline on the NOCS-layout synthetic test subsets,
    for the context's categories (default: the run preset's)."""
    require_open3d()
    cfg = base_config(ctx, data, ctx.seeds[0])
    cats = list(ctx.categories or cfg.categories)
    shapes, diags = {}, {}
    for c in cats:
        shapes[c] = category_mean_shape(data, c)
        diags[c] = load_training_set(data, cfg.train_split, c, cfg.n_points,
                                     torch.Generator().manual_seed(0)).diagonal  # fmt: skip
    ccfg = ClassicalConfig(seed=ctx.seeds[0])
    results = []
    for split, s in synth_samples(Path(data), default_splits(Path(data), splits), cfg.n_points):
        if s.category not in shapes:
            continue
        pts, ext = shapes[s.category]
        results.append(estimate_classical(s, split, pts, ext, diags[s.category],
                                          ccfg.scale_factors, ccfg))  # fmt: skip
    names = sorted({r.split for r in results})
    return {
        "all": summarize_results(results),
        "per_split": {sp: summarize_results([r for r in results if r.split == sp]) for sp in names},
    }
