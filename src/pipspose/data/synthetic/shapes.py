"""Procedural category meshes of the synthetic benchmark.

Every category is a small function ``make_<category>(params) -> trimesh.Trimesh`` of a
handful of named shape parameters. Each parameter has a *training* range and a wider
*novel* range (the ShapeNet-C "novel shape" subset draws at least one parameter from
the novel range outside the training range). Meshes are built y-up with the front along
+z, united with manifold3d where parts overlap (so they are watertight), and finally
normalised to the canonical NOCS frame: bounding box centred at the origin, box
diagonal 1.

The category mean shape is the mesh built from the midpoint of every training range
(a parametric mean, cheaper and sharper than a voxel/SDF average); the novel-shape
statistics report the Chamfer distance of each instance to it.

Mugs carry per-face part ids in ``mesh.metadata["part_ids"]`` (0 body, 1 handle), so
the renderer can draw the handle as its own part and the per-view handle visibility
can be measured from pixels.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from pipspose.configs.synth_presets import SYNTH_CATEGORIES
from pipspose.errors import InputError

PART_BODY = 0
PART_HANDLE = 1
_SECTIONS = 32  # revolution sections: round enough, and <= ~2k faces per mesh
_Z_TO_Y = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=float)


@dataclass(frozen=True)
class ParamRange:
    """One shape parameter: its training range and the wider novel-shape range."""

    train: tuple[float, float]
    """``(lo, hi)`` of the training distribution."""
    novel: tuple[float, float]
    """``(lo, hi)`` that contains ``train``; novel shapes also use its outer parts."""

    @property
    def mean(self) -> float:
        return 0.5 * (self.train[0] + self.train[1])


# Parameters are dimensionless (ratios, angles in degrees): absolute size is removed by
# the canonical normalisation anyway.
SHAPE_PARAMS: dict[str, dict[str, ParamRange]] = {
    "bottle": {
        "body_height": ParamRange((2.2, 3.2), (1.4, 4.5)),
        "shoulder": ParamRange((0.3, 0.7), (0.1, 1.1)),
        "neck_radius": ParamRange((0.25, 0.4), (0.15, 0.65)),
        "neck_height": ParamRange((0.5, 1.0), (0.2, 1.6)),
    },
    "bowl": {
        "height": ParamRange((0.7, 1.0), (0.4, 1.4)),
        "base_radius": ParamRange((0.35, 0.5), (0.2, 0.7)),
        "thickness": ParamRange((0.04, 0.07), (0.02, 0.11)),
        "flare": ParamRange((1.5, 2.5), (1.0, 3.5)),
    },
    "camera": {
        "height": ParamRange((0.55, 0.75), (0.4, 0.95)),
        "depth": ParamRange((0.3, 0.45), (0.2, 0.7)),
        "lens_radius": ParamRange((0.3, 0.42), (0.2, 0.48)),
        "lens_length": ParamRange((0.2, 0.4), (0.08, 0.7)),
        "bump_height": ParamRange((0.1, 0.2), (0.03, 0.35)),
    },
    "can": {
        "height": ParamRange((2.4, 3.6), (1.2, 5.0)),
        "bevel": ParamRange((0.04, 0.08), (0.01, 0.15)),
    },
    "laptop": {
        "depth": ParamRange((0.6, 0.75), (0.45, 0.9)),
        # The lid is at least 0.02 thinner than the base: the half turn that swaps them
        # must not align the laptop with itself (self_alignment.py measures it).
        "base_thickness": ParamRange((0.05, 0.065), (0.045, 0.09)),
        "screen_thickness": ParamRange((0.01, 0.016), (0.006, 0.018)),
        "open_angle": ParamRange((95.0, 125.0), (60.0, 170.0)),
    },
    "mug": {
        "height": ParamRange((1.6, 2.2), (1.0, 3.2)),
        "wall": ParamRange((0.06, 0.1), (0.03, 0.15)),
        "handle_size": ParamRange((0.6, 0.8), (0.4, 0.95)),
        "handle_thickness": ParamRange((0.08, 0.12), (0.05, 0.18)),
    },
    "chair": {
        "seat_depth": ParamRange((0.85, 1.1), (0.6, 1.5)),
        "leg_height": ParamRange((0.8, 1.1), (0.4, 1.6)),
        "leg_thickness": ParamRange((0.06, 0.1), (0.04, 0.18)),
        "back_height": ParamRange((0.9, 1.3), (0.3, 2.0)),
        "back_tilt": ParamRange((0.0, 15.0), (-5.0, 30.0)),
    },
    "sofa": {
        "depth": ParamRange((0.4, 0.55), (0.3, 0.8)),
        "seat_height": ParamRange((0.18, 0.25), (0.1, 0.35)),
        "back_height": ParamRange((0.2, 0.3), (0.1, 0.45)),
        "arm_height": ParamRange((0.08, 0.15), (0.02, 0.3)),
        "arm_width": ParamRange((0.06, 0.1), (0.03, 0.18)),
        "back_thickness": ParamRange((0.1, 0.15), (0.06, 0.25)),
    },
    "airplane": {
        "fuselage_radius": ParamRange((0.05, 0.07), (0.03, 0.11)),
        "wing_span": ParamRange((0.9, 1.1), (0.5, 1.5)),
        "wing_chord": ParamRange((0.12, 0.18), (0.06, 0.3)),
        "wing_sweep": ParamRange((15.0, 35.0), (-5.0, 55.0)),
        "wing_position": ParamRange((0.4, 0.5), (0.3, 0.6)),
        "tail_height": ParamRange((0.12, 0.18), (0.05, 0.3)),
    },
}

SPLITS = ("train", "novel")


def _check_params(category: str, params: dict[str, float]) -> None:
    if category not in SHAPE_PARAMS:
        raise InputError(f"category must be one of {sorted(SHAPE_PARAMS)}, got {category!r}")
    want = set(SHAPE_PARAMS[category])
    if set(params) != want:
        raise InputError(
            f"params of {category!r} must have exactly the keys {sorted(want)}, "
            f"got {sorted(params)}"
        )
    for name, value in params.items():
        lo, hi = SHAPE_PARAMS[category][name].novel
        if not (lo <= value <= hi) or not math.isfinite(value):
            raise InputError(
                f"{category} parameter {name}={value} is outside its range [{lo}, {hi}]"
            )


def _union(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    return trimesh.boolean.union(parts, engine="manifold")


def _revolve(profile: list[tuple[float, float]]) -> trimesh.Trimesh:
    """Solid of revolution of a ``(radius, height)`` profile that starts and ends on the
    axis (hence watertight), turned so that the axis is y."""
    mesh = trimesh.creation.revolve(np.asarray(profile, dtype=float), sections=_SECTIONS)
    mesh.apply_transform(_Z_TO_Y)
    return mesh


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> trimesh.Trimesh:
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return trimesh.creation.box(
        hi_a - lo_a, trimesh.transformations.translation_matrix((lo_a + hi_a) / 2)
    )


def make_bottle(params: dict[str, float]) -> trimesh.Trimesh:
    """Bottle: a cylinder body of radius 1, a conical shoulder and a neck."""
    _check_params("bottle", params)
    hb, hs = params["body_height"], params["shoulder"]
    rn, hn = params["neck_radius"], params["neck_height"]
    top = hb + hs + hn
    lip = min(0.08, 0.3 * hn)
    return _revolve(
        [
            (0, 0),
            (0.95, 0),
            (1, 0.05),
            (1, hb),
            (rn, hb + hs),
            (rn, top - lip),
            (rn * 1.15, top - lip / 2),
            (rn, top),
            (0, top),
        ]
    )


def make_bowl(params: dict[str, float]) -> trimesh.Trimesh:
    """Bowl: a revolved wall of constant thickness, rim radius 1, curved by ``flare``."""
    _check_params("bowl", params)
    h, rb, t, flare = params["height"], params["base_radius"], params["thickness"], params["flare"]
    z = np.linspace(0.0, 1.0, 9)
    outer = [(rb + (1 - rb) * zi ** (1 / flare), h * zi) for zi in z]
    inner = [(max(r - t, 1e-3), min(max(zz, t), h)) for r, zz in outer[::-1]]
    inner[-1] = (max(rb - t, 1e-3), t)
    return _revolve([(0, 0), *outer, *inner, (0, t)])


def make_can(params: dict[str, float]) -> trimesh.Trimesh:
    """Can: a cylinder of radius 1 whose two ends differ, as a drinks can's do. The
    bottom tapers in to a stand ring of radius ``1 - 4 bevel`` over a height of
    ``5 bevel`` and is domed inwards by 0.4; the top necks in to a rim of radius 0.84
    around a lid recessed by 0.12 (turned upside down, the can does not fit itself)."""
    _check_params("can", params)
    h, b = params["height"], params["bevel"]
    stand, rise = 1 - 4 * b, 5 * b
    return _revolve(
        [
            (0, 0.4),  # the dome's apex
            (0.6 * stand, 0.24),
            (stand - 0.04, 0.02),
            (stand, 0),
            (1, rise),
            (1, h - 0.35),
            (0.84, h - 0.05),
            (0.84, h),  # the rim
            (0.8, h),
            (0.79, h - 0.12),  # the recessed lid
            (0, h - 0.12),
        ]
    )


def make_mug(params: dict[str, float]) -> trimesh.Trimesh:
    """Mug: an open cylinder of radius 1 and a torus handle on +x; the handle's faces get
    part id 1 in ``mesh.metadata["part_ids"]``."""
    _check_params("mug", params)
    h, t = params["height"], params["wall"]
    rh = params["handle_thickness"]
    big = params["handle_size"] * (h / 2 - rh)  # fits between the base and the rim
    outer = _revolve([(0, 0), (1, 0), (1, h), (0, h)])
    cavity = _revolve([(0, t), (1 - t, t), (1 - t, h + 1), (0, h + 1)])
    handle = trimesh.creation.torus(big, rh, major_sections=24, minor_sections=10)
    handle.apply_translation((1.0, h / 2, 0.0))
    mesh = trimesh.boolean.difference([_union([outer, handle]), cavity], engine="manifold")
    radial = np.linalg.norm(mesh.triangles_center[:, [0, 2]], axis=1)
    mesh.metadata["part_ids"] = np.where(radial > 1.0 + 1e-6, PART_HANDLE, PART_BODY)
    return mesh


def _rounded_rect(x: float, z0: float, z1: float, r: float) -> np.ndarray:
    """``(16, 2)`` outline ``(x, z)`` of the rectangle ``[-x, x] x [z0, z1]`` with its
    corners rounded by ``r`` (four points per quarter circle)."""
    a = np.linspace(0.0, np.pi / 2, 4)
    arc = r * np.stack([np.cos(a), np.sin(a)], axis=1)
    corners = [(x - r, z1 - r, 1, 1), (-x + r, z1 - r, -1, 1), (-x + r, z0 + r, -1, -1)]
    corners.append((x - r, z0 + r, 1, -1))
    return np.concatenate([np.array([cx, cz]) + arc * [sx, sz] for cx, cz, sx, sz in corners])


def _prism(outline: np.ndarray, y0: float, y1: float) -> trimesh.Trimesh:
    """The solid ``y0 <= y <= y1`` over a convex ``(P, 2)`` ``(x, z)`` outline."""
    n = len(outline)
    lo = np.column_stack([outline[:, 0], np.full(n, y0), outline[:, 1]])
    hi = np.column_stack([outline[:, 0], np.full(n, y1), outline[:, 1]])
    return trimesh.convex.convex_hull(np.concatenate([lo, hi]))


def make_laptop(params: dict[str, float]) -> trimesh.Trimesh:
    """Laptop: a base of width 1 with rounded corners, a keyboard and a trackpad recessed
    into its top; a hinge barrel along x at its back edge; a lid much thinner than the
    base, turned about the hinge axis by ``open_angle`` degrees, whose inner face (the
    screen, recessed inside a bezel with a wider chin) faces +z.

    No rotation but the identity maps it onto itself: the half turn that swaps base and
    lid leaves every face of each off by half the difference of their thicknesses
    (``self_alignment.py`` measures it; the old pair of equal slabs fitted itself)."""
    _check_params("laptop", params)
    d, tb, ts = params["depth"], params["base_thickness"], params["screen_thickness"]
    alpha = math.radians(params["open_angle"])
    back, r_hinge = -d / 2, 0.5 * tb
    keys = _prism(_rounded_rect(0.42, back + 0.1 * d, back + 0.55 * d, 0.01), 0.88 * tb, 1.0)
    pad = _prism(_rounded_rect(0.16, back + 0.64 * d, back + 0.92 * d, 0.02), 0.92 * tb, 1.0)
    base = _prism(_rounded_rect(0.5, back, d / 2, 0.04), 0.0, tb)
    base = trimesh.boolean.difference([base, keys, pad], engine="manifold")
    # The lid is built closed, lying with its inner face on y = 0 through the hinge
    # axis (the origin) and reaching the base's front edge, then turned about the axis.
    length = d - r_hinge
    screen = _prism(_rounded_rect(0.46, 0.1 * length, length - 0.03, 0.005), -1.0, 0.3 * ts)
    lid = _prism(_rounded_rect(0.5, 0.0, length, 0.04), 0.0, ts)
    lid = trimesh.boolean.difference([lid, screen], engine="manifold")
    lid.apply_transform(trimesh.transformations.rotation_matrix(-alpha, (1, 0, 0)))
    hinge = trimesh.creation.cylinder(r_hinge, 0.8, sections=16)
    hinge.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    for part in (lid, hinge):
        part.apply_translation((0.0, tb, back + r_hinge))
    return _union([base, hinge, lid])


def make_camera(params: dict[str, float]) -> trimesh.Trimesh:
    """Camera: a body box of width 1, a lens cylinder on +z and a viewfinder bump."""
    _check_params("camera", params)
    h, d = params["height"], params["depth"]
    rl, ll, hb = params["lens_radius"] * h, params["lens_length"], params["bump_height"] * h
    body = _box((-0.5, 0, -d / 2), (0.5, h, d / 2))
    lens = trimesh.creation.cylinder(rl, ll + 0.02, sections=_SECTIONS)
    lens.apply_translation((0.1, h / 2, d / 2 + ll / 2 - 0.01))
    bump = _box((-0.45, h - 0.01, -d / 4), (-0.1, h + hb, d / 4))
    return _union([body, lens, bump])


def make_chair(params: dict[str, float]) -> trimesh.Trimesh:
    """Chair: four legs, a seat of width 1 and a (tilted) back rest."""
    _check_params("chair", params)
    d, hl, tl = params["seat_depth"], params["leg_height"], params["leg_thickness"]
    hb, tilt, ts = params["back_height"], math.radians(params["back_tilt"]), 0.08
    parts = [_box((-0.5, hl, -d / 2), (0.5, hl + ts, d / 2))]
    for sx in (-1, 1):
        for sz in (-1, 1):
            x0, z0 = sx * (0.5 - tl / 2), sz * (d / 2 - tl / 2)
            parts.append(
                _box((x0 - tl / 2, 0, z0 - tl / 2), (x0 + tl / 2, hl + ts / 2, z0 + tl / 2))
            )
    back = _box((-0.5, -ts / 2, -ts), (0.5, hb, 0))
    back.apply_transform(trimesh.transformations.rotation_matrix(-tilt, (1, 0, 0)))
    back.apply_translation((0, hl + ts, -d / 2 + ts))
    parts.append(back)
    return _union(parts)


def make_sofa(params: dict[str, float]) -> trimesh.Trimesh:
    """Sofa: a seat block of length 1, a back block and two arm rests."""
    _check_params("sofa", params)
    d, hs, hb = params["depth"], params["seat_height"], params["back_height"]
    ha, wa, tb = params["arm_height"], params["arm_width"], params["back_thickness"]
    seat = _box((-0.5, 0, -d / 2), (0.5, hs, d / 2))
    back = _box((-0.5, hs - 0.01, -d / 2), (0.5, hs + hb, -d / 2 + tb))
    arms = [
        _box(
            (sx * 0.5 - (wa if sx > 0 else 0), hs - 0.01, -d / 2),
            (sx * 0.5 + (wa if sx < 0 else 0), hs + ha, d / 2),
        )
        for sx in (-1, 1)
    ]
    return _union([seat, back, *arms])


def _slab(
    root: np.ndarray, tip: np.ndarray, chord_root: float, chord_tip: float, thick: float, up: int
) -> trimesh.Trimesh:
    """Convex tapered slab from a root to a tip leading-edge point, chord along -z,
    thickness along axis ``up`` (the other free axis carries the span)."""
    pts = []
    for p, c in ((root, chord_root), (tip, chord_tip)):
        for dz in (0.0, -c):
            for dt in (-thick / 2, thick / 2):
                q = p.astype(float).copy()
                q[2] += dz
                q[up] += dt
                pts.append(q)
    return trimesh.convex.convex_hull(np.asarray(pts))


def make_airplane(params: dict[str, float]) -> trimesh.Trimesh:
    """Airplane: a capsule fuselage of length 1 along z (nose +z), swept wings, a tail
    fin and horizontal stabilisers."""
    _check_params("airplane", params)
    rf, span, chord = params["fuselage_radius"], params["wing_span"], params["wing_chord"]
    sweep, pos, ht = (
        math.radians(params["wing_sweep"]),
        params["wing_position"],
        params["tail_height"],
    )
    fus = trimesh.creation.capsule(height=1 - 2 * rf, radius=rf, count=(16, 16))
    zr = 0.5 - pos + chord / 2  # leading edge of the wing root
    parts = [fus]
    for sx in (-1, 1):
        tip = np.array([sx * span / 2, 0.0, zr - span / 2 * math.tan(sweep)])
        parts.append(_slab(np.array([0.0, 0.0, zr]), tip, chord, chord * 0.4, 0.02, up=1))
        stab_tip = np.array([sx * span / 6, 0.0, -0.5 + 0.12 - span / 6 * math.tan(sweep)])
        parts.append(_slab(np.array([0.0, 0.0, -0.5 + 0.14]), stab_tip, 0.1, 0.05, 0.015, up=1))
    fin_root, fin_tip = np.array([0.0, 0.0, -0.5 + 0.16]), np.array([0.0, rf + ht, -0.5 + 0.06])
    parts.append(_slab(fin_root, fin_tip, 0.14, 0.06, 0.015, up=0))
    return _union(parts)


MAKERS: dict[str, Callable[[dict[str, float]], trimesh.Trimesh]] = {
    "bottle": make_bottle,
    "bowl": make_bowl,
    "camera": make_camera,
    "can": make_can,
    "laptop": make_laptop,
    "mug": make_mug,
    "chair": make_chair,
    "sofa": make_sofa,
    "airplane": make_airplane,
}
CATEGORIES = SYNTH_CATEGORIES  # named once, in configs (tests check MAKERS matches)
#: Class id of every category: the NOCS ids 1-6, then 7-9 for the ShapeNet-C extras.
CLASS_IDS = {name: i + 1 for i, name in enumerate(CATEGORIES)}
#: ShapeNetCore synset of every category (used in CAMERA-style meta lines).
SYNSETS = {
    "bottle": "02876657",
    "bowl": "02880940",
    "camera": "02942699",
    "can": "02946921",
    "laptop": "03642806",
    "mug": "03797390",
    "chair": "03001627",
    "sofa": "04256520",
    "airplane": "02691156",
}
#: Categories symmetric about the canonical y axis (the mug only when its handle is
#: hidden, which is decided per view from the render).
SYMMETRIC_ABOUT_Y = frozenset({"bottle", "bowl", "can"})


def normalise_canonical(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Copy of ``mesh`` moved and scaled into the canonical frame: bounding box centred
    at the origin, box diagonal 1 (orientation is kept: makers build y-up already).

    >>> m = normalise_canonical(trimesh.creation.box((2.0, 4.0, 4.0)))
    >>> round(float(np.linalg.norm(m.extents)), 6), m.bounds.mean(0).round(6).tolist()
    (1.0, [0.0, 0.0, 0.0])
    """
    diag = float(np.linalg.norm(mesh.extents))
    if not math.isfinite(diag) or diag <= 0:
        raise InputError(f"mesh must have a positive, finite box diagonal, got {diag}")
    out = mesh.copy()
    out.apply_translation(-mesh.bounds.mean(axis=0))
    out.apply_scale(1.0 / diag)
    if "part_ids" in mesh.metadata:
        out.metadata["part_ids"] = np.asarray(mesh.metadata["part_ids"]).copy()
    return out


