"""Low-level readers and writers of the BOP dataset format (millimetres on disk).

Files and layout (https://github.com/thodan/bop_toolkit, ``docs/bop_datasets_format.md``):

* ``<split>/<scene_id:06d>/scene_camera.json``: ``{im_id: {cam_K, depth_scale,
  [cam_R_w2c, cam_t_w2c]}}``, ``cam_K`` 9 numbers row-major.
* ``<split>/<scene_id:06d>/scene_gt.json``: ``{im_id: [{obj_id, cam_R_m2c, cam_t_m2c}]}``;
  the list index is the ``gt_id``; ``cam_R_m2c`` 9 numbers row-major, ``cam_t_m2c`` mm.
* ``<split>/<scene_id:06d>/scene_gt_info.json``: ``{im_id: [{bbox_obj, bbox_visib,
  px_count_all, px_count_valid, px_count_visib, visib_fract}]}``, boxes ``[x, y, w, h]``.
* ``models[_eval]/models_info.json``: ``{obj_id: {diameter, min_x/y/z, size_x/y/z,
  [symmetries_discrete], [symmetries_continuous]}}``.
* ``test_targets_bop19.json``: ``[{scene_id, im_id, obj_id, inst_count}]``.
* ``<split>/<scene_id:06d>/depth/<im_id:06d>.png``: uint16, ``value * depth_scale`` = mm.
* ``models[_eval]/obj_<obj_id:06d>.ply``: the mesh in millimetres.

Readers return small frozen dataclasses holding ``float64`` numpy arrays, with every JSON
key converted to ``int``; any malformed entry raises :class:`DataFormatError` naming the
file, the scene/image/instance and the field. Writers are atomic
(:func:`pipspose.utils.atomic.atomic_write_bytes`, re-exported here).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipspose.errors import DataFormatError, InputError
from pipspose.utils.atomic import atomic_write_bytes, atomic_write_json

__all__ = [
    "CameraInfo",
    "GtPose",
    "GtInfo",
    "ContinuousSymmetry",
    "ModelInfo",
    "Target",
    "PlyModel",
    "scene_dir",
    "depth_path",
    "model_path",
    "models_info_path",
    "list_scene_ids",
    "atomic_write_bytes",
    "read_scene_camera",
    "write_scene_camera",
    "read_scene_gt",
    "write_scene_gt",
    "read_scene_gt_info",
    "write_scene_gt_info",
    "read_models_info",
    "write_models_info",
    "read_targets",
    "write_targets",
    "read_ply_model",
    "write_ply_model",
    "read_depth_png",
    "write_depth_png",
]

PathLike = str | os.PathLike[str]

#: Largest ``|R^T R - I|`` accepted for a rotation read from a file; BOP stores rotations
#: with ~8 significant digits, so real files are far inside this.
ROTATION_TOL = 1e-2


# --------------------------------------------------------------------------- records
@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class CameraInfo:
    """One image's camera: ``K`` (3, 3), ``depth_scale`` (mm per PNG unit), and the
    optional world-to-camera pose ``R_w2c`` (3, 3), ``t_w2c`` (3,) in mm."""

    K: np.ndarray
    depth_scale: float = 1.0
    R_w2c: np.ndarray | None = None
    t_w2c: np.ndarray | None = None


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class GtPose:
    """One ground-truth instance: ``x_cam = R @ x_model + t``, ``R`` (3, 3), ``t`` (3,) mm."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class GtInfo:
    """Visibility statistics of one ground-truth instance (boxes ``[x, y, w, h]``)."""

    bbox_obj: np.ndarray
    bbox_visib: np.ndarray
    px_count_all: int
    px_count_valid: int
    px_count_visib: int
    visib_fract: float


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class ContinuousSymmetry:
    """A continuous rotational symmetry: ``axis`` (3,) through ``offset`` (3,) mm."""

    axis: np.ndarray
    offset: np.ndarray


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class ModelInfo:
    """One entry of ``models_info.json``: ``diameter`` mm, ``min_xyz`` (3,), ``size_xyz``
    (3,), ``symmetries_discrete`` (D, 4, 4) mm and ``symmetries_continuous``."""

    diameter: float
    min_xyz: np.ndarray
    size_xyz: np.ndarray
    symmetries_discrete: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    symmetries_continuous: tuple[ContinuousSymmetry, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (as in ``models_info.json``), e.g. for
        :func:`pipspose.geometry.symmetry.bop_symmetry_transforms`."""
        out: dict[str, Any] = {"diameter": float(self.diameter)}
        for i, ax in enumerate("xyz"):
            out[f"min_{ax}"] = float(self.min_xyz[i])
            out[f"size_{ax}"] = float(self.size_xyz[i])
        if len(self.symmetries_discrete):
            out["symmetries_discrete"] = [m.reshape(16).tolist() for m in self.symmetries_discrete]
        if self.symmetries_continuous:
            out["symmetries_continuous"] = [
                {"axis": s.axis.tolist(), "offset": s.offset.tolist()}
                for s in self.symmetries_continuous
            ]
        return out


@dataclass(frozen=True)
class Target:
    """One BOP19 estimation target: ``inst_count`` instances of ``obj_id`` in an image."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class PlyModel:
    """A triangle mesh in millimetres: ``vertices`` (V, 3) float64, ``faces`` (F, 3) int64."""

    vertices: np.ndarray
    faces: np.ndarray


# --------------------------------------------------------------------------- paths
def scene_dir(root: PathLike, split: str, scene_id: int) -> Path:
    """``<root>/<split>/<scene_id:06d>``.

    >>> scene_dir("lmo", "test", 2).as_posix()
    'lmo/test/000002'
    """
    return Path(root) / split / f"{int(scene_id):06d}"


def depth_path(root: PathLike, split: str, scene_id: int, im_id: int) -> Path:
    """``<root>/<split>/<scene_id:06d>/depth/<im_id:06d>.png``."""
    return scene_dir(root, split, scene_id) / "depth" / f"{int(im_id):06d}.png"


def model_path(root: PathLike, obj_id: int, models: str = "models_eval") -> Path:
    """``<root>/<models>/obj_<obj_id:06d>.ply`` (``models`` or ``models_eval``).

    >>> model_path("lmo", 5).as_posix()
    'lmo/models_eval/obj_000005.ply'
    """
    return Path(root) / models / f"obj_{int(obj_id):06d}.ply"


def models_info_path(root: PathLike, models: str = "models_eval") -> Path:
    """``<root>/<models>/models_info.json``."""
    return Path(root) / models / "models_info.json"


def list_scene_ids(root: PathLike, split: str) -> list[int]:
    """Sorted ids of the 6-digit scene folders under ``<root>/<split>``."""
    d = Path(root) / split
    if not d.is_dir():
        raise DataFormatError(d, "split folder not found (expected <dataset>/<split>/<scene_id>/)")
    return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())


