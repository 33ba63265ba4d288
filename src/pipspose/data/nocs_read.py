"""Read and validate NOCS frames (the official encodings, :mod:`.nocs_format`).

Poses come from this project's ``_gt.json`` sidecar, else a trusted ``gts`` pickle, else
a RANSAC + Umeyama fit of the coordinate map to the back-projected depth (as the NOCS
authors aligned theirs); :attr:`NocsFrame.pose_source` says which.
"""

from __future__ import annotations

import json
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from pipspose.data.nocs_format import (
    CAMERA_K,
    CAMERA_NO_DEPTH,
    REAL_K,
    NocsFrame,
    NocsInstance,
    frame_paths,
)
from pipspose.errors import DataFormatError, DegenerateInputError, InputError
from pipspose.geometry.ransac import ransac_similarity

__all__ = ["FIT_INLIER_M", "FIT_MAX_POINTS", "FIT_RANSAC_ITERS", "read_nocs_frame"]

#: A uint16 depth map whose largest value is below this cannot be millimetres: it is
#: metres (or decimetres) stored as integers.
_MIN_PLAUSIBLE_MAX_MM = 50
#: RANSAC of fitted poses: hypotheses and inlier distance (metres).
FIT_RANSAC_ITERS = 128
FIT_INLIER_M = 0.01
FIT_MAX_POINTS = 2000


def _load_png(path: Path) -> Image.Image:
    if not path.is_file():
        raise DataFormatError(path, "missing (expected a PNG of the NOCS frame)")
    try:
        im = Image.open(path)
        im.load()
    except (OSError, SyntaxError, ValueError) as err:
        raise DataFormatError(path, f"cannot decode the PNG (truncated or corrupt): {err}") from err
    return im


def _rgb_array(im: Image.Image, path: Path, what: str) -> np.ndarray:
    if im.mode == "P":  # The reference loader (OpenCV) expands palettes to colours.
        im = im.convert("RGB")
    if im.mode not in ("RGB", "RGBA"):
        raise DataFormatError(path, f"{what} must be an 8-bit RGB(A) PNG, got mode {im.mode}")
    return np.asarray(im)[..., :3]


def _read_depth(path: Path, kind: str) -> np.ndarray:
    im = _load_png(path)
    if im.mode in ("I;16", "I;16B", "I") and kind in ("real", "camera"):
        depth = np.asarray(im).astype(np.int64)
    elif im.mode in ("RGB", "RGBA") and kind == "camera":
        arr = np.asarray(im).astype(np.int64)
        depth = 256 * arr[..., 1] + arr[..., 0]  # Blue is unused; green is the high byte.
        depth[depth == CAMERA_NO_DEPTH] = 0
    elif im.mode in ("RGB", "RGBA"):
        raise DataFormatError(
            path, "3-channel depth is the CAMERA encoding; read this frame with kind='camera'"
        )
    else:
        raise DataFormatError(
            path,
            f"depth must be a 16-bit PNG of millimetres, got mode {im.mode} "
            "(8-bit or float depth is not millimetres)",
        )
    if depth.min(initial=0) < 0 or depth.max(initial=0) > 65535:
        raise DataFormatError(path, f"depth values {depth.min()}..{depth.max()} are not uint16 mm")
    top = int(depth.max(initial=0))
    if 0 < top < _MIN_PLAUSIBLE_MAX_MM:
        raise DataFormatError(
            path, f"largest depth is {top}: these look like metres, expected millimetres"
        )
    return depth.astype(np.uint16)


def _read_meta(path: Path) -> list[tuple[int, int, str]]:
    if not path.is_file():
        raise DataFormatError(path, "missing: the frame is incomplete or not a NOCS frame")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (3, 4) or not (parts[0].isdigit() and parts[1].isdigit()):
            raise DataFormatError(
                path,
                f"line {n} {line!r}: expected 'inst_id cls_id model_name' or "
                "'inst_id cls_id synset model_id'",
            )
        name = parts[2] if len(parts) == 3 else f"{parts[2]}/{parts[3]}"
        rows.append((int(parts[0]), int(parts[1]), name))
    if not rows:
        raise DataFormatError(path, "empty: a NOCS meta file lists at least one instance")
    ids = [r[0] for r in rows]
    if len(set(ids)) != len(ids):
        raise DataFormatError(path, f"repeated instance ids {ids}")
    return rows


