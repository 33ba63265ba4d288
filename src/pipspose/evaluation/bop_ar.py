"""BOP19 average recall (AR) of a results CSV on a BOP dataset folder.

The protocol of ``bop_toolkit``'s ``scripts/eval_bop19_pose.py`` (METRICS.md, "Instance
level"), reproduced step by step:

1. **Targets** from ``test_targets_bop19.json`` (or, without it, every GT instance with
   ``visib_fract >= 0.1``). Per image and object the ``inst_count`` most visible GT
   instances are *valid* (``visib_gt_min = -1`` in the toolkit); the number of targets
   is the number of valid GTs, pooled over the dataset.
2. Per image and object, the top ``inst_count`` estimates by score (ties keep file order)
   are compared with every GT of that object: VSD (10 taus), MSSD, MSPD, with the gates.
3. **Matching**, per error, threshold (and tau): in score order, each estimate takes the
   unmatched valid GT with the smallest error strictly below the threshold.
4. **Recall** = matched / targets; AR_VSD is the mean of the 10x10 (tau, theta) recalls,
   AR_MSSD and AR_MSPD the means of their 10 recalls (MSSD as a fraction of the diameter,
   MSPD after ``* 640 / width``); AR is the mean of the three.
"""

from __future__ import annotations

import logging
import os
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipspose.data.bop_io import (
    GtInfo,
    GtPose,
    Target,
    depth_path,
    list_scene_ids,
    model_path,
    models_info_path,
    read_depth_png,
    read_models_info,
    read_ply_model,
    read_scene_camera,
    read_scene_gt,
    read_scene_gt_info,
    read_targets,
    scene_dir,
)
from pipspose.data.bop_targets import valid_gt_mask
from pipspose.data.layout import no_bop_scenes
from pipspose.errors import DataFormatError, DegenerateInputError
from pipspose.evaluation.bop_errors import (
    VSD_DELTA,
    VSD_TAUS,
    DepthRenderer,
    MeshDepthRenderer,
    mspd,
    mssd,
    sphere_projections_overlap,
    spheres_overlap,
    vsd,
)
from pipspose.evaluation.bop_results import BopEstimate, average_time_per_image, read_bop_results
from pipspose.geometry.symmetry import SymmetryTransforms, bop_symmetry_transforms

__all__ = [
    "VSD_THRESHOLDS",
    "MSSD_THRESHOLDS",
    "MSPD_THRESHOLDS",
    "VISIB_FRACT_MIN",
    "ErrorGroup",
    "BopScores",
    "targets_from_gt_info",
    "valid_gt_mask",
    "match_group",
    "score_groups",
    "evaluate_bop19",
]

log = logging.getLogger(__name__)

#: VSD correctness thresholds theta (toolkit: ``np.arange(0.05, 0.51, 0.05)``).
VSD_THRESHOLDS: np.ndarray = np.arange(0.05, 0.51, 0.05)
#: MSSD thresholds as fractions of the object diameter.
MSSD_THRESHOLDS: np.ndarray = np.arange(0.05, 0.51, 0.05)
#: MSPD thresholds in pixels at a 640-pixel-wide image.
MSPD_THRESHOLDS: np.ndarray = np.arange(5, 51, 5).astype(np.float64)
#: Least visible fraction of a target when the targets are built from ``scene_gt_info``.
VISIB_FRACT_MIN = 0.1


@dataclass
class ErrorGroup:
    """The errors of one (scene, image, object): ``E`` estimates (score order) x ``G`` GTs.

    Attributes:
        vsd: ``(E, G, T)`` per tau. mssd: ``(E, G)`` divided by the diameter.
        mspd: ``(E, G)`` multiplied by ``640 / width``. valid: ``(G,)`` bool.
        scores: ``(E,)`` descending. gt_ids: ``(G,)`` indices into the image's GT list.
    """

    scene_id: int
    im_id: int
    obj_id: int
    scores: np.ndarray
    gt_ids: np.ndarray
    valid: np.ndarray
    vsd: np.ndarray
    mssd: np.ndarray
    mspd: np.ndarray