# --------------------------------------------------------------------------- helpers
def _load_json(path: PathLike) -> Any:
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, "file not found")
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as err:
        raise DataFormatError(path, f"invalid JSON: {err}") from None
    except UnicodeDecodeError as err:
        raise DataFormatError(path, f"not UTF-8 text: {err}") from None


def _int_key(path: Path, key: str, what: str) -> int:
    try:
        return int(key)
    except ValueError:
        raise DataFormatError(path, f"{what} key {key!r} is not an integer") from None


def _dict_of(path: Path, data: Any, what: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise DataFormatError(path, f"expected a JSON object of {what}, got {type(data).__name__}")
    return data


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _numbers(path: Path, where: str, entry: Mapping[str, Any], name: str, n: int) -> np.ndarray:
    if name not in entry:
        raise DataFormatError(path, f"{where}: missing field {name}")
    value = entry[name]
    if not isinstance(value, list) or not all(_is_number(x) for x in value):
        raise DataFormatError(path, f"{where}: field {name} must be a list of {n} finite numbers")
    if len(value) != n:
        raise DataFormatError(path, f"{where}: field {name} has {len(value)} numbers, expected {n}")
    return np.asarray(value, dtype=np.float64)


def _scalar(path: Path, where: str, entry: Mapping[str, Any], name: str, integer: bool) -> Any:
    if name not in entry:
        raise DataFormatError(path, f"{where}: missing field {name}")
    value = entry[name]
    if integer and not (isinstance(value, int) and not isinstance(value, bool)):
        raise DataFormatError(path, f"{where}: field {name} must be an integer, got {value!r}")
    if not _is_number(value):
        raise DataFormatError(path, f"{where}: field {name} must be a finite number, got {value!r}")
    return int(value) if integer else float(value)


def _rotation(path: Path, where: str, entry: Mapping[str, Any], name: str) -> np.ndarray:
    R = _numbers(path, where, entry, name, 9).reshape(3, 3)
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > ROTATION_TOL or np.linalg.det(R) < 0:
        raise DataFormatError(
            path,
            f"{where}: field {name} is not a rotation (|R^T R - I| = {err:.3g}, "
            f"det = {np.linalg.det(R):.3g}; expected a proper orthonormal 3x3, row-major)",
        )
    return R


def _per_image_lists(
    path: PathLike, parse: Callable[[Path, str, Mapping[str, Any]], Any]
) -> dict[int, list[Any]]:
    p = Path(path)
    data = _dict_of(p, _load_json(p), "images")
    scene = p.parent.name
    out: dict[int, list[Any]] = {}
    for key, items in data.items():
        im_id = _int_key(p, key, "image")
        if not isinstance(items, list):
            raise DataFormatError(p, f"scene {scene} image {im_id}: expected a list of instances")
        parsed = []
        for gt_id, entry in enumerate(items):
            where = f"scene {scene} image {im_id} gt {gt_id}"
            if not isinstance(entry, dict):
                raise DataFormatError(p, f"{where}: expected a JSON object")
            parsed.append(parse(p, where, entry))
        out[im_id] = parsed
    return dict(sorted(out.items()))


# --------------------------------------------------------------------------- scene files
def read_scene_camera(path: PathLike) -> dict[int, CameraInfo]:
    """Read ``scene_camera.json`` into ``{im_id: CameraInfo}``.

    ``depth_scale`` defaults to 1.0 when absent (datasets without depth omit it).
    """
    p = Path(path)
    data = _dict_of(p, _load_json(p), "images")
    out: dict[int, CameraInfo] = {}
    for key, entry in data.items():
        im_id = _int_key(p, key, "image")
        where = f"scene {p.parent.name} image {im_id}"
        if not isinstance(entry, dict):
            raise DataFormatError(p, f"{where}: expected a JSON object")
        K = _numbers(p, where, entry, "cam_K", 9).reshape(3, 3)
        if not (K[0, 0] > 0 and K[1, 1] > 0 and np.array_equal(K[2], [0.0, 0.0, 1.0])):
            raise DataFormatError(
                p,
                f"{where}: field cam_K must be [fx 0 cx 0 fy cy 0 0 1] with fx, fy > 0, "
                f"got {K.reshape(9).tolist()}",
            )
        scale = _scalar(p, where, entry, "depth_scale", False) if "depth_scale" in entry else 1.0
        if scale <= 0:
            raise DataFormatError(p, f"{where}: field depth_scale must be > 0, got {scale}")
        R = t = None
        if "cam_R_w2c" in entry or "cam_t_w2c" in entry:
            R = _rotation(p, where, entry, "cam_R_w2c")
            t = _numbers(p, where, entry, "cam_t_w2c", 3)
        out[im_id] = CameraInfo(K=K, depth_scale=scale, R_w2c=R, t_w2c=t)
    return dict(sorted(out.items()))


def write_scene_camera(path: PathLike, cameras: Mapping[int, CameraInfo]) -> None:
    """Write ``{im_id: CameraInfo}`` as ``scene_camera.json`` (atomic)."""
    out: dict[str, Any] = {}
    for im_id in sorted(cameras):
        c = cameras[im_id]
        e: dict[str, Any] = {
            "cam_K": np.asarray(c.K, dtype=np.float64).reshape(9).tolist(),
            "depth_scale": float(c.depth_scale),
        }
        if c.R_w2c is not None and c.t_w2c is not None:
            e["cam_R_w2c"] = np.asarray(c.R_w2c, dtype=np.float64).reshape(9).tolist()
            e["cam_t_w2c"] = np.asarray(c.t_w2c, dtype=np.float64).reshape(3).tolist()
        out[str(int(im_id))] = e
    atomic_write_json(path, out)


def _parse_gt(p: Path, where: str, e: Mapping[str, Any]) -> GtPose:
    return GtPose(
        obj_id=_scalar(p, where, e, "obj_id", True),
        R=_rotation(p, where, e, "cam_R_m2c"),
        t=_numbers(p, where, e, "cam_t_m2c", 3),
    )


def read_scene_gt(path: PathLike) -> dict[int, list[GtPose]]:
    """Read ``scene_gt.json`` into ``{im_id: [GtPose, ...]}`` (list index = ``gt_id``).

    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "000001" / "scene_gt.json"
    >>> write_scene_gt(p, {3: [GtPose(5, np.eye(3), np.array([0.0, 0.0, 700.0]))]})
    >>> gt = read_scene_gt(p)
    >>> list(gt), gt[3][0].obj_id, gt[3][0].t.tolist()
    ([3], 5, [0.0, 0.0, 700.0])
    """
    return _per_image_lists(path, _parse_gt)


def write_scene_gt(path: PathLike, scene_gt: Mapping[int, Sequence[GtPose]]) -> None:
    """Write ``{im_id: [GtPose]}`` as ``scene_gt.json`` (atomic)."""
    out = {
        str(int(im_id)): [
            {
                "cam_R_m2c": np.asarray(g.R, dtype=np.float64).reshape(9).tolist(),
                "cam_t_m2c": np.asarray(g.t, dtype=np.float64).reshape(3).tolist(),
                "obj_id": int(g.obj_id),
            }
            for g in scene_gt[im_id]
        ]
        for im_id in sorted(scene_gt)
    }
    atomic_write_json(path, out)


def _parse_gt_info(p: Path, where: str, e: Mapping[str, Any]) -> GtInfo:
    box_obj = _numbers(p, where, e, "bbox_obj", 4).astype(np.int64)
    box_visib = _numbers(p, where, e, "bbox_visib", 4).astype(np.int64)
    n_all, n_valid, n_visib = (
        _scalar(p, where, e, f"px_count_{k}", True) for k in ("all", "valid", "visib")
    )
    fract = _scalar(p, where, e, "visib_fract", False)
    if not 0.0 <= fract <= 1.0:
        raise DataFormatError(p, f"{where}: field visib_fract must be in [0, 1], got {fract}")
    return GtInfo(box_obj, box_visib, n_all, n_valid, n_visib, fract)


def read_scene_gt_info(path: PathLike) -> dict[int, list[GtInfo]]:
    """Read ``scene_gt_info.json`` into ``{im_id: [GtInfo, ...]}`` (index = ``gt_id``)."""
    return _per_image_lists(path, _parse_gt_info)


def write_scene_gt_info(path: PathLike, scene_gt_info: Mapping[int, Sequence[GtInfo]]) -> None:
    """Write ``{im_id: [GtInfo]}`` as ``scene_gt_info.json`` (atomic)."""
    out = {
        str(int(im_id)): [
            {
                "bbox_obj": [int(v) for v in g.bbox_obj],
                "bbox_visib": [int(v) for v in g.bbox_visib],
                "px_count_all": int(g.px_count_all),
                "px_count_valid": int(g.px_count_valid),
                "px_count_visib": int(g.px_count_visib),
                "visib_fract": float(g.visib_fract),
            }
            for g in scene_gt_info[im_id]
        ]
        for im_id in sorted(scene_gt_info)
    }
    atomic_write_json(path, out)


# --------------------------------------------------------------------------- models info
def read_models_info(path: PathLike) -> dict[int, ModelInfo]:
    """Read ``models_info.json`` into ``{obj_id: ModelInfo}``."""
    p = Path(path)
    data = _dict_of(p, _load_json(p), "objects")
    out: dict[int, ModelInfo] = {}
    for key, e in data.items():
        obj_id = _int_key(p, key, "object")
        where = f"object {obj_id}"
        if not isinstance(e, dict):
            raise DataFormatError(p, f"{where}: expected a JSON object")
        diameter = _scalar(p, where, e, "diameter", False)
        if diameter <= 0:
            raise DataFormatError(p, f"{where}: field diameter must be > 0 mm, got {diameter}")
        mins = np.array([_scalar(p, where, e, f"min_{a}", False) for a in "xyz"])
        sizes = np.array([_scalar(p, where, e, f"size_{a}", False) for a in "xyz"])
        disc = e.get("symmetries_discrete", [])
        if not isinstance(disc, list):
            raise DataFormatError(p, f"{where}: field symmetries_discrete must be a list")
        mats = [
            _numbers(p, where, {f"symmetries_discrete[{i}]": m}, f"symmetries_discrete[{i}]", 16)
            for i, m in enumerate(disc)
        ]
        cont = e.get("symmetries_continuous", [])
        if not isinstance(cont, list) or not all(isinstance(c, dict) for c in cont):
            raise DataFormatError(
                p, f"{where}: field symmetries_continuous must be a list of {{axis, offset}}"
            )
        conts = tuple(
            ContinuousSymmetry(
                axis=_numbers(p, f"{where} symmetries_continuous[{i}]", c, "axis", 3),
                offset=_numbers(p, f"{where} symmetries_continuous[{i}]", c, "offset", 3),
            )
            for i, c in enumerate(cont)
        )
        out[obj_id] = ModelInfo(
            diameter=diameter,
            min_xyz=mins,
            size_xyz=sizes,
            symmetries_discrete=np.stack(mats).reshape(-1, 4, 4) if mats else np.zeros((0, 4, 4)),
            symmetries_continuous=conts,
        )
    return dict(sorted(out.items()))


def write_models_info(path: PathLike, models_info: Mapping[int, ModelInfo]) -> None:
    """Write ``{obj_id: ModelInfo}`` as ``models_info.json`` (atomic)."""
    atomic_write_json(path, {str(int(k)): models_info[k].to_dict() for k in sorted(models_info)})


# --------------------------------------------------------------------------- targets
def read_targets(path: PathLike) -> list[Target]:
    """Read ``test_targets_bop19.json`` (a list of ``{scene_id, im_id, obj_id, inst_count}``)."""
    p = Path(path)
    data = _load_json(p)
    if not isinstance(data, list):
        raise DataFormatError(p, f"expected a JSON list of targets, got {type(data).__name__}")
    out = []
    seen: set[tuple[int, int, int]] = set()
    for i, e in enumerate(data):
        where = f"target {i}"
        if not isinstance(e, dict):
            raise DataFormatError(p, f"{where}: expected a JSON object")
        t = Target(*(_scalar(p, where, e, k, True) for k in Target.__dataclass_fields__))
        if t.inst_count < 1:
            raise DataFormatError(p, f"{where}: field inst_count must be >= 1, got {t.inst_count}")
        key = (t.scene_id, t.im_id, t.obj_id)
        if key in seen:
            raise DataFormatError(
                p, f"{where}: duplicate target scene {key[0]} image {key[1]} object {key[2]}"
            )
        seen.add(key)
        out.append(t)
    return out


def write_targets(path: PathLike, targets: Sequence[Target]) -> None:
    """Write targets as ``test_targets_bop19.json`` (atomic)."""
    atomic_write_json(
        path,
        [
            {
                "im_id": t.im_id,
                "inst_count": t.inst_count,
                "obj_id": t.obj_id,
                "scene_id": t.scene_id,
            }
            for t in targets
        ],
    )


# --------------------------------------------------------------------------- PLY
def read_ply_model(path: PathLike) -> PlyModel:
    """Read a PLY triangle mesh (ascii or binary), vertices in mm, vertex order kept."""
    import trimesh  # lazy: only the I/O of meshes needs it

    p = Path(path)
    if not p.is_file():
        raise DataFormatError(p, "model file not found")
    try:
        mesh = trimesh.load(p, file_type="ply", process=False, force="mesh")
    except Exception as err:  # trimesh raises many types for a malformed file
        raise DataFormatError(p, f"cannot parse PLY: {err}") from None
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    f = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise DataFormatError(p, f"expected (V, 3) vertices with V > 0, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise DataFormatError(p, "vertices contain NaN or inf")
    if f.size and (f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= len(v)):
        raise DataFormatError(p, f"faces must be (F, 3) indices into {len(v)} vertices")
    return PlyModel(vertices=v, faces=f.reshape(-1, 3))


def write_ply_model(
    path: PathLike, vertices: np.ndarray, faces: np.ndarray, binary: bool = True
) -> None:
    """Write a triangle mesh (``vertices`` (V, 3) mm, ``faces`` (F, 3)) as PLY (atomic)."""
    import trimesh

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
        raise InputError(f"vertices must be a finite (V, 3) array, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and (f.min() < 0 or f.max() >= len(v))):
        raise InputError(f"faces must be (F, 3) indices into {len(v)} vertices, got {f.shape}")
    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
    data = mesh.export(file_type="ply", encoding="binary" if binary else "ascii")
    if isinstance(data, str):
        data = data.encode("ascii")
    if not isinstance(data, bytes):
        raise InputError(f"trimesh exported {type(data).__name__}, expected PLY bytes")
    atomic_write_bytes(path, data)


# --------------------------------------------------------------------------- depth
def read_depth_png(path: PathLike, depth_scale: float = 1.0) -> np.ndarray:
    """Read a BOP depth PNG (16-bit) as millimetres, ``value * depth_scale``.

    Returns:
        ``(H, W)`` float64 mm, 0 where the sensor has no depth.
    """
    from PIL import Image

    p = Path(path)
    if not p.is_file():
        raise DataFormatError(p, "depth image not found")
    if not (depth_scale > 0 and math.isfinite(depth_scale)):
        raise InputError(f"depth_scale must be a positive number, got {depth_scale!r}")
    try:
        with Image.open(p) as im:
            mode = im.mode
            arr = np.asarray(im)
    except OSError as err:
        raise DataFormatError(p, f"cannot read image: {err}") from None
    if mode not in ("I;16", "I;16B", "I;16L", "I") or arr.ndim != 2:
        raise DataFormatError(p, f"expected a single-channel 16-bit depth PNG, got mode {mode}")
    return arr.astype(np.float64) * float(depth_scale)


def write_depth_png(path: PathLike, depth_mm: np.ndarray, depth_scale: float = 1.0) -> None:
    """Write ``(H, W)`` depth in mm as a uint16 PNG holding ``round(depth / depth_scale)``."""
    import io

    from PIL import Image

    d = np.asarray(depth_mm, dtype=np.float64)
    if d.ndim != 2 or not np.all(np.isfinite(d)) or d.min(initial=0.0) < 0:
        raise InputError(f"depth_mm must be a finite, non-negative (H, W) array, got {d.shape}")
    q = np.rint(d / float(depth_scale))
    if q.max(initial=0.0) > 65535:
        raise InputError(
            f"depth {d.max():.1f} mm / depth_scale {depth_scale} exceeds the uint16 range 65535"
        )
    buf = io.BytesIO()
    Image.fromarray(q.astype(np.uint16)).save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())
