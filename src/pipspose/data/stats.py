"""Statistics of a dataset read through the loaders (``pipspose data stats``).

:func:`dataset_stats` opens a NOCS or BOP folder with :class:`~pipspose.data.nocs.NocsDataset`
or :class:`~pipspose.data.bop.BopDataset`, reads every frame with their validation, and
reports what it read: images and object instances (in total and per subset), instances
per category or object, visibility and occlusion (where the format records them: BOP
``visib_fract``, our NOCS sidecar), the fraction of mask pixels without depth (holes: a
noise measure available for any dataset), and what it skipped: bad frames (an image's
own files fail) and, BOP, single unusable instances (an empty or nearly invisible mask)
whose images are kept. ``gt_instances`` counts the annotated instances of the images
considered, so ``gt_instances = instances + len(skipped_instances) + the instances of
the bad frames``. When the folder holds the synthetic generator's ``synth_stats.json``,
its per-subset noise sigma, measured noise and occlusion are added under
``"generator"``. A folder without a frame of the format is an error naming what it holds.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from tqdm import tqdm

from pipspose.data.bop import BopDataset, BopItem
from pipspose.data.layout import (
    BOP_SCENE_GLOB,
    folder_contents,
    guess_layout,
    has_bop_scenes,
    has_nocs_frames,
    no_bop_scenes,
    no_nocs_frames,
)
from pipspose.data.nocs import NocsDataset
from pipspose.data.nocs_io import frame_paths
from pipspose.data.types import BadFrame, BadInstance
from pipspose.errors import DataFormatError, InputError
from pipspose.geometry.symmetry import CLASS_NAMES

__all__ = ["dataset_stats", "summary", "detect_format"]

log = logging.getLogger(__name__)
#: Occlusion above this counts as "high" (the ShapeNet-C high-occlusion subset's bar).
HIGH_OCCLUSION = 0.5


def summary(values: list[float] | np.ndarray) -> dict[str, Any]:
    """Count, mean, min, 10/50/90 percentiles and max of the finite values; ``unknown``
    counts the NaNs (values the format does not record).

    >>> summary([0.5, 1.0, float("nan")])["mean"], summary([])["count"]
    (0.75, 0)
    """
    a = np.asarray(values, dtype=np.float64).reshape(-1)
    ok = a[np.isfinite(a)]
    out: dict[str, Any] = {"count": int(ok.size), "unknown": int(a.size - ok.size)}
    if ok.size:
        p10, p50, p90 = np.percentile(ok, [10, 50, 90])
        out.update(
            mean=float(ok.mean()),
            min=float(ok.min()),
            p10=float(p10),
            median=float(p50),
            p90=float(p90),
            max=float(ok.max()),
        )
    return out


def detect_format(path: Path) -> str:
    """``"nocs"`` if the folder holds ``*_meta.txt`` frames, ``"bop"`` if it holds
    ``<split>/<scene>/scene_gt.json``."""
    fmt = guess_layout(path)
    if fmt is None:
        raise DataFormatError(
            path,
            "neither NOCS frames (<4-digit>_meta.txt) nor BOP scenes "
            f"(<split>/<scene_id:06d>/scene_gt.json) found; found {folder_contents(path)}",
        )
    return fmt


class _Acc:
    """Per-subset accumulator."""

    def __init__(self) -> None:
        self.images = 0
        self.gt_instances = 0
        self.counts: Counter[str] = Counter()
        self.visib: list[float] = []
        self.holes: list[float] = []

    def add(self, label: str, visib: float, mask: np.ndarray, depth_ok: np.ndarray) -> None:
        self.counts[label] += 1
        self.visib.append(visib)
        n = int(mask.sum())
        self.holes.append(1.0 - int((mask & depth_ok).sum()) / n if n else float("nan"))

    def as_dict(self, key: str) -> dict[str, Any]:
        vis = np.asarray(self.visib, dtype=np.float64)
        occ = 1.0 - vis
        known = occ[np.isfinite(occ)]
        return {
            "images": self.images,
            "instances": int(sum(self.counts.values())),
            "gt_instances": self.gt_instances,
            key: dict(sorted(self.counts.items())),
            "visibility": summary(vis),
            "occlusion": {
                **summary(occ),
                "fraction_over_50": float((known > HIGH_OCCLUSION).mean()) if known.size else None,
            },
            "depth_missing_in_mask": summary(self.holes),
        }


def _nocs_stats(
    path: Path, max_images: int | None, progress: bool
) -> tuple[dict, list[tuple[BadFrame, int]], list[BadInstance]]:

    first = NocsDataset(path, n_points=1)
    kind = "real"
    for ref in first.frames:  # The depth encoding of the first readable depth PNG.
        try:
            with Image.open(frame_paths(ref.folder, ref.index)["depth"]) as im:
                kind = "camera" if im.mode in ("RGB", "RGBA") else "real"
            break
        except OSError:
            continue  # That frame's own read reports the broken file below.
    ds = NocsDataset(path, kind=kind, n_points=1, drop_empty=False)
    accs: dict[str, _Acc] = {}
    bad: list[tuple[BadFrame, int]] = []
    refs = ds.frames[:max_images] if max_images is not None else ds.frames
    for f, ref in enumerate(tqdm(refs, desc="frames", disable=not progress)):
        subset = Path(ref.name).parent.parent.as_posix()
        acc = accs.setdefault(subset, _Acc())
        acc.gt_instances += len(ref.inst_ids)
        try:
            frame = ds.read_frame(f)
        except DataFormatError as err:
            bad.append(
                (BadFrame(str(ref.folder / f"{ref.index:04d}"), str(err)), len(ref.inst_ids))
            )
            continue
        acc.images += 1
        for inst in frame.instances:
            if inst.cls_id <= 0:
                continue
            name = (
                CLASS_NAMES[inst.cls_id]
                if inst.cls_id < len(CLASS_NAMES)
                else (f"class_{inst.cls_id}")
            )
            acc.add(name, inst.visib_fract, frame.mask == inst.inst_id, frame.depth_mm > 0)
    return {"kind": kind, "subsets": accs}, bad, []


def _bop_stats(
    path: Path, max_images: int | None, progress: bool
) -> tuple[dict, list[tuple[BadFrame, int]], list[BadInstance]]:

    splits = sorted({p.parent.parent.name for p in path.glob(BOP_SCENE_GLOB)})
    accs: dict[str, _Acc] = {}
    bad: list[tuple[BadFrame, int]] = []
    skipped: list[BadInstance] = []
    for split in splits:
        ds = BopDataset(path, split=split, n_points=1)
        acc = accs.setdefault(split, _Acc())
        by_image: dict[tuple[int, int], list[BopItem]] = {}
        for it in ds.items:
            by_image.setdefault((it.scene_id, it.im_id), []).append(it)
        keys = sorted(by_image)[:max_images] if max_images is not None else sorted(by_image)
        for key in tqdm(keys, desc=split, disable=not progress):
            items = by_image[key]
            acc.gt_instances += len(items)
            try:  # the image's own files: a failure here loses all its instances
                ds.read_image(items[0])
            except DataFormatError as err:
                bad.append((BadFrame(f"{split}/{key[0]:06d}/{key[1]:06d}", str(err)), len(items)))
                continue
            acc.images += 1
            for it in items:
                try:  # one instance's mask: a failure loses that instance only
                    _, depth_m, sel = ds.read_instance(it)
                except DataFormatError as err:
                    skipped.append(BadInstance(ds.source_of(it), it.obj_id, str(err)))
                    continue
                infos = ds.gt_infos[it.scene_id].get(it.im_id, [])
                vis = infos[it.gt_id].visib_fract if it.gt_id < len(infos) else float("nan")
                acc.add(f"obj_{it.obj_id:06d}", vis, sel, depth_m > 0)
    return {"kind": "bop", "subsets": accs}, bad, skipped


def _generator_stats(path: Path) -> dict[str, Any] | None:
    f = path / "synth_stats.json"
    if not f.is_file():
        return None
    try:
        data = json.loads(f.read_text())
        return {
            split: {
                k: d["summary"][k]
                for k in ("noise_sigma_mm", "noise_measured_mm", "occlusion")
                if k in d["summary"]
            }
            for split, d in data.items()
        }
    except (ValueError, KeyError, TypeError, AttributeError) as err:
        raise DataFormatError(f, f"not the generator's per-subset stats ({err!r})") from err


def dataset_stats(
    path: Path | str,
    fmt: str | None = None,
    max_images: int | None = None,
    progress: bool = False,
    cli: bool = False,
) -> dict[str, Any]:
    """Statistics of the NOCS or BOP dataset in ``path``, read through the loaders.

    Args:
        path: dataset root (a NOCS root or split folder; a BOP root).
        fmt: ``"nocs"``, ``"bop"`` or ``None`` to detect it.
        max_images: read at most this many images (per BOP split).
        progress: show a progress bar.
        cli: a wrong-layout error suggests ``--format`` (the command) instead of
            ``fmt=``.
    Returns:
        a JSON-ready dict with at least ``images`` and ``instances`` (object instances
        read), ``gt_instances`` (annotated in the images considered), ``per_category``
        (NOCS) or ``per_object`` (BOP), ``visibility``, ``occlusion``,
        ``depth_missing_in_mask``, ``subsets`` (the same per subset), ``bad_frames``
        (skipped images, with their errors and instance counts), ``skipped_instances``
        (single instances skipped, with their errors) and, for generated data,
        ``generator`` (noise sigma, measured noise, occlusion per subset).
    Raises:
        DataFormatError: the folder holds no frame of the format (the message names
            what it holds and, for the other layout, the option to read it with).
    """
    path = Path(path)
    if not path.is_dir():
        raise DataFormatError(path, "dataset folder not found")
    fmt = detect_format(path) if fmt is None else fmt
    if fmt not in ("nocs", "bop"):
        raise InputError(f"fmt must be 'nocs' or 'bop', got {fmt!r}")
    if max_images is not None and max_images < 1:
        raise InputError(f"max_images must be >= 1, got {max_images}")
    other = "bop" if fmt == "nocs" else "nocs"
    hint = f"use --format {other}" if cli else f"pass fmt={other!r}"
    if fmt == "bop" and not has_bop_scenes(path):
        raise no_bop_scenes(path, hint=hint)
    if fmt == "nocs" and not has_nocs_frames(path):
        raise no_nocs_frames(path, hint=hint)
    run = _nocs_stats if fmt == "nocs" else _bop_stats
    res, bad, skipped = run(path, max_images, progress)
    key = "per_category" if fmt == "nocs" else "per_object"
    total = _Acc()
    for acc in res["subsets"].values():
        total.images += acc.images
        total.gt_instances += acc.gt_instances
        total.counts.update(acc.counts)
        total.visib += acc.visib
        total.holes += acc.holes
    out: dict[str, Any] = {"format": fmt, "path": str(path), "kind": res["kind"]}
    out.update(total.as_dict(key))
    out["subsets"] = {name: acc.as_dict(key) for name, acc in sorted(res["subsets"].items())}
    out["bad_frames"] = [{"path": b.path, "error": b.error, "instances": n} for b, n in bad]
    out["skipped_instances"] = [
        {"source": b.source, "obj_id": b.obj_id, "error": b.error} for b in skipped
    ]
    gen = _generator_stats(path)
    if gen is not None:
        out["generator"] = gen
    if bad:
        log.warning("%d bad frames skipped in %s", len(bad), path)
    if skipped:
        log.warning("%d unusable instances skipped in %s (their images kept)", len(skipped), path)
    return out
