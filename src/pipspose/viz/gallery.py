"""Run a trained estimator on the first test frames of a NOCS-layout dataset and collect
what the report shows of them: overlay images (estimated box green, ground truth blue)
and the 3-D scene of a few objects (observed points, PIPS-C, PIPS-S, ellipsoids, box).

Frames are taken round-robin over the synthetic benchmark's test subsets (so the gallery
shows held-out poses, novel shapes, occlusion and noise), skipping frames with no object
of a category the run trained. Each object is estimated from its back-projected mask
points exactly as ``pipspose eval synth`` does (same loader, same ``N``, same seed), so
the errors in the captions are the ones the metric tables count. The 3-D views go to
the first objects, replaced by later ones whose field was queried at PIPS-S points when
the first fell back (a barely trained sampler selects nothing).

Nothing here raises for a missing part: a category without checkpoints, a frame that
cannot be read or an estimate that fails becomes a note (a string) in the result.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipspose.errors import InputError, PipsposeError
from pipspose.viz.overlay import box_corners_camera, draw_pose_overlay
from pipspose.viz.scene3d import SceneData, canonical_cov_to_camera

__all__ = ["GalleryItem", "GalleryResult", "build_gallery", "scene_of", "test_frames"]

log = logging.getLogger(__name__)

EST_COLOUR = (0, 255, 0)
GT_COLOUR = (0, 90, 255)


@dataclass
class GalleryItem:
    """One frame: ``image (H', W', 3)`` uint8 overlay (upscaled), its caption, and per
    estimated object ``{"category", "rot_err_deg", "trans_err_cm", "query_source"}``."""

    image: np.ndarray
    caption: str
    name: str
    objects: list[dict] = field(default_factory=list)


@dataclass
class GalleryResult:
    """Overlays, 3-D scenes and notes (what could not be shown, and why)."""

    items: list[GalleryItem] = field(default_factory=list)
    scenes: list[SceneData] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def test_frames(
    data: Path, splits: Sequence[str], max_per_split: int = 200
) -> Iterator[tuple[str, Any, int]]:
    """``(split, dataset, frame index)`` round-robin over the subsets of
    ``DATA/CAMERA/<split>`` that exist (a :class:`pipspose.data.nocs.NocsDataset` each)."""
    from pipspose.data.nocs import NocsDataset

    sets = []
    for sp in splits:
        folder = data / "CAMERA" / sp
        if folder.is_dir():
            sets.append((sp, NocsDataset(folder, kind="camera")))
    for f in range(max_per_split):
        for sp, ds in sets:
            if f < len(ds.frames):
                yield sp, ds, f


def _upscale(rgb: np.ndarray, K: np.ndarray, min_width: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-neighbour upscale by an integer factor so the width reaches ``min_width``;
    ``K`` follows (pixel centres at integers: ``u' = f u + (f - 1) / 2``)."""
    f = max(1, math.ceil(min_width / rgb.shape[1]))
    if f == 1:
        return rgb, K
    big = np.repeat(np.repeat(rgb, f, axis=0), f, axis=1)
    K2 = np.array(K, dtype=np.float64)
    K2[:2, :2] *= f
    K2[:2, 2] = K2[:2, 2] * f + (f - 1) / 2
    return big, K2


