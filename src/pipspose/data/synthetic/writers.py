"""Write generated frames and models in the NOCS and BOP layouts (FORMATS.md).

``nocs``: ``CAMERA/<split>/<folder:05d>/<frame:04d>_*`` (10 frames a folder, CAMERA depth
and meta encoding), models in ``obj_models/<pool>/<synset>/<model>/model.obj``.
``bop``: ``<split>/<scene:06d>/{rgb,depth,mask,mask_visib}``, ``models{,_eval}/obj_*.ply``,
and the dataset-level scene JSONs, ``models_info.json`` and BOP19 targets, rebuilt from
the per-frame records by :func:`finalise_bop`. Every file is written atomically.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from PIL import Image

from pipspose.data import bop_io
from pipspose.data.nocs_io import (
    NocsFrame,
    NocsInstance,
    frame_paths,
    write_nocs_frame,
    write_nocs_model,
)
from pipspose.data.synthetic import scenes, shapes
from pipspose.data.synthetic.instances import Instance, instance_mesh
from pipspose.data.synthetic.presets import SPLITS
from pipspose.utils.atomic import atomic_write_bytes

__all__ = [
    "BOP_DEPTH_SCALE",
    "BOP_FRAMES_PER_SCENE",
    "finalise_bop",
    "models_info",
    "write_bop_frame",
    "write_models",
    "write_nocs_frame_of",
]

BOP_DEPTH_SCALE = 0.1  # 0.1 mm per PNG unit: keeps sub-mm noise, max 6.5 m
BOP_FRAMES_PER_SCENE = 1000


def _png(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def _handle_visibility(inst: Instance, fraction: float) -> int:
    return int(fraction > scenes.HANDLE_VISIBLE_FRACTION) if inst.category == "mug" else 1


def write_nocs_frame_of(
    out: Path, split: str, index: int, picks: Sequence[Instance], sc: scenes.Scene
) -> list[Path]:
    """Write scene ``sc`` (objects ``picks``) as NOCS frame ``index`` of ``split``; returns
    the files written."""
    folder = out / "CAMERA" / split / f"{index // 10:05d}"
    mask = np.where(sc.instance >= 0, sc.instance + 1, 255).astype(np.uint8)
    depth_mm = np.clip(np.rint(sc.depth_m * 1000.0), 0, 65535).astype(np.uint16)
    insts = [
        NocsInstance(
            k + 1,
            shapes.CLASS_IDS[i.category],
            f"{shapes.SYNSETS[i.category]}/{i.model_name}",
            sc.RT[k],
            np.asarray(instance_mesh(i).extents, dtype=np.float64),
            _handle_visibility(i, float(sc.handle_fraction[k])),
        )
        for k, i in enumerate(picks)
    ]
    coord = np.where((mask == 255)[..., None], 0.0, sc.coord).astype(np.float32)
    write_nocs_frame(
        folder,
        index % 10,
        NocsFrame(sc.rgb, depth_mm, mask, coord, insts, sc.K),
        depth_encoding="camera",
    )
    return list(frame_paths(folder, index % 10).values())


def _bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return [-1, -1, 0, 0]  # the BOP toolkit's box of an empty mask
    return [
        int(xs.min()),
        int(ys.min()),
        int(xs.max() - xs.min() + 1),
        int(ys.max() - ys.min() + 1),
    ]


def write_bop_frame(
    out: Path, split: str, index: int, picks: Sequence[Instance], sc: scenes.Scene
) -> tuple[list[Path], dict[str, Any]]:
    """Write the images of scene ``sc`` as BOP image ``index`` of ``split``.

    Returns:
        The files written and the frame's ``bop`` record (``scene_id``, ``im_id``, ``K``,
        ``gt``, ``gt_info``) from which :func:`finalise_bop` builds the scene JSONs.
    """
    scene_id, im_id = divmod(index, BOP_FRAMES_PER_SCENE)
    d = out / split / f"{scene_id:06d}"
    paths = [d / "rgb" / f"{im_id:06d}.png", d / "depth" / f"{im_id:06d}.png"]
    atomic_write_bytes(paths[0], _png(sc.rgb))
    bop_io.write_depth_png(paths[1], sc.depth_m * 1000.0, BOP_DEPTH_SCALE)
    gt, gt_info = [], []
    for k, inst in enumerate(picks):
        visib = sc.instance == k
        for sub, m in (("mask", sc.amodal[k]), ("mask_visib", visib)):
            paths.append(d / sub / f"{im_id:06d}_{k:06d}.png")
            atomic_write_bytes(paths[-1], _png((m * 255).astype(np.uint8)))
        s = inst.size_m  # the BOP model is stored at its metric size: the pose has no scale
        gt.append(
            {
                "obj_id": inst.obj_id,
                "R": (sc.RT[k, :3, :3] / s).tolist(),
                "t": (sc.RT[k, :3, 3] * 1000.0).tolist(),
            }
        )
        n_all = int(sc.amodal[k].sum())
        gt_info.append(
            {
                "bbox_obj": _bbox(sc.amodal[k]),
                "bbox_visib": _bbox(visib),
                "px_count_all": n_all,
                "px_count_valid": int((sc.amodal[k] & (sc.depth_m > 0)).sum()),
                "px_count_visib": int(visib.sum()),
                "visib_fract": float(visib.sum() / max(n_all, 1)),
            }
        )
    bop = {"scene_id": scene_id, "im_id": im_id, "K": sc.K.tolist(), "gt": gt, "gt_info": gt_info}
    return paths, bop


def write_models(out: Path, fmt: str, table: Sequence[Instance]) -> None:
    """Every pool instance's mesh, skipped when already complete (atomic writes)."""
    for inst in table:
        mesh = instance_mesh(inst)
        if fmt == "nocs":
            syn = shapes.SYNSETS[inst.category]
            path = out / "obj_models" / inst.pool / syn / inst.model_name / "model.obj"
            if not (path.parent / "bbox.txt").exists():
                write_nocs_model(path, mesh.vertices, mesh.faces, mesh.extents, style="camera")
            continue
        for folder in ("models", "models_eval"):
            path = out / folder / f"obj_{inst.obj_id:06d}.ply"
            if not path.exists():
                bop_io.write_ply_model(path, mesh.vertices * (1000.0 * inst.size_m), mesh.faces)


