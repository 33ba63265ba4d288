"""NOCS dataset (CAMERA25, REAL275 and the synthetic benchmark's NOCS layout).

:class:`NocsDataset` finds every frame (``*_meta.txt``) under a folder, reads it with
:func:`pipspose.data.nocs_io.read_nocs_frame` (validated), and yields one
:class:`pipspose.data.types.Sample` per object instance (``cls_id > 0``): the masked
depth back-projected into the camera frame, subsampled to ``N`` points (FPS or random,
seeded per item so that workers and orders give the same samples), the RGB crop, and the
ground truth similarity read from the frame. The ``obj_models`` readers live here too.

``skip_bad=True`` reads every frame once up front (costly for CAMERA25's 300k frames, so
not the default) and keeps the frames that fail validation in :attr:`NocsDataset.report`
instead of raising; without it, a bad frame raises when its sample is asked for.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from pipspose.data.layout import no_nocs_frames
from pipspose.data.nocs_io import NocsFrame, read_nocs_frame
from pipspose.data.pointsample import subsample_indices
from pipspose.data.types import BadFrame, Sample, crop_around_mask
from pipspose.errors import DataFormatError, InputError
from pipspose.geometry.camera import BackprojectedPoints, backproject
from pipspose.geometry.symmetry import CLASS_NAMES, Symmetry
from pipspose.nn.colour import pixel_colours

__all__ = [
    "NocsModel",
    "NocsDataset",
    "read_nocs_extents",
    "read_nocs_model",
    "sample_from_nocs_frame",
    "item_generator",
    "observe_masked",
    "split_similarity",
]

log = logging.getLogger(__name__)


@dataclass
class NocsModel:
    """A model read from ``obj_models``: ``vertices (V, 3)``, ``faces (F, 3)``,
    ``extents (3,)`` in the model's units, canonical frame (z already un-flipped)."""

    vertices: np.ndarray
    faces: np.ndarray
    extents: np.ndarray
    source: str = field(default="")


def read_nocs_extents(path: Path | str, style: str = "real") -> np.ndarray:
    """Extents ``(3,)`` of an ``obj_models`` model from its text file (REAL
    ``<name>.txt`` / ``<name>_norm.txt``, CAMERA ``bbox.txt``: row0 - row1)."""
    path = Path(path)
    if style == "real":
        cands = [path.with_suffix(".txt"), path.with_name(path.stem + "_norm.txt")]
    else:
        cands = [path.parent / "bbox.txt"]
    txt = next((c for c in cands if c.is_file()), None)
    if txt is None:
        raise DataFormatError(cands[0], "missing extents file of the model")
    try:
        vals = np.loadtxt(txt, dtype=np.float64, ndmin=1)
    except ValueError as err:
        raise DataFormatError(txt, f"cannot parse numbers ({err})") from err
    ext = vals.reshape(-1)[:3] if style == "real" else None
    if style == "camera":
        if vals.shape != (2, 3):
            raise DataFormatError(txt, f"bbox.txt must hold 2 rows of 3, got shape {vals.shape}")
        ext = vals[0] - vals[1]
    if ext is None or ext.shape != (3,) or not (ext > 0).all():
        raise DataFormatError(txt, f"extents must be 3 positive numbers, got {vals.ravel()}")
    return ext


