"""Signed distance ground truth from a triangle mesh, and the shape-reconstruction
utilities of the cross-task experiment (paper Sec. "Cross-task Generality": SDF as in
DeepSDF, Marching Cubes, Chamfer distance).

Convention: the SDF is **negative inside** the surface (DeepSDF), in the mesh's units;
for the NOCS ``obj_models`` meshes that is the canonical frame (box diagonal 1).

* distance: exact point-to-triangle distance (closest point on each triangle, the
  Voronoi-region test of Ericson, "Real-Time Collision Detection" 5.1.5), checking
  only the faces whose bounding sphere can beat an upper bound (the distance to the
  nearest vertex or surface sample);
* sign: the angle-weighted pseudo-normal of the closest feature (face, edge or vertex;
  Baerentzen and Aanaes 2005), exact for closed consistently oriented meshes such as the
  synthetic ones (an inward-oriented mesh is flipped); :func:`winding_number` (Van
  Oosterom and Strackee's solid angles, O(Q F)) is the slower reference;
* :func:`sdf_grid` tabulates the SDF once per mesh on a cube grid and
  :func:`sample_sdf_grids` interpolates it trilinearly in torch, so a training step
  costs no mesh query (CPU-cheap); outside the grid the value is continued by the
  distance to the grid box (an upper bound that is exact far away).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pipspose.data.nocs import read_nocs_model
from pipspose.errors import DataFormatError, DegenerateInputError, InputError

__all__ = [
    "SdfGrid",
    "chamfer_distance",
    "closest_point_distance",
    "marching_cubes_mesh",
    "mesh_for_nocs_source",
    "mesh_sdf",
    "sample_sdf_grids",
    "sample_surface",
    "sdf_grid",
    "winding_number",
]

_PAIRS_PER_CHUNK = 1_000_000


def _check_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
        raise InputError(f"vertices must have shape (V>=3, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 1:
        raise InputError(f"faces must have shape (F>=1, 3), got {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"faces index vertices 0..{len(v) - 1}, got {f.min()}..{f.max()}")
    return v, f


def _check_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"points must have shape (Q, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise InputError("points contain NaN or infinite coordinates")
    return p


def _div(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a / np.where(np.abs(b) > 1e-300, b, 1e-300)


def _closest(
    P: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on triangles (Ericson's Voronoi-region test), broadcasting.

    Args:
        P, a, b, c: ``(..., 3)`` points and triangle corners.
    Returns:
        ``q (..., 3)`` the closest points and ``region (...)`` int8: 0 interior, 1 edge
        ab, 2 edge ac, 3 edge bc, 4 vertex a, 5 vertex b, 6 vertex c.
    """
    ab, ac = b - a, c - a
    dot = lambda x, y: (x * y).sum(-1)
    ap, bp, cp = P - a, P - b, P - c
    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    den = va + vb + vc
    q = a + ab * _div(vb, den)[..., None] + ac * _div(vc, den)[..., None]
    region = np.zeros(q.shape[:-1], dtype=np.int8)
    cases = (
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), 3,
         lambda: b + (c - b) * _div(d4 - d3, (d4 - d3) + (d5 - d6))[..., None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), 2, lambda: a + ac * _div(d2, d2 - d6)[..., None]),
        ((d6 >= 0) & (d5 <= d6), 6, lambda: np.broadcast_to(c, q.shape)),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1, lambda: a + ab * _div(d1, d1 - d3)[..., None]),
        ((d3 >= 0) & (d4 <= d3), 5, lambda: np.broadcast_to(b, q.shape)),
        ((d1 <= 0) & (d2 <= 0), 4, lambda: np.broadcast_to(a, q.shape)),
    )  # fmt: skip
    for m, code, value in cases:  # later cases take precedence (Ericson's order)
        if m.any():
            q = np.where(m[..., None], value(), q)
            region = np.where(m, np.int8(code), region)
    return q, region


@dataclass
class _MeshIndex:
    """Per-mesh tables for the pruned distance and the pseudo-normal sign."""

    v: np.ndarray
    f: np.ndarray
    centroid: np.ndarray
    radius: np.ndarray
    face_n: np.ndarray
    edge_of: np.ndarray
    """``(F, 3)`` edge ids of edges ab, ac, bc."""
    edge_n: np.ndarray
    vert_n: np.ndarray
    surface: np.ndarray
    """Vertices plus surface samples, for the upper bound of the distance."""