@dataclass
class BopScores:
    """BOP19 scores. Recalls are fractions in [0, 1].

    Attributes:
        recalls_vsd: ``(T, Θ)`` recall per misalignment tolerance tau (rows) and
            correctness threshold theta (columns).
        recalls_mssd, recalls_mspd: ``(10,)`` per threshold.
        n_targets: valid GT instances (the recall's denominator).
        n_estimates: estimates evaluated (top ``inst_count`` per target);
            n_ignored: estimates of no target, or beyond ``inst_count``.
        timings: seconds per stage (``vsd_render``, ``vsd_score``, ``mssd``, ``mspd``,
            ``matching``, ``io_other``, ``total``).
        n_renders: depth renders done (-1 when the renderer does not count them).
    """

    ar: float
    ar_vsd: float
    ar_mssd: float
    ar_mspd: float
    recalls_vsd: np.ndarray
    recalls_mssd: np.ndarray
    recalls_mspd: np.ndarray
    n_targets: int
    n_estimates: int
    n_ignored: int = 0
    average_time_per_image: float = -1.0
    timings: dict[str, float] = field(default_factory=dict)
    n_renders: int = -1

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, thresholds included."""
        return {
            "AR": self.ar,
            "AR_VSD": self.ar_vsd,
            "AR_MSSD": self.ar_mssd,
            "AR_MSPD": self.ar_mspd,
            "vsd_delta_mm": VSD_DELTA,
            "vsd_taus": VSD_TAUS.tolist(),
            "vsd_thresholds": VSD_THRESHOLDS.tolist(),
            "mssd_thresholds_diameter": MSSD_THRESHOLDS.tolist(),
            "mspd_thresholds_px": MSPD_THRESHOLDS.tolist(),
            "recalls_vsd": self.recalls_vsd.tolist(),
            "recalls_mssd": self.recalls_mssd.tolist(),
            "recalls_mspd": self.recalls_mspd.tolist(),
            "n_targets": self.n_targets,
            "n_estimates": self.n_estimates,
            "n_ignored": self.n_ignored,
            "average_time_per_image": self.average_time_per_image,
            "timings_s": dict(self.timings),
            "n_renders": self.n_renders,
        }


def targets_from_gt_info(
    gt_info: dict[int, dict[int, list[GtInfo]]],
    gt_obj_ids: dict[int, dict[int, list[int]]],
    visib_fract_min: float = VISIB_FRACT_MIN,
) -> list[Target]:
    """Targets built as ``test_targets_bop19.json`` is: per image and object, the number
    of instances with ``visib_fract >= visib_fract_min``.

    Args:
        gt_info: ``{scene_id: {im_id: [GtInfo]}}``.
        gt_obj_ids: ``{scene_id: {im_id: [obj_id per gt]}}``, same order.
    """
    out = []
    for scene_id in sorted(gt_info):
        for im_id in sorted(gt_info[scene_id]):
            counts: dict[int, int] = defaultdict(int)
            for info, obj in zip(gt_info[scene_id][im_id], gt_obj_ids[scene_id][im_id]):
                if info.visib_fract >= visib_fract_min:
                    counts[obj] += 1
            out += [Target(scene_id, im_id, o, c) for o, c in sorted(counts.items())]
    return out


def match_group(errors: np.ndarray, thresholds: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Greedy BOP matching of one group, for ``M`` error/threshold settings at once.

    Args:
        errors: ``(M, E, G)``, estimates in descending score order.
        thresholds: ``(M,)``; a match needs an error strictly below.
        valid: ``(G,)`` bool; invalid GTs are never matched.
    Returns:
        ``(M, E)`` int: the matched GT column per estimate, -1 if none.

    >>> e = np.array([[[0.1, 0.05], [0.02, 0.3]]])  # est 0 prefers gt 1; est 1 takes gt 0
    >>> match_group(e, np.array([0.2]), np.array([True, True]))
    array([[1, 0]])
    """
    M, E, G = errors.shape
    free = np.broadcast_to(np.asarray(valid, dtype=bool), (M, G)).copy()
    out = np.full((M, E), -1, dtype=np.int64)
    rows = np.arange(M)
    for e in range(E):
        cand = np.where(free & (errors[:, e] < thresholds[:, None]), errors[:, e], np.inf)
        best = np.argmin(cand, axis=1)  # first smallest, as the toolkit's strict "<" scan
        hit = np.isfinite(cand[rows, best])
        out[hit, e] = best[hit]
        free[rows[hit], best[hit]] = False
    return out