def models_info(table: Sequence[Instance]) -> dict[int, bop_io.ModelInfo]:
    """``models_info.json`` entries (millimetres) of every instance."""
    out = {}
    for inst in table:
        v = instance_mesh(inst).vertices * (1000.0 * inst.size_m)
        hull = trimesh.convex.convex_hull(v).vertices
        diameter = float(np.max(np.linalg.norm(hull[:, None] - hull[None], axis=-1)))
        sym: tuple[bop_io.ContinuousSymmetry, ...] = ()
        if inst.category in shapes.SYMMETRIC_ABOUT_Y:  # revolved about y through the origin
            sym = (bop_io.ContinuousSymmetry(np.array([0.0, 1.0, 0.0]), np.zeros(3)),)
        lo, hi = v.min(axis=0), v.max(axis=0)
        out[inst.obj_id] = bop_io.ModelInfo(diameter, lo, hi - lo, symmetries_continuous=sym)
    return out


def _gt_info_fields(g: dict[str, Any]) -> dict[str, Any]:
    """A frame's ``gt_info`` entry as ``GtInfo`` keyword arguments (boxes as arrays)."""
    return {k: np.array(v) if k.startswith("bbox") else v for k, v in g.items()}


def _scene_files(d: Path, frames: list[dict[str, Any]]) -> None:
    cams = {f["im_id"]: bop_io.CameraInfo(np.array(f["K"]), BOP_DEPTH_SCALE) for f in frames}
    gts = {
        f["im_id"]: [
            bop_io.GtPose(g["obj_id"], np.array(g["R"]), np.array(g["t"])) for g in f["gt"]
        ]
        for f in frames
    }
    infos = {
        f["im_id"]: [bop_io.GtInfo(**_gt_info_fields(g)) for g in f["gt_info"]] for f in frames
    }
    bop_io.write_scene_camera(d / "scene_camera.json", cams)
    bop_io.write_scene_gt(d / "scene_gt.json", gts)
    bop_io.write_scene_gt_info(d / "scene_gt_info.json", infos)


def finalise_bop(out: Path, table: Sequence[Instance], records: Sequence[dict[str, Any]]) -> None:
    """Scene JSONs, ``models{,_eval}/models_info.json`` and ``<split>_targets_bop19.json``
    (instances at least 10 % visible, the BOP19 rule) from the frame records."""
    by_scene: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in records:
        by_scene.setdefault((r["split"], r["bop"]["scene_id"]), []).append(r["bop"])
    for (split, scene_id), frames in sorted(by_scene.items()):
        _scene_files(out / split / f"{scene_id:06d}", frames)
    info = models_info(table)
    for folder in ("models", "models_eval"):
        bop_io.write_models_info(out / folder / "models_info.json", info)
    for split in SPLITS:
        if split == "train":
            continue
        counts: dict[tuple[int, int, int], int] = {}
        for r in records:
            if r["split"] != split:
                continue
            b = r["bop"]
            for g, gi in zip(b["gt"], b["gt_info"]):
                if gi["visib_fract"] >= 0.1:  # the BOP19 target rule
                    key = (b["scene_id"], b["im_id"], g["obj_id"])
                    counts[key] = counts.get(key, 0) + 1
        targets = [bop_io.Target(s, i, o, n) for (s, i, o), n in sorted(counts.items())]
        bop_io.write_targets(out / f"{split}_targets_bop19.json", targets)