def _index(vertices: np.ndarray, faces: np.ndarray) -> _MeshIndex:
    v, f = _check_mesh(vertices, faces)
    tri = v[f]
    cen = tri.mean(1)
    rad = np.linalg.norm(tri - cen[:, None], axis=-1).max(1)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if (tri[:, 0] * n).sum() < 0:  # inward-oriented mesh: flip every normal
        n = -n
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)
    pairs = np.stack([f[:, [0, 1]], f[:, [0, 2]], f[:, [1, 2]]], 1).reshape(-1, 2)
    _, edge = np.unique(np.sort(pairs, 1), axis=0, return_inverse=True)
    edge = edge.reshape(-1)
    edge_n = np.zeros((edge.max() + 1, 3))
    np.add.at(edge_n, edge, np.repeat(n, 3, 0))
    vert_n = np.zeros_like(v)
    for k in range(3):  # angle-weighted vertex normals (Baerentzen and Aanaes)
        e1, e2 = tri[:, (k + 1) % 3] - tri[:, k], tri[:, (k + 2) % 3] - tri[:, k]
        cosang = (e1 * e2).sum(-1) / np.maximum(
            np.linalg.norm(e1, axis=-1) * np.linalg.norm(e2, axis=-1), 1e-300
        )
        np.add.at(vert_n, f[:, k], np.arccos(np.clip(cosang, -1, 1))[:, None] * n)
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1)
    surf = v if not area.sum() > 0 else np.concatenate([v, sample_surface(v, f, 4 * len(f) + 256)])
    return _MeshIndex(v, f, cen, rad, n, edge.reshape(-1, 3), edge_n, vert_n, surf)