def score_groups(groups: Sequence[ErrorGroup], n_targets: int) -> BopScores:
    """Recalls and AR from pre-computed error groups (steps 3 and 4 of the module doc)."""
    if n_targets <= 0:
        raise DegenerateInputError(
            f"n_targets must be > 0 (no valid ground-truth targets: recall undefined), "
            f"got {n_targets}"
        )
    T, Th = len(VSD_TAUS), len(VSD_THRESHOLDS)
    tp_vsd = np.zeros(T * Th)
    tp_mssd = np.zeros(len(MSSD_THRESHOLDS))
    tp_mspd = np.zeros(len(MSPD_THRESHOLDS))
    th_vsd = np.tile(VSD_THRESHOLDS, T)  # setting m = tau_index * Th + theta_index
    for g in groups:
        if g.scores.size == 0 or g.gt_ids.size == 0:
            continue
        ev = np.repeat(np.moveaxis(g.vsd, 2, 0), Th, axis=0)  # (T*Th, E, G)
        tp_vsd += (match_group(ev, th_vsd, g.valid) >= 0).sum(axis=1)
        em = np.broadcast_to(g.mssd, (len(MSSD_THRESHOLDS), *g.mssd.shape))
        tp_mssd += (match_group(em, MSSD_THRESHOLDS, g.valid) >= 0).sum(axis=1)
        ep = np.broadcast_to(g.mspd, (len(MSPD_THRESHOLDS), *g.mspd.shape))
        tp_mspd += (match_group(ep, MSPD_THRESHOLDS, g.valid) >= 0).sum(axis=1)
    r_vsd = (tp_vsd / float(n_targets)).reshape(T, Th)
    r_mssd = tp_mssd / float(n_targets)
    r_mspd = tp_mspd / float(n_targets)
    ar_vsd, ar_mssd, ar_mspd = float(r_vsd.mean()), float(r_mssd.mean()), float(r_mspd.mean())
    return BopScores(
        ar=float(np.mean([ar_vsd, ar_mssd, ar_mspd])),
        ar_vsd=ar_vsd,
        ar_mssd=ar_mssd,
        ar_mspd=ar_mspd,
        recalls_vsd=r_vsd,
        recalls_mssd=r_mssd,
        recalls_mspd=r_mspd,
        n_targets=int(n_targets),
        n_estimates=int(sum(g.scores.size for g in groups)),
    )


class _TimedRenderer:
    def __init__(self, inner: DepthRenderer) -> None:
        self.inner, self.seconds = inner, 0.0

    def __call__(
        self, obj_id: int, R: np.ndarray, t: np.ndarray, K: np.ndarray, width: int, height: int
    ) -> np.ndarray:
        t0 = time.perf_counter()
        out = self.inner(obj_id, R, t, K, width, height)
        self.seconds += time.perf_counter() - t0
        return out


