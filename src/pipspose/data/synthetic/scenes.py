"""Scenes of the synthetic benchmark: cameras, object placement, occluders, noise.

The test subsets follow ShapeNet-C (paper, "Experimental setting"):

* ``train``: cameras with elevation in [10, 60] deg and roll in [-10, 10] deg, training
  shape parameters, light random occlusion, depth noise sigma <= 1 mm.
* ``test_holdout_pose``: elevations in [-20, 0] or [70, 85] deg and rolls with
  ``15 <= |roll| <= 40`` deg, both disjoint from training.
* ``test_novel_shape``: shape parameters outside the training range.
* ``test_occlusion``: an occluding wall between camera and object, slid by bisection
  until more than 50 % of the object's amodal pixels are hidden.
* ``test_noise``: Gaussian depth noise with sigma in [2.5, 8] mm plus the
  structured-light sensor model.

Two sizes: ``shapenet_c`` (one object, box diagonal 1 m) and ``tabletop`` (NOCS-style,
2-3 objects with diagonals 0.1-0.3 m standing on a common plane). Rendering is the
numba z-buffer :func:`pipspose.render.rasterize`; the NOCS map, instance map and a
Lambertian RGB are composed here from its face ids and barycentrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from pipspose.data.synthetic.shapes import PART_HANDLE
from pipspose.errors import DegenerateInputError, InputError
from pipspose.render import noise, rasterize
from pipspose.render.scene import render_instance_masks, render_scene

Interval = tuple[float, float]


@dataclass(frozen=True)
class SubsetSpec:
    """How the frames of one split are drawn."""

    shapes: str
    """``"train"`` or ``"novel"`` shape-parameter ranges (:mod:`.shapes`)."""
    elevation_deg: tuple[Interval, ...]
    """Union of camera elevation intervals (degrees above the object's horizon)."""
    roll_deg: tuple[Interval, ...]
    """Union of camera roll intervals (degrees about the optical axis)."""
    occlusion: str
    """``"light"`` (a wall with probability 0.3, not controlled) or ``"high"`` (> 50 %)."""
    noise_sigma_mm: Interval
    """Range of the Gaussian depth-noise standard deviation, millimetres."""
    structured_light: bool
    """Also apply the structured-light sensor model (quantised disparity, holes)."""


TRAIN_ELEVATION: tuple[Interval, ...] = ((10.0, 60.0),)
TRAIN_ROLL: tuple[Interval, ...] = ((-10.0, 10.0),)
HOLDOUT_ELEVATION: tuple[Interval, ...] = ((-20.0, 0.0), (70.0, 85.0))
HOLDOUT_ROLL: tuple[Interval, ...] = ((-40.0, -15.0), (15.0, 40.0))
LOW_NOISE: Interval = (0.0, 1.0)

SUBSETS: dict[str, SubsetSpec] = {
    "train": SubsetSpec("train", TRAIN_ELEVATION, TRAIN_ROLL, "light", LOW_NOISE, False),
    "test_holdout_pose": SubsetSpec(
        "train", HOLDOUT_ELEVATION, HOLDOUT_ROLL, "light", LOW_NOISE, False
    ),
    "test_novel_shape": SubsetSpec("novel", TRAIN_ELEVATION, TRAIN_ROLL, "light", LOW_NOISE, False),
    "test_occlusion": SubsetSpec("train", TRAIN_ELEVATION, TRAIN_ROLL, "high", LOW_NOISE, False),
    "test_noise": SubsetSpec("train", TRAIN_ELEVATION, TRAIN_ROLL, "light", (2.5, 8.0), True),
}
SCALES = ("shapenet_c", "tabletop")
HIGH_OCCLUSION = 0.5
HANDLE_VISIBLE_FRACTION = 0.05  # a sliver of handle already breaks the mug's symmetry


def uniform(generator: torch.Generator, lo: float, hi: float) -> float:
    """One number uniform in ``[lo, hi]``."""
    return lo + (hi - lo) * float(torch.rand((), generator=generator, dtype=torch.float64))


def uniform_union(generator: torch.Generator, intervals: tuple[Interval, ...]) -> float:
    """One number uniform over a union of disjoint intervals (length-weighted).

    >>> g = torch.Generator().manual_seed(0)
    >>> all(10 <= uniform_union(g, ((10.0, 20.0),)) <= 20 for _ in range(5))
    True
    """
    lengths = [hi - lo for lo, hi in intervals]
    if not intervals or min(lengths) < 0:
        raise InputError(f"intervals must be non-empty (lo, hi) pairs, got {intervals}")
    x = uniform(generator, 0.0, sum(lengths))
    for (lo, _), length in zip(intervals, lengths):
        if x <= length:
            return lo + x
        x -= length
    return intervals[-1][1]


@dataclass(frozen=True)
class Camera:
    """A camera looking at ``target`` (world, metres) from spherical coordinates."""

    elevation_deg: float
    azimuth_deg: float
    roll_deg: float
    distance: float
    target: tuple[float, float, float]


def look_at(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """World (y up) to OpenCV camera: ``x_cam = R @ x_world + t``; returns ``R`` (3, 3)
    and ``t`` (3,).

    >>> R, t = look_at(Camera(0.0, 0.0, 0.0, 2.0, (0.0, 0.0, 0.0)))
    >>> (R @ np.zeros(3) + t).round(6).tolist()
    [0.0, 0.0, 2.0]
    """
    if not cam.distance > 0:
        raise InputError(f"camera distance must be positive, got {cam.distance}")
    e, a, r = (math.radians(v) for v in (cam.elevation_deg, cam.azimuth_deg, cam.roll_deg))
    target = np.asarray(cam.target, dtype=np.float64)
    pos = target + cam.distance * np.array(
        [math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)]
    )
    z = (target - pos) / cam.distance
    down = np.array([0.0, -1.0, 0.0])
    y = down - (down @ z) * z
    if np.linalg.norm(y) < 1e-6:
        raise InputError(f"elevation {cam.elevation_deg} deg looks straight along the up axis")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    # Roll turns the image about the optical axis (positive: image rotates clockwise).
    c, s = math.cos(r), math.sin(r)
    x, y = c * x + s * y, -s * x + c * y
    R = np.stack([x, y, z])
    return R, -R @ pos


def intrinsics(width: int, height: int) -> np.ndarray:
    """CAMERA25 intrinsics (fx = 577.5 at 640x480) scaled to ``width`` x ``height``,
    ``(3, 3)``, principal point at the image centre.

    >>> intrinsics(160, 120)[0].tolist()
    [144.375, 0.0, 79.5]
    """
    f = 577.5 * width / 640.0
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


@dataclass
class PlacedObject:
    """An object instance in the world: ``x_world = scale * R @ x_canonical + t``."""

    category: str
    model_name: str
    mesh: trimesh.Trimesh
    scale: float
    R: np.ndarray
    t: np.ndarray


@dataclass
class Scene:
    """A rendered frame before it is written to disk.

    Attributes:
        rgb: ``(H, W, 3)`` uint8.
        depth_m: ``(H, W)`` float64 metres after noise, 0 = no depth.
        clean_depth_m: ``(H, W)`` float64 metres before noise.
        instance: ``(H, W)`` int64, object index ``0..O-1``, -1 background/occluder.
        coord: ``(H, W, 3)`` float32 canonical coordinates in ``[-0.5, 0.5]``.
        amodal: ``(O, H, W)`` bool, each object rendered alone.
        RT: ``(O, 4, 4)`` ``[s R | t]`` canonical to camera, metres.
        handle_fraction: ``(O,)`` visible fraction of a mug's handle pixels (1 for others).
        occlusion: ``(O,)`` ``1 - visible / amodal`` pixel fraction.
        noise_sigma_mm: the Gaussian depth-noise sigma used.
        camera: the camera.
        K: ``(3, 3)``.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    clean_depth_m: np.ndarray
    instance: np.ndarray
    coord: np.ndarray
    amodal: np.ndarray
    RT: np.ndarray
    handle_fraction: np.ndarray
    occlusion: np.ndarray
    noise_sigma_mm: float
    camera: Camera
    K: np.ndarray


def yaw(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def place_objects(
    items: list[tuple[str, str, trimesh.Trimesh, float]], scale: str, generator: torch.Generator
) -> list[PlacedObject]:
    """Place ``(category, model_name, canonical mesh, diagonal in metres)`` items.

    ``shapenet_c``: the single item at the origin. ``tabletop``: standing on ``y = 0``
    at random, non-overlapping spots (bounding circles) of a 0.5 m square. Every object
    gets a random yaw about y.

    >>> from pipspose.data.synthetic.shapes import mean_shape
    >>> g = torch.Generator().manual_seed(0)
    >>> objs = place_objects([("can", "c0", mean_shape("can"), 0.2)], "tabletop", g)
    >>> round(float((objs[0].mesh.vertices @ (0.2 * objs[0].R).T + objs[0].t)[:, 1].min()), 9)
    0.0
    """
    if scale not in SCALES:
        raise InputError(f"scale must be one of {SCALES}, got {scale!r}")
    if scale == "shapenet_c" and len(items) != 1:
        raise InputError(f"shapenet_c scenes hold exactly one object, got {len(items)}")
    placed: list[PlacedObject] = []
    for category, name, mesh, size in items:
        R = yaw(uniform(generator, 0.0, 2 * math.pi))
        if scale == "shapenet_c":
            placed.append(PlacedObject(category, name, mesh, size, R, np.zeros(3)))
            continue
        for _ in range(200):
            xz = np.array([uniform(generator, -0.25, 0.25), uniform(generator, -0.25, 0.25)])
            if all(np.hypot(*(xz - p.t[[0, 2]])) > 0.5 * (size + p.scale) for p in placed):
                break
        else:
            raise DegenerateInputError(f"cannot place {len(items)} objects without overlap")
        t = np.array([xz[0], -size * float(mesh.bounds[0, 1]), xz[1]])
        placed.append(PlacedObject(category, name, mesh, size, R, t))
    return placed


def sample_camera(
    spec: SubsetSpec, scale: str, objects: list[PlacedObject], generator: torch.Generator
) -> Camera:
    """A camera for ``spec`` that sees the objects whole (before occluders)."""
    centre = np.mean([o.t for o in objects], axis=0)
    if scale == "tabletop":
        centre = centre + np.array([0.0, 0.08, 0.0])
        dist = uniform(generator, 0.6, 0.9)
    else:
        dist = uniform(generator, 1.4, 1.9)
    jitter = np.array([uniform(generator, -1, 1) for _ in range(3)]) * 0.04 * dist
    tgt = centre + jitter
    return Camera(
        elevation_deg=uniform_union(generator, spec.elevation_deg),
        azimuth_deg=uniform(generator, 0.0, 360.0),
        roll_deg=uniform_union(generator, spec.roll_deg),
        distance=dist,
        target=(float(tgt[0]), float(tgt[1]), float(tgt[2])),
    )


def _wall(centre: np.ndarray, u: np.ndarray, edge: float, size: float) -> trimesh.Trimesh:
    """A thin square wall in the camera frame covering ``u . (p - centre) > edge``."""
    w = np.array([-u[1], u[0], 0.0])
    box = trimesh.creation.box((size, size, 0.01 * size))
    T = np.eye(4)
    T[:3, :3] = np.stack([u, w, [0.0, 0.0, 1.0]], axis=1)
    T[:3, 3] = centre + u * (edge + size / 2)
    box.apply_transform(T)
    return box


class _Parts:
    """The posed objects split into render parts (a mug's handle is its own part)."""

    def __init__(
        self,
        objects: list[PlacedObject],
        R_w2c: np.ndarray,
        t_w2c: np.ndarray,
        K: np.ndarray,
        width: int,
        height: int,
    ) -> None:
        self.K, self.size = K, (width, height)
        self.obj: list[int] = []
        self.is_handle: list[bool] = []
        self.canon: list[tuple[np.ndarray, np.ndarray]] = []
        self.cam: list[tuple[np.ndarray, np.ndarray]] = []
        self.RT = np.zeros((len(objects), 4, 4))
        for i, o in enumerate(objects):
            R, t = R_w2c @ o.R, R_w2c @ o.t + t_w2c
            self.RT[i, :3, :3], self.RT[i, :3, 3], self.RT[i, 3, 3] = o.scale * R, t, 1.0
            verts = np.asarray(o.mesh.vertices)
            verts_cam = verts @ (o.scale * R).T + t
            part_ids = np.asarray(o.mesh.metadata["part_ids"])
            for part in np.unique(part_ids):
                faces = np.asarray(o.mesh.faces)[part_ids == part]
                self.obj.append(i)
                self.is_handle.append(bool(part == PART_HANDLE))
                self.canon.append((verts, faces))
                self.cam.append((verts_cam, faces))

    def visible_count(self, occluders: list[trimesh.Trimesh], index: int) -> int:
        """Pixels of object ``index`` left visible by the other parts and ``occluders``."""
        meshes = self.cam + [(np.asarray(m.vertices), np.asarray(m.faces)) for m in occluders]
        mesh_id = rasterize(meshes, self.K, *self.size).mesh_id
        mine = [k for k, i in enumerate(self.obj) if i == index]
        return int(np.isin(mesh_id, mine).sum())


def _occluder_for(
    rend: _Parts,
    obj: PlacedObject,
    index: int,
    amodal: np.ndarray,
    high: bool,
    generator: torch.Generator,
) -> list[trimesh.Trimesh]:
    centre = rend.RT[index, :3, 3]
    radius = 0.5 * obj.scale
    lam_max = (centre[2] - 1.2 * radius) / centre[2]
    lam = uniform(generator, 0.5, 0.9) * lam_max
    phi = uniform(generator, 0.0, 2 * math.pi)
    u = np.array([math.cos(phi), math.sin(phi), 0.0])
    c, r = centre * lam, radius * lam
    if not high:
        if uniform(generator, 0.0, 1.0) > 0.3:
            return []
        return [_wall(c, u, uniform(generator, 0.2, 1.0) * r, 2 * r)]
    target = uniform(generator, 0.55, 0.85)
    total = int(amodal.sum())
    lo, hi = -1.2 * r, 1.2 * r  # occlusion(edge) falls from 1 at lo to 0 at hi
    best: tuple[float, float] | None = None
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        wall = _wall(c, u, mid, 4 * r)
        visible = rend.visible_count([wall], index)
        occ = 1.0 - visible / total
        if (
            occ > HIGH_OCCLUSION
            and visible > 0
            and (best is None or abs(occ - target) < abs(best[1] - target))
        ):
            best = (mid, occ)
        if abs(occ - target) < 0.03:
            break
        lo, hi = (mid, hi) if occ > target else (lo, mid)
    if best is None:
        raise DegenerateInputError(f"no occluder hides > 50 % of {obj.model_name} ({total} px)")
    return [_wall(c, u, best[0], 4 * r)]


def render_scene_frame(
    objects: list[PlacedObject],
    camera: Camera,
    spec: SubsetSpec,
    width: int,
    height: int,
    colours: np.ndarray,
    generator: torch.Generator,
) -> Scene:
    """Render ``objects`` seen by ``camera`` with the occluders and noise of ``spec``.

    Args:
        colours: ``(O, 3)`` float base colours in ``[0, 1]``.
    Returns:
        :class:`Scene` with ``(H, W)`` maps.
    """
    K = intrinsics(width, height)
    R_w2c, t_w2c = look_at(camera)
    parts = _Parts(objects, R_w2c, t_w2c, K, width, height)
    n_obj, n_parts = len(objects), len(parts.obj)
    identity = (1.0, np.eye(3), np.zeros(3))
    part_masks = render_instance_masks(
        parts.canon, [parts.RT[i] for i in parts.obj], K, width, height
    )
    owner = np.asarray(parts.obj)
    amodal = np.stack([part_masks[owner == i].any(axis=0) for i in range(n_obj)])
    if (amodal.sum(axis=(1, 2)) == 0).any():
        raise DegenerateInputError(f"an object is outside the image for camera {camera}")
    occluders: list[trimesh.Trimesh] = []
    for i, o in enumerate(objects):
        if spec.occlusion == "high" and i > 0:
            break  # tabletop: the wall hides the first object, the others occlude freely
        occluders += _occluder_for(parts, o, i, amodal[i], spec.occlusion == "high", generator)
    meshes = parts.canon + [(np.asarray(m.vertices), np.asarray(m.faces)) for m in occluders]
    poses = [parts.RT[i] for i in parts.obj] + [identity] * len(occluders)
    ids = list(range(1, len(meshes) + 1))
    grey = np.full((len(occluders), 3), 0.6)
    out = render_scene(
        meshes,
        poses,
        K,
        width,
        height,
        ids,
        is_target=[True] * n_parts + [False] * len(occluders),
        colors=np.concatenate([colours[owner], grey]),
        background_rgb=(25, 25, 25),
    )
    part_of_pixel = out.instance.astype(np.int64) - 1  # -1 background
    lut = np.concatenate([owner, np.full(len(occluders), -1)])
    inst = np.where(part_of_pixel >= 0, lut[np.maximum(part_of_pixel, 0)], -1)
    visible = np.stack([inst == i for i in range(n_obj)])
    occlusion = 1.0 - visible.sum(axis=(1, 2)) / amodal.sum(axis=(1, 2))
    handle_fraction = np.ones(n_obj)
    for k in np.flatnonzero(parts.is_handle):
        seen = int((part_of_pixel == k).sum())
        handle_fraction[parts.obj[k]] = seen / max(int(part_masks[k].sum()), 1)
    clean = out.depth_m.astype(np.float64)
    sigma = uniform(generator, *spec.noise_sigma_mm)
    depth = _noisy_depth(clean, sigma, spec.structured_light, generator)
    return Scene(
        rgb=out.rgb,
        depth_m=depth,
        clean_depth_m=clean,
        instance=inst,
        coord=np.clip(out.nocs, -0.5, 0.5).astype(np.float32),
        amodal=amodal,
        RT=parts.RT,
        handle_fraction=handle_fraction,
        occlusion=occlusion,
        noise_sigma_mm=sigma,
        camera=camera,
        K=K,
    )


def _noisy_depth(
    depth: np.ndarray, sigma_mm: float, structured: bool, generator: torch.Generator
) -> np.ndarray:
    """The structured-light model (optional), then Gaussian noise of ``sigma_mm``."""
    if structured:
        # The sensor's own focal length (a 640x480 device), not the downscaled image's:
        # disparity quantisation is a property of the sensor. The 2 cm hole threshold
        # is per VGA pixel; a coarser image has proportionally larger steps per pixel.
        jump = 0.02 * 640.0 / depth.shape[1]
        depth = noise.structured_light_noise(depth, 577.5, generator, jump_m=jump).depth
    return noise.gaussian_depth_noise(depth, sigma_mm / 1000.0, generator).depth