def _read_sidecar(path: Path, ids: list[int]) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
        out: dict[str, Any] = {
            "inst_ids": [int(i) for i in data["inst_ids"]],
            "gt_class_ids": [int(i) for i in data["gt_class_ids"]],
            "gt_RTs": np.asarray(data["gt_RTs"], dtype=np.float64).reshape(-1, 4, 4),
            "gt_scales": np.asarray(data["gt_scales"], dtype=np.float64).reshape(-1, 3),
            "gt_handle_visibility": [int(v) for v in data["gt_handle_visibility"]],
            "K": np.asarray(data["K"], dtype=np.float64).reshape(3, 3),
            "visib_fract": [
                float("nan") if v is None else float(v)
                for v in data.get("visib_fract", [None] * len(data["inst_ids"]))
            ],
        }
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise DataFormatError(path, f"not a valid ground-truth sidecar ({err!r})") from err
    if out["inst_ids"] != ids:
        raise DataFormatError(path, f"instance ids {out['inst_ids']} differ from meta {ids}")
    keys = ("gt_class_ids", "gt_RTs", "gt_scales", "gt_handle_visibility", "visib_fract")
    lengths = {k: len(out[k]) for k in keys}
    if set(lengths.values()) != {len(ids)}:
        raise DataFormatError(path, f"per-instance lists must have {len(ids)} entries: {lengths}")
    return out


def _read_pickle(path: Path, rows: list[tuple[int, int, str]]) -> dict[str, Any]:
    with open(path, "rb") as fh:
        data = pickle.load(fh)  # The caller said trust_pickle=True for this directory.
    try:
        cls = [int(c) for c in np.asarray(data["gt_class_ids"]).ravel()]
        rts = np.asarray(data["gt_RTs"], dtype=np.float64).reshape(-1, 4, 4)
        scales = np.asarray(data["gt_scales"], dtype=np.float64).reshape(-1, 3)
        hv = [int(v) for v in np.asarray(data["gt_handle_visibility"]).ravel()]
    except (KeyError, ValueError, TypeError) as err:
        raise DataFormatError(path, f"not a NOCS gts pickle ({err!r})") from err
    # NOCS's dataset code, which wrote the pickles, lists the object instances
    # (cls_id > 0) present in the mask in ascending mask-id order.
    objs = sorted(r for r in rows if r[1] > 0)
    if [r[1] for r in objs] != cls:
        raise DataFormatError(path, f"gt_class_ids {cls} differ from the meta's {objs}")
    ids = [r[0] for r in objs]
    if not len(rts) == len(scales) == len(hv) == len(ids):
        raise DataFormatError(path, "gt_RTs/gt_scales/gt_handle_visibility lengths differ")
    return {
        "inst_ids": ids,
        "gt_class_ids": cls,
        "gt_RTs": rts,
        "gt_scales": scales,
        "gt_handle_visibility": hv,
        "visib_fract": [float("nan")] * len(ids),
    }


def _fit_pose(
    coord: np.ndarray,
    depth_mm: np.ndarray,
    sel: np.ndarray,
    K: np.ndarray,
    where: Path,
    inst_id: int,
) -> np.ndarray:
    """``[s R | t]`` mapping canonical coords to back-projected depth: RANSAC over
    Umeyama fits, as the NOCS authors aligned theirs (depth edges and mixed pixels are
    outliers of a plain least-squares fit)."""
    import torch

    v, u = np.nonzero(sel & (depth_mm > 0))
    if len(u) < 3:
        raise DataFormatError(where, f"instance {inst_id}: fewer than 3 pixels with depth")
    z = depth_mm[v, u] / 1000.0
    pts = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=-1)
    gen = torch.Generator().manual_seed(inst_id)  # the same pose on every read
    src = coord[v, u].astype(np.float64)
    if len(u) > FIT_MAX_POINTS:  # A random subset fits as well and bounds the cost.
        keep = torch.randperm(len(u), generator=gen)[:FIT_MAX_POINTS].numpy()
        src, pts = src[keep], pts[keep]
    try:
        fit = ransac_similarity(
            torch.from_numpy(src),
            torch.from_numpy(pts),
            gen,
            iters=FIT_RANSAC_ITERS,
            inlier_threshold=FIT_INLIER_M,
        ).transform
    except DegenerateInputError as err:
        raise DataFormatError(where, f"instance {inst_id}: cannot fit its pose ({err})") from err
    rt = np.eye(4)
    rt[:3, :3] = float(fit.s) * fit.R.numpy()
    rt[:3, 3] = fit.t.numpy()
    return rt