def _errors(
    ests: Sequence[BopEstimate],
    gts: Sequence[GtPose],
    K: np.ndarray,
    depth: np.ndarray,
    diameter: float,
    pts: np.ndarray,
    syms: SymmetryTransforms,
    renderer: DepthRenderer,
    obj_id: int,
    width: int,
    clock: dict[str, float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(E, G, T)`` VSD, ``(E, G)`` MSSD / diameter and ``(E, G)`` MSPD * 640 / width,
    with the gates; ``clock`` accumulates the seconds spent in each error."""
    E, G = len(ests), len(gts)
    ev = np.ones((E, G, len(VSD_TAUS)))
    em = np.full((E, G), np.inf)
    ep = np.zeros((E, G))
    factor = 640.0 / width
    for i, est in enumerate(ests):
        for j, gt in enumerate(gts):
            t0 = time.perf_counter()
            if sphere_projections_overlap(est.t, gt.t, 0.5 * diameter):
                ev[i, j] = vsd(est.R, est.t, gt.R, gt.t, depth, K, diameter, renderer, obj_id)
            t1 = time.perf_counter()
            if spheres_overlap(est.t, gt.t, diameter):
                # Normalised as the toolkit's scorer does it: e / diameter.
                em[i, j] = mssd(est.R, est.t, gt.R, gt.t, pts, syms) / float(diameter)
            t2 = time.perf_counter()
            ep[i, j] = factor * mspd(est.R, est.t, gt.R, gt.t, K, pts, syms)
            t3 = time.perf_counter()
            clock["vsd"] += t1 - t0
            clock["mssd"] += t2 - t1
            clock["mspd"] += t3 - t2
    return ev, em, ep


def evaluate_bop19(
    dataset_dir: str | os.PathLike[str],
    results: str | os.PathLike[str] | Sequence[BopEstimate],
    targets: str | os.PathLike[str] | None = None,
    split: str = "test",
    renderer: DepthRenderer | None = None,
    progress: bool = False,
) -> BopScores:
    """BOP19 AR of ``results`` on the BOP dataset at ``dataset_dir``.

    Args:
        dataset_dir: holds ``models_eval/`` (``models_info.json`` and the PLY models) and
            ``<split>/<scene_id:06d>/`` (``scene_gt.json``, ``scene_gt_info.json``,
            ``scene_camera.json``, ``depth/``).
        results: a BOP19 results CSV or the estimates themselves.
        targets: targets JSON; default ``<dataset>/test_targets_bop19.json``, and if
            that is absent, every GT with ``visib_fract >= 0.1``.
        split: the split folder (``test``; e.g. ``test_primesense`` for T-LESS).
        renderer: depth renderer for VSD; default renders ``models_eval`` meshes with
            :func:`pipspose.render.render_depth` (cached per pose).
        progress: show a progress bar over images.
    """
    from tqdm import tqdm

    root = Path(dataset_dir)
    if not root.is_dir():
        raise DataFormatError(root, "dataset folder not found")
    if not (root / split).is_dir() or not list_scene_ids(root, split):
        raise no_bop_scenes(root, split)
    t_start = time.perf_counter()
    info_path = models_info_path(root)
    models_info = read_models_info(info_path)
    ests = (
        list(results) if not isinstance(results, str | os.PathLike) else read_bop_results(results)
    )

    if targets is None and (root / "test_targets_bop19.json").is_file():
        targets = root / "test_targets_bop19.json"
    scene_cache: dict[int, tuple[Any, Any, Any]] = {}

    def scene(sid: int) -> tuple[Any, Any, Any]:
        if sid not in scene_cache:
            d = scene_dir(root, split, sid)
            scene_cache[sid] = (
                read_scene_gt(d / "scene_gt.json"),
                read_scene_gt_info(d / "scene_gt_info.json"),
                read_scene_camera(d / "scene_camera.json"),
            )
        return scene_cache[sid]

    if targets is not None:
        target_list = read_targets(targets)
        target_src = str(targets)
    else:
        sids = list_scene_ids(root, split)
        info = {s: scene(s)[1] for s in sids}
        objs = {s: {i: [g.obj_id for g in gts] for i, gts in scene(s)[0].items()} for s in sids}
        target_list = targets_from_gt_info(info, objs)
        target_src = f"{root / split}/*/scene_gt_info.json (visib_fract >= {VISIB_FRACT_MIN})"
    log.info("%d target entries from %s", len(target_list), target_src)

    by_image: dict[tuple[int, int], dict[int, int]] = defaultdict(dict)
    for tg in target_list:
        if tg.obj_id not in models_info:
            raise DataFormatError(info_path, f"object {tg.obj_id} of the targets is missing")
        by_image[(tg.scene_id, tg.im_id)][tg.obj_id] = tg.inst_count
    ests_by: dict[tuple[int, int, int], list[BopEstimate]] = defaultdict(list)
    for e in ests:
        ests_by[(e.scene_id, e.im_id, e.obj_id)].append(e)

    syms = {
        o: bop_symmetry_transforms(mi.to_dict(), source=str(info_path))
        for o, mi in models_info.items()
    }
    needed = sorted({o for objs_ in by_image.values() for o in objs_})
    pts = {o: read_ply_model(model_path(root, o)) for o in needed}
    if renderer is None:
        renderer = MeshDepthRenderer({o: (m.vertices, m.faces) for o, m in pts.items()})
    timed = _TimedRenderer(renderer)
    clock = {"vsd": 0.0, "mssd": 0.0, "mspd": 0.0}

    groups: list[ErrorGroup] = []
    n_targets = n_used = 0
    images = sorted(by_image.items())
    for (sid, im_id), objs_in in tqdm(images, disable=not progress, desc="BOP", unit="image"):
        scene_gt, scene_info, scene_cam = scene(sid)
        d = scene_dir(root, split, sid)
        for name, table in (
            ("scene_gt", scene_gt),
            ("scene_gt_info", scene_info),
            ("scene_camera", scene_cam),
        ):
            if im_id not in table:
                raise DataFormatError(d / f"{name}.json", f"image {im_id} of the targets missing")
        gts, infos, cam = scene_gt[im_id], scene_info[im_id], scene_cam[im_id]
        if len(gts) != len(infos):
            raise DataFormatError(
                d / "scene_gt_info.json",
                f"image {im_id}: {len(infos)} entries, scene_gt.json has {len(gts)}",
            )
        valid = valid_gt_mask([g.obj_id for g in gts], [i.visib_fract for i in infos], objs_in)
        n_targets += int(valid.sum())
        # As the toolkit loads it: float32 PNG values times depth_scale, in float32.
        raw = read_depth_png(depth_path(root, split, sid, im_id)).astype(np.float32)
        depth = raw * np.float32(cam.depth_scale)
        width = depth.shape[1]
        for obj_id, count in sorted(objs_in.items()):
            # Stable sort: equal scores keep their order in the results file.
            cands = ests_by.get((sid, im_id, obj_id), [])
            mine = sorted(cands, key=lambda e: e.score, reverse=True)[:count]
            n_used += len(mine)
            gids = np.array([g for g, gt in enumerate(gts) if gt.obj_id == obj_id], dtype=int)
            ev, em, ep = _errors(
                mine,
                [gts[g] for g in gids],
                cam.K,
                depth,
                models_info[obj_id].diameter,
                pts[obj_id].vertices,
                syms[obj_id],
                timed,
                obj_id,
                width,
                clock,
            )
            scores_e = np.array([e.score for e in mine])
            groups.append(ErrorGroup(sid, im_id, obj_id, scores_e, gids, valid[gids], ev, em, ep))
    t_match = time.perf_counter()
    scores = score_groups(groups, n_targets)
    scores.n_ignored = len(ests) - n_used
    scores.average_time_per_image = average_time_per_image(ests)
    scores.n_renders = int(getattr(renderer, "renders", -1))
    scores.timings = {
        "total": time.perf_counter() - t_start,
        "vsd_render": timed.seconds,
        "vsd_score": clock["vsd"] - timed.seconds,
        "mssd": clock["mssd"],
        "mspd": clock["mspd"],
        "matching": time.perf_counter() - t_match,
    }
    scores.timings["io_other"] = scores.timings["total"] - sum(
        scores.timings[k] for k in ("vsd_render", "vsd_score", "mssd", "mspd", "matching")
    )
    return scores