def make_shape(category: str, params: dict[str, float]) -> trimesh.Trimesh:
    """The canonical (normalised) mesh of ``category`` for ``params``; every mesh gets
    ``metadata["part_ids"]`` ``(F,)`` (all body unless the category has parts).

    >>> m = make_shape("can", mean_params("can"))
    >>> m.is_watertight, round(float(np.linalg.norm(m.extents)), 6)
    (True, 1.0)
    """
    mesh = MAKERS[category](params) if category in MAKERS else None
    if mesh is None:
        raise InputError(f"category must be one of {list(CATEGORIES)}, got {category!r}")
    if "part_ids" not in mesh.metadata:
        mesh.metadata["part_ids"] = np.full(len(mesh.faces), PART_BODY)
    return normalise_canonical(mesh)


def mean_params(category: str) -> dict[str, float]:
    """Midpoint of every training range of ``category``."""
    if category not in SHAPE_PARAMS:
        raise InputError(f"category must be one of {list(CATEGORIES)}, got {category!r}")
    return {k: r.mean for k, r in SHAPE_PARAMS[category].items()}


def mean_shape(category: str) -> trimesh.Trimesh:
    """Category mean shape: the canonical mesh of :func:`mean_params` (parametric mean)."""
    return make_shape(category, mean_params(category))