def read_nocs_model(path: Path | str, style: str = "real") -> NocsModel:
    """Read an ``obj_models`` ``.obj`` (vertices and triangular/polygon faces) and its
    extents; CAMERA meshes get their z axis flipped back."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, "missing model file")
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        parts = line.split()
        try:
            if parts and parts[0] == "v":
                verts.append([float(p) for p in parts[1:4]])
            elif parts and parts[0] == "f":
                idx = [int(p.split("/")[0]) for p in parts[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
        except ValueError:
            raise DataFormatError(path, f"line {n} {line!r} is not a valid OBJ record") from None
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(v) == 0 or len(f) == 0:
        raise DataFormatError(path, "no vertices or faces (truncated OBJ?)")
    if style == "camera":
        v = v * np.array([1.0, 1.0, -1.0])
    return NocsModel(v, f, read_nocs_extents(path, style), str(path))


def item_generator(seed: int, index: int) -> torch.Generator:
    """The generator of item ``index``: the same draws whatever the order or worker.

    >>> int(torch.randint(0, 100, (1,), generator=item_generator(0, 5))) == int(
    ...     torch.randint(0, 100, (1,), generator=item_generator(0, 5)))
    True
    """
    return torch.Generator().manual_seed(int(seed) * 1_000_003 + int(index))


def split_similarity(RT: np.ndarray, where: str) -> tuple[np.ndarray, float, np.ndarray]:
    """``(R, s, t)`` of a ``[s R | t]`` matrix; ``R`` re-orthonormalised (pickles hold
    float32)."""
    sR = np.asarray(RT, dtype=np.float64)[:3, :3]
    det = float(np.linalg.det(sR)) if np.isfinite(sR).all() else float("nan")
    if not det > 0:
        raise DataFormatError(where, f"pose [sR|t] has det(sR) = {det}: not a similarity")
    s = det ** (1.0 / 3.0)
    u, _, vt = np.linalg.svd(sR / s)
    return u @ vt, s, np.asarray(RT, dtype=np.float64)[:3, 3]


def observe_masked(depth_m: np.ndarray, mask: np.ndarray, K: np.ndarray) -> BackprojectedPoints:
    """:func:`pipspose.geometry.camera.backproject` of the mask's bounding box only.

    Cropping the image and shifting the principal point gives the same points and
    pixels as the full image, at a fraction of the cost (loaders call this per object).

    Args:
        depth_m: ``(H, W)`` metres. mask: ``(H, W)`` bool. K: ``(3, 3)``.
    Returns:
        ``BackprojectedPoints`` with ``points (N, 3)`` float64 and ``pixels (N, 2)``
        ``(u, v)`` in the full image.
    """
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return BackprojectedPoints(
            torch.zeros(0, 3, dtype=torch.float64), torch.zeros(0, 2, dtype=torch.int64)
        )
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    Kc = np.array(K, dtype=np.float64)
    Kc[0, 2] -= x0
    Kc[1, 2] -= y0
    obs = backproject(
        torch.from_numpy(np.ascontiguousarray(depth_m[y0:y1, x0:x1])),
        torch.from_numpy(np.ascontiguousarray(mask[y0:y1, x0:x1])),
        torch.from_numpy(Kc),
    )
    return BackprojectedPoints(obs.points, obs.pixels + torch.tensor([x0, y0]))


def sample_from_nocs_frame(
    frame: NocsFrame,
    inst_id: int,
    n_points: int,
    generator: torch.Generator,
    method: str = "fps",
    crop_size: int | None = None,
    source: str = "",
    min_points: int = 32,
) -> Sample:
    """The :class:`Sample` of instance ``inst_id`` of a frame.

    Args:
        n_points: ``N``, the number of points after subsampling.
        method: ``"fps"`` or ``"random"``.
        crop_size: side of the square RGB crop, or ``None`` for the mask's box.
        min_points: fewer valid depth pixels than this raise :class:`DataFormatError`.
    Returns:
        a :class:`Sample` whose ``points``, ``pixels``, ``canonical`` have ``N`` rows.
    """
    inst = next((i for i in frame.instances if i.inst_id == inst_id), None)
    if inst is None:
        ids = [i.inst_id for i in frame.instances]
        raise DataFormatError(
            source,
            f"instance {inst_id} is not in the frame (ids {ids}; "
            "instances with empty masks are dropped with drop_empty=True)",
        )
    if inst.cls_id <= 0 or inst.cls_id >= len(CLASS_NAMES):
        raise InputError(f"instance {inst_id} of {source!r} has class {inst.cls_id}, not 1..6")
    sel = frame.mask == inst_id
    obs = observe_masked(frame.depth_mm.astype(np.float64) / 1000.0, sel, frame.K)
    if obs.points.shape[0] < min_points:
        raise DataFormatError(
            source,
            f"instance {inst_id} has {obs.points.shape[0]} pixels with depth, "
            f"fewer than min_points={min_points}",
        )
    idx = subsample_indices(obs.points, n_points, method, generator)
    pix = obs.pixels[idx].numpy()
    R, s, t = split_similarity(inst.RT, source)
    return Sample(
        points=obs.points[idx].numpy(),
        rgb_crop=crop_around_mask(frame.rgb, sel, size=crop_size),
        K=frame.K,
        R=R,
        t=t,
        scale=s,
        size=s * np.asarray(inst.scales, dtype=np.float64),
        category=CLASS_NAMES[inst.cls_id],
        obj_id=None,
        symmetry=Symmetry.from_nocs_class(inst.cls_id, inst.handle_visibility),
        visibility=inst.visib_fract,
        pixels=pix.astype(np.float64),
        source=source,
        colors=pixel_colours(frame.rgb, pix),
        canonical=frame.coord[pix[:, 1], pix[:, 0]],
    )


@dataclass
class _FrameRef:
    folder: Path
    index: int
    name: str  # relative stem, e.g. "scene_1/0000"
    inst_ids: list[int] = field(default_factory=list)


class NocsDataset(torch.utils.data.Dataset):
    """Samples of every object instance of every NOCS frame under ``folder``.

    Args:
        folder: a split folder (``Real/test``, ``CAMERA/val``, a synthetic subset) or
            a single scene folder; frames are found recursively.
        kind: ``"real"`` or ``"camera"`` (depth encoding, default intrinsics).
        n_points: ``N`` points per sample.
        sampling: ``"fps"`` or ``"random"``.
        seed: items are drawn with :func:`item_generator` ``(seed, index)``.
        crop_size: square RGB crop side, ``None`` for the mask box.
        K: ``(3, 3)`` intrinsics overriding the file's and the kind's default.
        models_dir: ``obj_models/<subset>`` with the extents files, used when a frame
            has no pose file (the pose is then fitted; see :mod:`pipspose.data.nocs_io`).
        gts_dir: folder of NOCS ``results_*.pkl`` pickles, read only if
            ``trust_pickle``.
        skip_bad: validate every frame now and skip (and report) the bad ones.
        drop_empty: drop meta instances with no mask pixel instead of failing the frame.
        min_points: instances with fewer depth pixels are bad (skipped with ``skip_bad``).
    """

    def __init__(
        self,
        folder: Path | str,
        kind: str = "real",
        n_points: int = 1024,
        sampling: str = "fps",
        seed: int = 0,
        crop_size: int | None = None,
        K: np.ndarray | None = None,
        models_dir: Path | str | None = None,
        gts_dir: Path | str | None = None,
        trust_pickle: bool = False,
        skip_bad: bool = False,
        drop_empty: bool = False,
        min_points: int = 32,
    ) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise DataFormatError(self.folder, "dataset folder not found")
        if kind not in ("real", "camera") or sampling not in ("fps", "random"):
            raise InputError(
                f"kind must be real|camera and sampling fps|random, got {kind!r}, {sampling!r}"
            )
        self.kind, self.n_points, self.sampling, self.seed = kind, n_points, sampling, seed
        self.crop_size, self.K, self.min_points = crop_size, K, min_points
        self.models_dir = None if models_dir is None else Path(models_dir)
        self.gts_dir = None if gts_dir is None else Path(gts_dir)
        self.trust_pickle, self.drop_empty = trust_pickle, drop_empty
        self.report: list[BadFrame] = []
        self._extents: dict[str, np.ndarray] = {}
        self._cache: tuple[int, NocsFrame] | None = None
        self.frames = self._find_frames()
        self.items: list[tuple[int, int]] = []
        for f, ref in enumerate(self.frames):
            if skip_bad:
                try:
                    ref.inst_ids = self._check_frame(f)
                except DataFormatError as err:
                    self.report.append(BadFrame(str(ref.folder / f"{ref.index:04d}"), str(err)))
                    continue
            self.items.extend((f, i) for i in ref.inst_ids)
        if self.report:
            log.warning("skipped %d bad frames of %s", len(self.report), self.folder)

    def _find_frames(self) -> list[_FrameRef]:
        refs = []
        for meta in sorted(self.folder.rglob("*_meta.txt")):
            stem = meta.name[: -len("_meta.txt")]
            if not stem.isdigit():
                continue
            ids = []
            for line in meta.read_text().splitlines():
                parts = line.split()
                if len(parts) >= 3 and parts[1].isdigit() and int(parts[1]) > 0:
                    ids.append(int(parts[0]))
            rel = meta.parent.relative_to(self.folder) / stem
            refs.append(_FrameRef(meta.parent, int(stem), rel.as_posix(), ids))
        if not refs:
            raise no_nocs_frames(self.folder)
        return refs

    def _model_extents(self, names: list[str]) -> dict[str, np.ndarray] | None:
        if self.models_dir is None:
            return None
        for name in names:
            if name not in self._extents:
                if self.kind == "real":
                    path, style = self.models_dir / f"{name}.obj", "real"
                else:
                    path, style = self.models_dir / name / "model.obj", "camera"
                self._extents[name] = read_nocs_extents(path, style)
        return self._extents

    def _pickle_for(self, ref: _FrameRef) -> Path | None:
        if self.gts_dir is None:
            return None
        hits = sorted(self.gts_dir.glob(f"results_*_{ref.folder.name}_{ref.index:04d}.pkl"))
        if len(hits) != 1:
            raise DataFormatError(
                self.gts_dir,
                f"expected one results_*_{ref.folder.name}_{ref.index:04d}.pkl, found {len(hits)}",
            )
        return hits[0]

    def read_frame(self, f: int) -> NocsFrame:
        """The validated frame number ``f`` (the last one read is cached)."""
        if self._cache is not None and self._cache[0] == f:
            return self._cache[1]
        ref = self.frames[f]
        stem = ref.folder / f"{ref.index:04d}"
        names = []  # Extents matter only for objects whose pose must be fitted.
        if not Path(f"{stem}_gt.json").is_file():
            for line in Path(f"{stem}_meta.txt").read_text().splitlines():
                parts = line.split()
                if len(parts) in (3, 4) and parts[1].isdigit() and int(parts[1]) > 0:
                    names.append(parts[2] if len(parts) == 3 else f"{parts[2]}/{parts[3]}")
        frame = read_nocs_frame(
            ref.folder,
            ref.index,
            self.kind,
            self.K,
            gts_pickle=self._pickle_for(ref),
            trust_pickle=self.trust_pickle,
            model_extents=self._model_extents(names),
            drop_empty=self.drop_empty,
        )
        self._cache = (f, frame)
        return frame

    def _check_frame(self, f: int) -> list[int]:
        frame = self.read_frame(f)
        ids = []
        for inst in frame.instances:
            if inst.cls_id <= 0:
                continue
            n = int(((frame.mask == inst.inst_id) & (frame.depth_mm > 0)).sum())
            if n < self.min_points:
                raise DataFormatError(
                    f"{self.frames[f].name}",
                    f"instance {inst.inst_id} has {n} pixels with "
                    f"depth, fewer than min_points={self.min_points}",
                )
            ids.append(inst.inst_id)
        return ids

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> Sample:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} samples")
        i %= len(self)
        f, inst_id = self.items[i]
        ref = self.frames[f]
        return sample_from_nocs_frame(
            self.read_frame(f),
            inst_id,
            self.n_points,
            item_generator(self.seed, i),
            self.sampling,
            self.crop_size,
            f"{self.folder / ref.name}#inst{inst_id}",
            self.min_points,
        )

    def __iter__(self) -> Iterator[Sample]:
        for i in range(len(self)):
            yield self[i]