@torch.no_grad()
def scene_of(
    est: Any,
    points: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    s: float,
    rgb_feats: torch.Tensor | None = None,
) -> dict:
    """The sampler's PIPS-C / PIPS-S points of one cloud and the student's camera-frame
    covariance at the points the estimator queries: ``P_S``, or its fallbacks ``P_C``
    (``#P_S < 3``) and the observed points (``#P_C < 3``), as in
    :func:`pipspose.pose.estimator.select_queries`.

    Args:
        est: a :class:`pipspose.pose.estimator.PoseEstimator`.
        points: ``(N, 3)`` observed points (metres). R ``(3, 3)``, t ``(3,)``, s: the
            estimated similarity (maps canonical covariances to the camera frame).
        rgb_feats: ``(1, N, C)`` the field's RGB input for a field that fuses RGB
            (:meth:`~pipspose.pose.estimator.PoseEstimator.sample_features`).

    Returns:
        ``{"pips_c": (C, 3), "pips_s": (S, 3), "cov_points": (M, 3), "cov": (M, 3, 3) or
        None, "cov_where": "PIPS-S" | "PIPS-C" | "observed"}`` (:class:`SceneData` keys).
    """
    from pipspose.pose.estimator import MIN_QUERIES

    dtype = next(est.field.parameters()).dtype
    device = next(est.field.parameters()).device
    pts = torch.as_tensor(points[None], dtype=dtype, device=device)
    cfg = est.config
    side = torch.full((1,), cfg.grid_side_factor * cfg.object_scale, dtype=dtype, device=device)
    if est.sampler is None:
        raise InputError("this estimator has no PIPS sampler: its PIPS points cannot be shown")
    out = est.sampler(pts, pts.mean(dim=1), side)
    pos_c = out.pos_c[0] > 0.5
    pos_s = (out.gate_hard[0] > 0.5) & pos_c
    pc, ps = out.centres[0][pos_c].to(dtype), out.centres[0][pos_s].to(dtype)
    if len(ps) >= MIN_QUERIES:
        q, where = ps, "PIPS-S"
    elif len(pc) >= MIN_QUERIES:
        q, where = pc, "PIPS-C"
    else:
        q, where = pts[0], "observed"
    fo = est.field(pts, q[None], rgb_feats)
    cov = None
    if fo.cov is not None:
        cov = canonical_cov_to_camera(fo.cov[0].double().cpu().numpy(), R, s)
    return {
        "pips_c": pc.double().cpu().numpy(),
        "pips_s": ps.double().cpu().numpy(),
        "cov_points": q.double().cpu().numpy(),
        "cov": cov,
        "cov_where": where,
    }


def _estimators(run: Path, device: str, student: str, notes: list[str]) -> dict[str, Any]:
    from pipspose.pose.estimator import PoseEstimator
    from pipspose.runs.run_folder import find_categories

    try:
        cats = find_categories(run, student)
    except PipsposeError as err:
        notes.append(f"no estimator to run: {err}")
        return {}
    ests = {}
    for c in cats:
        try:
            ests[c] = PoseEstimator.from_run(run, category=c, device=device, student=student)
        except PipsposeError as err:
            notes.append(f"category {c}: cannot load the estimator: {err}")
    return ests