def sample_params(category: str, split: str, generator: torch.Generator) -> dict[str, float]:
    """Draw shape parameters of ``category``.

    ``split="train"``: every parameter uniform in its training range. ``split="novel"``:
    every parameter uniform in its novel range, and one parameter (chosen at random)
    uniform in the part of the novel range outside the training range, so a novel shape
    is never a training shape.

    >>> p = sample_params("can", "novel", torch.Generator().manual_seed(0))
    >>> sorted(p)
    ['bevel', 'height']
    """
    if category not in SHAPE_PARAMS:
        raise InputError(f"category must be one of {list(CATEGORIES)}, got {category!r}")
    if split not in SPLITS:
        raise InputError(f"split must be one of {SPLITS}, got {split!r}")
    ranges = SHAPE_PARAMS[category]
    u = torch.rand(len(ranges) + 2, generator=generator, dtype=torch.float64).tolist()
    out: dict[str, float] = {}
    for i, (name, r) in enumerate(ranges.items()):
        lo, hi = r.train if split == "train" else r.novel
        out[name] = lo + (hi - lo) * u[i]
    if split == "novel":
        names = list(ranges)
        name = names[min(int(u[-2] * len(names)), len(names) - 1)]
        (tlo, thi), (nlo, nhi) = ranges[name].train, ranges[name].novel
        below, above = tlo - nlo, nhi - thi
        # Uniform over the union of [nlo, tlo) and (thi, nhi]; the open ends stay open.
        x = u[-1] * (below + above)
        out[name] = nlo + x if x < below else thi + (x - below) + 1e-9 * (nhi - thi)
        out[name] = min(out[name], nhi)
    return out


