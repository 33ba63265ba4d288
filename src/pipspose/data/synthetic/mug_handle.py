"""Find the handle of a real (ShapeNet) mug mesh, so that its per-view visibility can be
measured from the render as for the procedural mugs (NOCS's ``gt_handle_visibility``).

Procedural mugs carry their part ids. A ShapeNet mug is one triangle soup, so the handle is
found geometrically, in the canonical frame (y up): the body is a surface of revolution
about a vertical axis and the handle is the one angular sector where surface sticks out
beyond the body's radius.

1. Surface samples (area-uniform) are projected on the ``xz`` plane; the axis centre is
   their median, recomputed once without the points found to stick out.
2. The body radius is the median over 36 angular bins of each bin's 90th-percentile
   radius; a bin whose 90th-percentile radius exceeds it by :data:`SECTOR_RATIO` is a
   handle bin.
3. Handle faces: centroid in a handle bin (or its neighbours) and farther from the axis
   than :data:`FACE_RATIO` times the body radius.

A mug without such a sector (or any other shape) gets no handle faces, which means
"handle always visible" downstream.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from pipspose.data.synthetic import shapes

__all__ = ["FACE_RATIO", "SECTOR_RATIO", "handle_faces"]

BINS = 36
SECTOR_RATIO = 1.25
FACE_RATIO = 1.05
_SAMPLES = 20000


def _polar(xz: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = xz - centre
    r = np.hypot(d[:, 0], d[:, 1])
    b = ((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * BINS).astype(np.int64) % BINS
    return r, b


def _bin_radius(r: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(BINS)
    for k in range(BINS):
        sel = r[b == k]
        out[k] = np.percentile(sel, 90) if len(sel) else 0.0
    return out


def handle_faces(mesh: trimesh.Trimesh, generator: torch.Generator | None = None) -> np.ndarray:
    """Boolean ``(F,)``: the faces of ``mesh`` (canonical frame, y up) that form a mug's
    handle; all ``False`` when no sector sticks out of a round body.

    >>> body = trimesh.creation.cylinder(radius=0.4, height=0.9, sections=32)
    >>> _ = body.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    >>> bool(handle_faces(body).any())
    False
    """
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    pts = shapes.sample_surface(mesh, _SAMPLES, g)
    xz = pts[:, [0, 2]]
    centre = np.median(xz, axis=0)
    for it in range(2):
        r, b = _polar(xz, centre)
        radius = _bin_radius(r, b)
        body = float(np.median(radius[radius > 0])) if (radius > 0).any() else 0.0
        out_bins = radius > SECTOR_RATIO * body
        if not out_bins.any() or out_bins.sum() > BINS // 3:
            return np.zeros(len(mesh.faces), dtype=bool)  # round (or not a mug): no handle
        if it == 0:  # the axis again, without the handle's pull on the median
            centre = np.median(xz[~(out_bins[b] & (r > FACE_RATIO * body))], axis=0)
    grown = out_bins | np.roll(out_bins, 1) | np.roll(out_bins, -1)
    cr, cb = _polar(np.asarray(mesh.triangles_center)[:, [0, 2]], centre)
    return grown[cb] & (cr > FACE_RATIO * body)
