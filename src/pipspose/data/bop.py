"""BOP dataset loader (LM-O and any dataset in the BOP layout, our synthetic set included).

:class:`BopDataset` yields one :class:`pipspose.data.types.Sample` per annotated object
instance of ``<root>/<split>/<scene_id:06d>/``: the depth under the instance's
``mask_visib`` mask back-projected (metres), subsampled to ``N``, the RGB crop and the
ground truth converted to the project's convention.

Canonical frame of a BOP object. BOP models are in millimetres with the origin near the
bounding-box centre. The canonical frame here is the box-centred, unit-diagonal one
(DESIGN.md): with ``c = min_xyz + size_xyz / 2`` and ``s = |size_xyz| / 1000`` metres,
``x = (x_model - c) / (1000 s)``, so ``x_cam = R x_model / 1000 + t / 1000`` becomes
``x_cam = s R x + (R c + t) / 1000``: ``R`` is BOP's ``cam_R_m2c``, the translation is
the box centre. The file-level readers are :mod:`pipspose.data.bop_io`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from pipspose.data import bop_io
from pipspose.data.bop_targets import valid_gt_mask
from pipspose.data.layout import no_bop_scenes
from pipspose.data.nocs import item_generator, observe_masked
from pipspose.data.pointsample import subsample_indices
from pipspose.data.types import BadFrame, BadInstance, Sample, crop_around_mask
from pipspose.errors import DataFormatError, InputError
from pipspose.geometry.symmetry import Symmetry
from pipspose.nn.colour import pixel_colours

__all__ = ["BopDataset", "BopItem", "bop_canonical_pose"]

log = logging.getLogger(__name__)
#: Depth maps whose largest value (mm, after ``depth_scale``) is below this are metres.
_MIN_PLAUSIBLE_MAX_MM = 50.0


@dataclass(frozen=True)
class BopItem:
    """One annotated instance: ``gt_id`` indexes ``scene_gt.json[im_id]``."""

    scene_id: int
    im_id: int
    gt_id: int
    obj_id: int


def bop_canonical_pose(
    R_m2c: np.ndarray, t_m2c_mm: np.ndarray, info: bop_io.ModelInfo
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """``(R, t, s, size)`` in metres of the box-centred unit-diagonal frame.

    Args:
        R_m2c: ``(3, 3)``. t_m2c_mm: ``(3,)`` millimetres. info: the object's entry.
    Returns:
        ``R (3, 3)``, ``t (3,)`` the box centre in metres, ``s`` the box diagonal in
        metres, ``size (3,)`` metres.

    >>> info = bop_io.ModelInfo(10.0, np.array([-1.0, -2, -3]), np.array([2.0, 6, 6]))
    >>> R, t, s, size = bop_canonical_pose(np.eye(3), np.array([0.0, 0, 500]), info)
    >>> t.tolist(), round(s, 4)
    ([0.0, 0.001, 0.5], 0.0087)
    """
    size_mm = np.asarray(info.size_xyz, dtype=np.float64)
    centre = np.asarray(info.min_xyz, dtype=np.float64) + size_mm / 2
    R = np.asarray(R_m2c, dtype=np.float64)
    t = (R @ centre + np.asarray(t_m2c_mm, dtype=np.float64)) / 1000.0
    return R, t, float(np.linalg.norm(size_mm)) / 1000.0, size_mm / 1000.0


def _image(path: Path, what: str) -> np.ndarray:
    if not path.is_file():
        raise DataFormatError(path, f"missing {what} image")
    try:
        with Image.open(path) as im:
            im.load()
            mode, arr = im.mode, np.asarray(im)
    except (OSError, SyntaxError, ValueError) as err:
        raise DataFormatError(
            path, f"cannot decode the image (truncated or corrupt): {err}"
        ) from err
    if what == "rgb":
        if mode not in ("RGB", "RGBA", "L"):
            raise DataFormatError(path, f"RGB image must be 8-bit, got mode {mode}")
        return np.repeat(arr[..., None], 3, -1) if arr.ndim == 2 else arr[..., :3]
    if mode not in ("L", "1"):
        raise DataFormatError(path, f"mask must be an 8-bit single-channel PNG, got mode {mode}")
    values = set() if mode == "1" else set(np.unique(arr).tolist()) - {0, 255}
    if values:
        raise DataFormatError(path, f"mask values {sorted(values)[:5]} are not 0/255")
    return arr > 0


class BopDataset(torch.utils.data.Dataset):
    """Samples of the annotated instances of a BOP split.

    Args:
        root: dataset folder (holding ``<split>/``, ``models/``, the targets file).
        split: e.g. ``"test"``.
        scene_ids: scenes to read, default all.
        targets: a ``test_targets_bop19.json`` path restricting the instances to the
            BOP19 targets: per (scene, image, object) its ``inst_count`` most visible GT
            instances, as the toolkit's BOP19 scoring
            (:func:`pipspose.data.bop_targets.valid_gt_mask`); ``None``: every instance.
        models: the folder with ``models_info.json`` (``models`` or ``models_eval``).
        mask: ``"mask_visib"`` (default) or ``"mask"`` (amodal).
        n_points, sampling, seed, crop_size, min_points: as in
            :class:`pipspose.data.nocs.NocsDataset`.
        skip_bad: read every instance now; an image whose own files (RGB, depth,
            camera) fail is skipped and listed in :attr:`report`, an instance that fails
            (its mask, fewer than ``min_points`` pixels with depth) is skipped alone and
            listed in :attr:`skipped_instances`, the rest of its image kept.

    Raises:
        DataFormatError: no scene folder under ``root/split`` (naming what is there), or
            no GT instance (none of the targets) in its scenes.
    """

    def __init__(
        self,
        root: Path | str,
        split: str = "test",
        scene_ids: list[int] | None = None,
        targets: Path | str | None = None,
        models: str = "models",
        mask: str = "mask_visib",
        n_points: int = 1024,
        sampling: str = "fps",
        seed: int = 0,
        crop_size: int | None = None,
        min_points: int = 32,
        skip_bad: bool = False,
    ) -> None:
        self.root, self.split, self.mask_dir = Path(root), split, mask
        if mask not in ("mask_visib", "mask") or sampling not in ("fps", "random"):
            raise InputError(
                f"mask must be mask_visib|mask and sampling fps|random, got {mask!r}, {sampling!r}"
            )
        self.n_points, self.sampling, self.seed = n_points, sampling, seed
        self.crop_size, self.min_points = crop_size, min_points
        if scene_ids is None:
            split_dir = self.root / split
            ids = bop_io.list_scene_ids(self.root, split) if split_dir.is_dir() else []
            if not ids:
                raise no_bop_scenes(self.root, split)
        else:
            ids = list(scene_ids)
        self.models_info = bop_io.read_models_info(bop_io.models_info_path(self.root, models))
        counts: dict[tuple[int, int], dict[int, int]] | None = None
        if targets is not None:
            counts = {}
            for t in bop_io.read_targets(targets):
                counts.setdefault((t.scene_id, t.im_id), {})[t.obj_id] = t.inst_count
        self.cameras: dict[int, dict[int, bop_io.CameraInfo]] = {}
        self.gts: dict[int, dict[int, list[bop_io.GtPose]]] = {}
        self.gt_infos: dict[int, dict[int, list[bop_io.GtInfo]]] = {}
        self.items: list[BopItem] = []
        self.report: list[BadFrame] = []
        self.skipped_instances: list[BadInstance] = []
        self._cache: tuple[tuple[int, int], tuple[np.ndarray, np.ndarray]] | None = None
        selected = 0
        for sid in ids:
            sd = bop_io.scene_dir(self.root, split, sid)
            self.cameras[sid] = bop_io.read_scene_camera(sd / "scene_camera.json")
            self.gts[sid] = bop_io.read_scene_gt(sd / "scene_gt.json")
            info_path = sd / "scene_gt_info.json"
            self.gt_infos[sid] = bop_io.read_scene_gt_info(info_path) if info_path.is_file() else {}
            for im_id, gts in sorted(self.gts[sid].items()):
                if counts is None:
                    gt_ids = list(range(len(gts)))
                else:
                    gt_ids = self._target_gt_ids(sid, im_id, counts.get((sid, im_id), {}))
                items = [BopItem(sid, im_id, g, gts[g].obj_id) for g in gt_ids]
                selected += len(items)
                if items and skip_bad:
                    items = self._readable(items)
                self.items.extend(items)
        if not selected:
            what = f"none of the targets of {targets}" if targets is not None else "no GT instance"
            raise DataFormatError(self.root / split, f"{what} in scenes {ids} (scene_gt.json)")
        if self.report:
            log.warning("skipped %d bad images of %s", len(self.report), self.root)
        if self.skipped_instances:
            log.warning(
                "skipped %d unusable instances of %s (their images kept)",
                len(self.skipped_instances),
                self.root,
            )

    def _target_gt_ids(self, sid: int, im_id: int, inst_counts: dict[int, int]) -> list[int]:
        """The gt_ids the image's targets cover (``inst_counts``: ``{obj_id: count}``)."""
        gts = self.gts[sid][im_id]
        obj_ids = [g.obj_id for g in gts]
        crowded = [o for o, c in inst_counts.items() if obj_ids.count(o) > c]
        infos = self.gt_infos[sid].get(im_id, [])
        if crowded and len(infos) != len(gts):
            info_path = bop_io.scene_dir(self.root, self.split, sid) / "scene_gt_info.json"
            raise DataFormatError(
                info_path,
                f"image {im_id}: object {crowded[0]} has {obj_ids.count(crowded[0])} GT "
                f"instances but inst_count {inst_counts[crowded[0]]}; choosing the most "
                f"visible needs visib_fract of all {len(gts)} (found {len(infos)} entries)",
            )
        visib = [i.visib_fract for i in infos] if crowded else [0.0] * len(gts)
        valid = valid_gt_mask(obj_ids, visib, inst_counts)
        return [g for g in range(len(gts)) if valid[g]]

    def _readable(self, items: list[BopItem]) -> list[BopItem]:
        """The items of one image that read; the image's own failure drops them all
        (:attr:`report`), an instance's failure drops it alone (:attr:`skipped_instances`)."""
        it0 = items[0]
        try:
            self.read_image(it0)
        except DataFormatError as err:
            sd = bop_io.scene_dir(self.root, self.split, it0.scene_id)
            self.report.append(BadFrame(str(sd / f"{it0.im_id:06d}"), str(err)))
            return []
        ok = []
        for it in items:
            try:
                self.read_instance(it)
            except DataFormatError as err:
                self.skipped_instances.append(BadInstance(self.source_of(it), it.obj_id, str(err)))
                continue
            ok.append(it)
        return ok

    def source_of(self, it: BopItem) -> str:
        """``<split>/<scene_id:06d>/<im_id:06d>#gt<gt_id>``, the sample's ``source``."""
        return f"{self.split}/{it.scene_id:06d}/{it.im_id:06d}#gt{it.gt_id}"

    def _paths(self, it: BopItem) -> dict[str, Path]:
        sd = bop_io.scene_dir(self.root, self.split, it.scene_id)
        rgb = sd / "rgb" / f"{it.im_id:06d}.png"
        if not rgb.is_file() and (sd / "rgb" / f"{it.im_id:06d}.jpg").is_file():
            rgb = sd / "rgb" / f"{it.im_id:06d}.jpg"  # PBR renderings ship JPEG
        return {
            "rgb": rgb,
            "depth": bop_io.depth_path(self.root, self.split, it.scene_id, it.im_id),
            "mask": sd / self.mask_dir / f"{it.im_id:06d}_{it.gt_id:06d}.png",
        }

    def _camera(self, it: BopItem) -> bop_io.CameraInfo:
        cams = self.cameras[it.scene_id]
        if it.im_id not in cams:
            sd = bop_io.scene_dir(self.root, self.split, it.scene_id)
            raise DataFormatError(sd / "scene_camera.json", f"no entry for image {it.im_id}")
        return cams[it.im_id]

    def read_image(self, it: BopItem) -> tuple[np.ndarray, np.ndarray]:
        """Validated ``rgb (H, W, 3)`` and ``depth_m (H, W)`` of an item's image (its
        RGB, depth and camera entry; cached between the instances of one image)."""
        key = (it.scene_id, it.im_id)
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        p = self._paths(it)
        rgb = _image(p["rgb"], "rgb")
        depth_mm = bop_io.read_depth_png(p["depth"], self._camera(it).depth_scale)
        top = float(depth_mm.max(initial=0.0))
        if 0 < top < _MIN_PLAUSIBLE_MAX_MM:
            raise DataFormatError(
                p["depth"],
                f"largest depth is {top:g} mm after depth_scale: these look like "
                "metres, expected millimetres",
            )
        if depth_mm.shape != rgb.shape[:2]:
            raise DataFormatError(
                p["depth"],
                f"image size {depth_mm.shape[1]}x{depth_mm.shape[0]} differs "
                f"from {p['rgb'].name} ({rgb.shape[1]}x{rgb.shape[0]})",
            )
        self._cache = (key, (rgb, depth_mm / 1000.0))
        return self._cache[1]

    def read_instance(self, it: BopItem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Validated ``rgb (H, W, 3)``, ``depth_m (H, W)`` and ``mask (H, W)`` bool of an
        item (the image is cached between the instances of one image)."""
        rgb, depth_m = self.read_image(it)
        p = self._paths(it)
        sel = _image(p["mask"], "mask")
        if sel.shape != depth_m.shape:
            raise DataFormatError(
                p["mask"],
                f"image size {sel.shape[1]}x{sel.shape[0]} differs from the depth "
                f"({depth_m.shape[1]}x{depth_m.shape[0]})",
            )
        n = int((sel & (depth_m > 0)).sum())
        if n < self.min_points:
            what = "empty mask" if not sel.any() else f"{n} pixels with depth"
            raise DataFormatError(p["mask"], f"{what}, fewer than min_points={self.min_points}")
        if it.obj_id not in self.models_info:
            raise DataFormatError(
                bop_io.models_info_path(self.root, "models"), f"no entry for object {it.obj_id}"
            )
        return rgb, depth_m, sel

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> Sample:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} samples")
        i %= len(self)
        it = self.items[i]
        rgb, depth_m, sel = self.read_instance(it)
        cam = self._camera(it)
        gt = self.gts[it.scene_id][it.im_id][it.gt_id]
        info = self.models_info[it.obj_id]
        R, t, s, size = bop_canonical_pose(gt.R, gt.t, info)
        obs = observe_masked(depth_m, sel, cam.K)
        idx = subsample_indices(
            obs.points, self.n_points, self.sampling, item_generator(self.seed, i)
        )
        infos = self.gt_infos[it.scene_id].get(it.im_id, [])
        vis = infos[it.gt_id].visib_fract if it.gt_id < len(infos) else float("nan")
        source = self.source_of(it)
        return Sample(
            points=obs.points[idx].numpy(),
            rgb_crop=crop_around_mask(rgb, sel, size=self.crop_size),
            K=cam.K,
            R=R,
            t=t,
            scale=s,
            size=size,
            category=None,
            obj_id=it.obj_id,
            symmetry=Symmetry.from_bop_info(info.to_dict(), f"models_info.json[{it.obj_id}]"),
            visibility=vis,
            pixels=obs.pixels[idx].numpy().astype(np.float64),
            source=source,
            colors=pixel_colours(rgb, obs.pixels[idx].numpy()),
        )

    def __iter__(self) -> Iterator[Sample]:
        for i in range(len(self)):
            yield self[i]