def sample_surface(mesh: trimesh.Trimesh, n: int, generator: torch.Generator) -> np.ndarray:
    """``n`` points drawn uniformly (by area) from the surface of ``mesh``: ``(N, 3)``.

    >>> sample_surface(trimesh.creation.box(), 5, torch.Generator().manual_seed(0)).shape
    (5, 3)
    """
    if n <= 0:
        raise InputError(f"n must be positive, got {n}")
    area = torch.tensor(np.asarray(mesh.area_faces), dtype=torch.float64)
    if float(area.sum()) <= 0:
        raise InputError("mesh has zero surface area")
    face = torch.multinomial(area, n, replacement=True, generator=generator).numpy()
    ab = torch.rand(n, 2, generator=generator, dtype=torch.float64).numpy()
    flip = ab.sum(1) > 1  # reflect into the triangle so barycentrics stay uniform
    ab[flip] = 1 - ab[flip]
    tri = mesh.triangles[face]
    return tri[:, 0] + ab[:, :1] * (tri[:, 1] - tri[:, 0]) + ab[:, 1:] * (tri[:, 2] - tri[:, 0])


def chamfer_distance(
    a: trimesh.Trimesh, b: trimesh.Trimesh, n: int, generator: torch.Generator
) -> float:
    """Symmetric Chamfer distance between two surfaces, in the meshes' units:
    ``(mean_a min_b |a-b| + mean_b min_a |a-b|) / 2`` over ``n`` area-uniform samples
    from each (unsquared, so for 1 m objects it reads directly in metres).

    >>> g = torch.Generator().manual_seed(0)
    >>> chamfer_distance(trimesh.creation.box(), trimesh.creation.box(), 64, g) < 0.2
    True
    """
    pa, pb = sample_surface(a, n, generator), sample_surface(b, n, generator)
    d_ab = cKDTree(pb).query(pa)[0]
    d_ba = cKDTree(pa).query(pb)[0]
    return float(0.5 * (d_ab.mean() + d_ba.mean()))