def build_gallery(
    run: Path,
    data: Path,
    frames: int = 6,
    device: str = "cpu",
    student: str = "student",
    num_scenes: int = 2,
    min_width: int = 320,
    seed: int = 0,
) -> GalleryResult:
    """Overlays of the first ``frames`` test frames with a trained object, and the 3-D
    scenes of the first ``num_scenes`` objects estimated.

    Args:
        run: a run folder (``RUN/<cat>/{sampler,<student>}/checkpoint.pt``).
        data: a NOCS-layout synthetic dataset (``DATA/CAMERA/<test subset>``).
        frames: number of frames in the gallery.
        device: torch device of the estimator.
        student: the field folder (``student`` or a baseline ``field_*``).
        num_scenes: objects given a 3-D view.
        min_width: overlays are upscaled (nearest) to at least this width in pixels.
        seed: point subsampling seed (``eval synth --seed``).

    Returns:
        :class:`GalleryResult`; every problem is a note, nothing raises.
    """
    from pipspose.data.nocs import item_generator, sample_from_nocs_frame
    from pipspose.evaluation.pose_errors import rotation_errors_deg, translation_errors_cm
    from pipspose.geometry.symmetry import CLASS_NAMES
    from pipspose.runs.evaluate import TEST_SPLITS

    res = GalleryResult()
    ests = _estimators(run, device, student, res.notes)
    if not ests:
        return res
    if not any((data / "CAMERA" / sp).is_dir() for sp in TEST_SPLITS):
        res.notes.append(f"{data}: no test subset ({', '.join(TEST_SPLITS)}) under CAMERA/")
        return res
    for split, ds, f in test_frames(data, TEST_SPLITS):
        if len(res.items) >= frames:
            break
        ref = ds.frames[f]
        name = f"{split}/{ref.name}"
        try:
            frame = ds.read_frame(f)
        except PipsposeError as err:
            res.notes.append(f"{name}: frame not readable: {err}")
            continue
        objs = [i for i in frame.instances if 0 < i.cls_id < len(CLASS_NAMES)]
        objs = [i for i in objs if CLASS_NAMES[i.cls_id] in ests]
        if not objs:
            continue
        img, K = _upscale(frame.rgb, frame.K, min_width)
        captions, records = [], []
        for inst in objs:
            cat = CLASS_NAMES[inst.cls_id]
            est = ests[cat]
            # the dataset item index seeds the subsampling, as in `eval synth`
            items = ds.items
            i = items.index((f, inst.inst_id)) if (f, inst.inst_id) in items else len(items)
            try:
                s = sample_from_nocs_frame(
                    frame,
                    inst.inst_id,
                    est.config.n_points,
                    item_generator(seed, i),
                    source=f"{name}#inst{inst.inst_id}",
                )
            except PipsposeError as err:
                res.notes.append(f"{name} instance {inst.inst_id}: skipped: {err}")
                continue
            img = draw_pose_overlay(img, K, s.R, s.t, s.size, color=GT_COLOUR, axes=False)
            dtype = next(est.field.parameters()).dtype
            pts = torch.as_tensor(s.points[None], dtype=dtype, device=device)
            try:
                feats = est.sample_features([s])
                pe = est.estimate(pts, rgb_feats=feats)
            except PipsposeError as err:
                captions.append(f"{cat}: estimate failed ({err})")
                continue
            R, t = pe.R[0].cpu().numpy(), pe.t[0].cpu().numpy()
            sc, size = float(pe.s[0]), pe.size[0].cpu().numpy()
            Mp, Mg = np.eye(4), np.eye(4)
            Mp[:3, :3], Mp[:3, 3] = sc * R, t
            Mg[:3, :3], Mg[:3, 3] = s.scale * s.R, s.t
            rot = float(rotation_errors_deg(Mp, Mg, s.symmetry.axis is not None))
            tr = float(translation_errors_cm(Mp, Mg))
            img = draw_pose_overlay(img, K, R, t, size, color=EST_COLOUR, label=cat)
            src = pe.query_source[0]
            records.append(
                {"category": cat, "rot_err_deg": rot, "trans_err_cm": tr, "query_source": src}
            )
            captions.append(
                f"{cat}: rot {rot:.1f} deg, trans {tr:.1f} cm, PIPS-C {int(pe.num_pips_c[0])}, "
                f"PIPS-S {int(pe.num_pips_s[0])}, queries: {src}"
            )
            # 3-D views: the first objects, preferring ones whose field saw PIPS-S
            weak = [j for j, v in enumerate(res.scenes) if len(v.pips_s) < 3]
            if len(res.scenes) < num_scenes or (src == "pips_s" and weak):
                extra = scene_of(est, s.points.astype(np.float64), R, t, sc, feats)
                scene = SceneData(
                    observed=s.points,
                    box_est=box_corners_camera(R, t, size),
                    box_gt=box_corners_camera(s.R, s.t, s.size),
                    title=f"{name} {cat} (field queried at: {src})",
                    **extra,
                )
                if len(res.scenes) < num_scenes:
                    res.scenes.append(scene)
                else:
                    res.scenes[weak[0]] = scene
        res.items.append(GalleryItem(img, f"{name}: " + "; ".join(captions), name, records))
    if not res.items:
        res.notes.append(
            f"{data}: no test frame with an object of the trained categories {sorted(ests)}"
        )
    return res