def read_nocs_frame(
    folder: Path | str,
    index: int,
    kind: str = "real",
    K: np.ndarray | None = None,
    *,
    gts_pickle: Path | str | None = None,
    trust_pickle: bool = False,
    model_extents: Mapping[str, np.ndarray] | None = None,
    drop_empty: bool = False,
) -> NocsFrame:
    """Read and validate frame ``index`` of ``folder``.

    Args:
        kind: ``"real"`` or ``"camera"`` (depth encoding and default intrinsics).
        K: ``(3, 3)`` intrinsics; default: the sidecar's, else :data:`REAL_K` or
            :data:`CAMERA_K`.
        gts_pickle: a NOCS ``results_*.pkl`` for the poses, read only with
            ``trust_pickle=True`` and only when there is no ``_gt.json``.
        model_extents: extents ``(3,)`` by model name, for fitted poses (otherwise the
            canonical extents are ``2 max |coord|`` of the visible pixels).
        drop_empty: drop object instances (``cls_id > 0``) of the meta with no mask pixel
            instead of raising; distractors (``cls_id 0``) without pixels are always
            dropped.

    Raises:
        DataFormatError: a missing, truncated or malformed file, mask ids missing from the
            meta, depth not in millimetres, mismatched image sizes, an empty mask.
    """
    if kind not in ("real", "camera"):
        raise InputError(f"kind must be 'real' or 'camera', got {kind!r}")
    paths = frame_paths(folder, index)
    rows = _read_meta(paths["meta"])
    rgb = _rgb_array(_load_png(paths["color"]), paths["color"], "color")
    coord_raw = _rgb_array(_load_png(paths["coord"]), paths["coord"], "coord")
    depth = _read_depth(paths["depth"], kind)
    mask_im = _load_png(paths["mask"])
    if mask_im.mode == "P":
        mask_im = mask_im.convert("RGB")
    mask_arr = np.asarray(mask_im)
    if mask_im.mode in ("RGB", "RGBA"):
        mask_arr = mask_arr[..., 0]  # The red channel (BGR channel 2) holds the ids.
    elif mask_im.mode != "L":
        raise DataFormatError(paths["mask"], f"mask must be 8-bit, got mode {mask_im.mode}")
    mask = np.ascontiguousarray(mask_arr, dtype=np.uint8)
    shape = rgb.shape[:2]
    for key, arr in (("coord", coord_raw), ("depth", depth), ("mask", mask)):
        if arr.shape[:2] != shape:
            raise DataFormatError(
                paths[key],
                f"image size {arr.shape[1]}x{arr.shape[0]} differs from "
                f"{paths['color'].name} ({shape[1]}x{shape[0]})",
            )
    ids = [r[0] for r in rows]
    all_ids = list(ids)
    present = set(np.unique(mask).tolist()) - {255}
    stray = sorted(present - set(ids))
    if stray:
        raise DataFormatError(
            paths["mask"],
            f"holds instance ids {stray} that {paths['meta'].name} does not list (it lists {ids})",
        )
    # Distractors (cls 0) out of view carry nothing; NOCS's own loader drops them too.
    empty = [r[0] for r in rows if r[0] not in present and r[1] > 0]
    if empty and not drop_empty:
        raise DataFormatError(
            paths["mask"],
            f"instances {empty} of the meta have empty masks (pass drop_empty=True to drop "
            "them, as the NOCS reference loader does silently)",
        )
    rows = [r for r in rows if r[0] in present]
    if not rows:
        raise DataFormatError(paths["mask"], "no instance of the meta has a mask pixel")

    unit = coord_raw.astype(np.float32) / 255.0
    unit[..., 2] = 1.0 - unit[..., 2]
    coord = unit - np.float32(0.5)
    coord[mask == 255] = 0.0

    gt: dict[str, Any] | None = None
    source = "umeyama"
    if paths["gt"].is_file():
        gt = _read_sidecar(paths["gt"], all_ids)
        source = "sidecar"
    elif gts_pickle is not None:
        gts_pickle = Path(gts_pickle)
        if not trust_pickle:
            raise DataFormatError(
                gts_pickle,
                "pickles run code when loaded: pass trust_pickle=True only for "
                "a directory you trust",
            )
        if not gts_pickle.is_file():
            raise DataFormatError(gts_pickle, "missing (expected a NOCS gts pickle)")
        gt = _read_pickle(gts_pickle, rows)
        source = "pickle"
    if K is None:
        K = gt["K"] if gt is not None and "K" in gt else (REAL_K if kind == "real" else CAMERA_K)
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise InputError(f"K must have shape (3, 3), got {K.shape}")

    instances = []
    for inst_id, cls_id, name in rows:
        sel = mask == inst_id
        if gt is not None and inst_id in gt["inst_ids"]:
            j = gt["inst_ids"].index(inst_id)
            rt, scales = gt["gt_RTs"][j], gt["gt_scales"][j]
            hv, vis = gt["gt_handle_visibility"][j], gt["visib_fract"][j]
        elif cls_id == 0:  # Distractors carry no usable pose; NaN says "not fitted".
            rt, scales, hv, vis = np.full((4, 4), np.nan), np.full(3, np.nan), 1, float("nan")
        else:
            if model_extents is not None and name in model_extents:
                ext = np.asarray(model_extents[name], dtype=np.float64)
                scales = ext / np.linalg.norm(ext)
            else:
                scales = 2.0 * np.abs(coord[sel]).max(axis=0).astype(np.float64)
            rt, hv = _fit_pose(coord, depth, sel, K, paths["depth"], inst_id), 1
            vis = float("nan")
        instances.append(NocsInstance(inst_id, cls_id, name, rt, scales, hv, vis))
    # Pickles omit distractors (cls 0), which are not fitted either.
    return NocsFrame(rgb, depth, mask, coord, instances, K, source)