def _nearest(ix: _MeshIndex, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact unsigned distance ``(Q,)`` and the pseudo-normal sign ``(Q,)`` (+1
    outside), checking only faces whose bounding sphere can beat an upper bound (the
    distance to the nearest vertex or surface sample)."""
    from scipy.spatial import cKDTree

    upper = cKDTree(ix.surface).query(p)[0] + 1e-12
    best = np.full(len(p), np.inf)
    sign = np.ones(len(p))
    step = max(1, _PAIRS_PER_CHUNK // len(ix.f))
    for s in range(0, len(p), step):
        ps = p[s : s + step]
        dc = np.sqrt(((ps[:, None] - ix.centroid[None]) ** 2).sum(-1))
        qi, fi = np.nonzero(dc - ix.radius[None] <= upper[s : s + step, None])
        tri = ix.v[ix.f[fi]]
        q, reg = _closest(ps[qi], tri[:, 0], tri[:, 1], tri[:, 2])
        d2 = ((ps[qi] - q) ** 2).sum(-1)
        order = np.lexsort((d2, qi))  # per point, the closest pair first
        first = order[np.r_[True, qi[order][1:] != qi[order][:-1]]]
        g, r, ff = qi[first], reg[first], fi[first]
        normal = ix.face_n[ff]
        for code, col in ((1, 0), (2, 1), (3, 2)):
            m = r == code
            normal[m] = ix.edge_n[ix.edge_of[ff[m], col]]
        for code, col in ((4, 0), (5, 1), (6, 2)):
            m = r == code
            normal[m] = ix.vert_n[ix.f[ff[m], col]]
        best[s + g] = np.sqrt(d2[first])
        sign[s + g] = np.where(((ps[g] - q[first]) * normal).sum(-1) < 0, -1.0, 1.0)
    return best, sign


def closest_point_distance(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray
) -> np.ndarray:
    """Unsigned distance from each point to the mesh surface (exact).

    Args:
        vertices: ``(V, 3)``. faces: ``(F, 3)`` vertex indices. points: ``(Q, 3)``.
    Returns:
        ``(Q,)`` float64, in the mesh's units.
    """
    return _nearest(_index(vertices, faces), _check_points(points))[0]


def winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of the mesh at each point (1 inside a closed
    outward-oriented mesh, 0 outside, -1 inside an inward-oriented one); O(Q F), the
    reference for the pseudo-normal sign.

    Args:
        vertices: ``(V, 3)``. faces: ``(F, 3)``. points: ``(Q, 3)``.
    Returns:
        ``(Q,)`` float64.
    """
    v, f = _check_mesh(vertices, faces)
    p = _check_points(points)
    out = np.empty(len(p))
    step = max(1, _PAIRS_PER_CHUNK // len(f))
    dot = lambda x, y: (x * y).sum(-1)
    for s in range(0, len(p), step):
        P = p[s : s + step, None, :]
        A, B, C = v[f[:, 0]][None] - P, v[f[:, 1]][None] - P, v[f[:, 2]][None] - P
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (A, B, C))
        det = (A * np.cross(B, C)).sum(-1)
        den = la * lb * lc + dot(A, B) * lc + dot(B, C) * la + dot(C, A) * lb
        out[s : s + step] = (2.0 * np.arctan2(det, den)).sum(1) / (4.0 * np.pi)
    return out


def mesh_sdf(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Signed distance (negative inside) of the mesh at each point.

    Args:
        vertices: ``(V, 3)``. faces: ``(F, 3)``. points: ``(Q, 3)``.
    Returns:
        ``(Q,)`` float64.

    >>> import trimesh
    >>> box = trimesh.creation.box((2.0, 2.0, 2.0))
    >>> mesh_sdf(box.vertices, box.faces, np.array([[0.0, 0, 0], [3.0, 0, 0]])).round(6)
    array([-1.,  2.])
    """
    d, sign = _nearest(_index(vertices, faces), _check_points(points))
    return sign * d


@dataclass(frozen=True)
class SdfGrid:
    """An SDF tabulated on the cube ``[-bound, bound]^3``.

    Attributes:
        values: ``(G, G, G)`` float32, ``values[i, j, k]`` at
            ``(x_i, y_j, z_k)``, ``x_i = -bound + 2 bound i / (G - 1)``.
        bound: half side of the cube, mesh units.
    """

    values: np.ndarray
    bound: float

    @property
    def resolution(self) -> int:
        """``G``, samples per side."""
        return int(self.values.shape[0])

    def coordinates(self) -> np.ndarray:
        """``(G,)`` sample coordinates along each axis."""
        return np.linspace(-self.bound, self.bound, self.resolution)


def sdf_grid(
    vertices: np.ndarray, faces: np.ndarray, resolution: int = 32, bound: float = 1.0
) -> SdfGrid:
    """Tabulate :func:`mesh_sdf` on a ``resolution^3`` grid over ``[-bound, bound]^3``."""
    if resolution < 2 or not bound > 0:
        raise InputError(f"resolution must be >= 2 and bound > 0, got {resolution}, {bound}")
    x = np.linspace(-bound, bound, resolution)
    pts = np.stack(np.meshgrid(x, x, x, indexing="ij"), -1).reshape(-1, 3)
    vals = mesh_sdf(vertices, faces, pts).reshape(resolution, resolution, resolution)
    return SdfGrid(vals.astype(np.float32), float(bound))


def sample_sdf_grids(grids: torch.Tensor, bound: float, x: torch.Tensor) -> torch.Tensor:
    """Trilinear SDF of per-object grids at points.

    Args:
        grids: ``(S, G, G, G)`` :attr:`SdfGrid.values` stacked (x, y, z index order).
        bound: the grids' half side.
        x: ``(S, Q, 3)`` points in the grids' frame (canonical coordinates).
    Returns:
        ``(S, Q)``: interpolated SDF inside the cube; outside, the value at the
        nearest cube point plus the distance to the cube.
    """
    if grids.dim() != 4 or x.dim() != 3 or x.shape[0] != grids.shape[0] or x.shape[-1] != 3:
        raise InputError(
            f"grids must be (S, G, G, G) and x (S, Q, 3), got {tuple(grids.shape)}, {tuple(x.shape)}"
        )
    xc = x.clamp(-bound, bound)
    outside = (x - xc).norm(dim=-1)
    vol = grids.to(x.dtype).permute(0, 3, 2, 1)[:, None]  # (S, 1, D=z, H=y, W=x)
    g = (xc / bound)[:, :, None, None, :]  # (S, Q, 1, 1, 3) as (x, y, z)
    val = torch.nn.functional.grid_sample(vol, g, mode="bilinear", align_corners=True)
    return val[:, 0, :, 0, 0] + outside


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``(n, 3)`` points uniform on the surface (area-weighted faces, uniform
    barycentric coordinates), reproducible from ``seed``."""
    v, f = _check_mesh(vertices, faces)
    rng = np.random.default_rng(seed)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1)
    if not area.sum() > 0:
        raise DegenerateInputError("mesh has zero surface area")
    idx = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    t = tri[idx]
    return (
        (1 - r1)[:, None] * t[:, 0]
        + (r1 * (1 - r2))[:, None] * t[:, 1]
        + (r1 * r2)[:, None] * t[:, 2]
    )


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance ``(mean_a min_b |a-b| + mean_b min_a |a-b|) / 2``
    (L2 distances, not squared; units of the inputs).

    >>> chamfer_distance(np.zeros((1, 3)), np.array([[0.0, 0, 2]]))
    2.0
    """
    from scipy.spatial import cKDTree

    a, b = _check_points(a), _check_points(b)
    if len(a) == 0 or len(b) == 0:
        raise DegenerateInputError("Chamfer distance of an empty point set")
    d_ab = cKDTree(b).query(a)[0]
    d_ba = cKDTree(a).query(b)[0]
    return float(0.5 * (d_ab.mean() + d_ba.mean()))


def marching_cubes_mesh(
    values: np.ndarray, origin: np.ndarray, spacing: float, level: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """The ``level`` iso-surface of a sampled SDF (Marching Cubes, scikit-image).

    Args:
        values: ``(G, G, G)`` samples, ``values[i, j, k]`` at ``origin + spacing (i, j, k)``.
        origin: ``(3,)``. spacing: grid step.
    Returns:
        ``vertices (V, 3)`` in the grid's frame, ``faces (F, 3)``.
    Raises:
        InputError: scikit-image is not installed.
        DegenerateInputError: the field never crosses ``level``.
    """
    try:
        from skimage.measure import marching_cubes
    except ModuleNotFoundError:
        raise InputError(
            "marching cubes needs scikit-image: pip install 'pipspose[crosstask]'"
        ) from None
    vals = np.asarray(values, dtype=np.float64)
    if vals.ndim != 3 or min(vals.shape) < 2:
        raise InputError(f"values must be a (G, G, G) grid, got {vals.shape}")
    if not (vals.min() < level < vals.max()):
        raise DegenerateInputError(
            f"the SDF ({vals.min():.3g} .. {vals.max():.3g}) never crosses level {level}"
        )
    verts, faces, _n, _v = marching_cubes(vals, level=level, spacing=(spacing,) * 3)
    return verts + np.asarray(origin, dtype=np.float64), faces.astype(np.int64)


_SOURCE = re.compile(r"^(?P<frame>.+)#inst(?P<inst>\d+)$")


def mesh_for_nocs_source(data_root: Path | str, source: str) -> tuple[np.ndarray, np.ndarray]:
    """The canonical mesh ``(vertices (V, 3), faces (F, 3))`` of a synthetic NOCS
    sample, from its ``Sample.source`` (``.../CAMERA/<split>/<scene>/<idx>#inst<k>``):
    the frame's ``_meta.txt`` names the model, found in ``obj_models/*/<synset>/<name>``.
    """

    m = _SOURCE.match(source)
    if m is None:
        raise InputError(f"source {source!r} is not '<frame>#inst<id>'")
    meta = Path(m["frame"] + "_meta.txt")
    if not meta.is_file():
        raise DataFormatError(meta, "frame meta file of the sample not found")
    inst = int(m["inst"])
    for line in meta.read_text().splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[0] == str(inst):
            synset, name = parts[2], parts[3]
            break
    else:
        raise DataFormatError(meta, f"no line for instance {inst} (expected 'id cls synset name')")
    hits = sorted(Path(data_root).glob(f"obj_models/*/{synset}/{name}/model.obj"))
    if not hits:
        raise DataFormatError(
            Path(data_root) / "obj_models", f"model {synset}/{name} of {source} not found"
        )
    model = read_nocs_model(hits[0], style="camera")
    return model.vertices, model.faces
