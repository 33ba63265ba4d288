"""Search for rotations that align a mesh with itself (unintended symmetries).

A pose network cannot tell apart two poses related by a rotation ``R`` that maps the
shape onto itself; unless ``R`` is one of the category's declared symmetries, every such
ambiguity shows up as gross rotation errors. :func:`search_self_alignments` finds them:
rigid point-to-point ICP (nearest neighbours by ``cKDTree``, Kabsch steps) from many
start rotations, a refinement of every distinct converged pose against a dense sample,
and a score of each against the *resampling floor*, what two independent surface samples
of the same mesh reach without moving (a perfect symmetry reaches it too).

The score has two parts, both from the nearest-neighbour distances of the moved dense
sample to the other one and back (unsquared, in the mesh's units: a canonical mesh has
box diagonal 1, so 0.001 is 1 mm per metre of diagonal):

* the Chamfer distance, their mean (:func:`.shapes.chamfer_distance`), which sees an
  offset of the whole surface (a laptop lid swapped with a thicker base);
* their ``quantile`` (0.98), which sees a part that lands where there is no surface (a
  can's domed bottom swapped with its lid) even when the part is too small to move the
  mean by much: a part of 5 % of the surface moved by ``D`` adds only ``0.05 D`` to it.

:attr:`SelfAlignments.ratio` is the larger of the two ratios to their floors: a rotation
aligns the shape only when the surface matches everywhere. Both floors shrink like
``1 / sqrt(n_eval)``, so ratios are comparable only at the same ``n_eval``.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from pipspose.data.synthetic import shapes
from pipspose.data.synthetic.shapes import sample_surface
from pipspose.errors import InputError
from pipspose.geometry.symmetry import NOCS_CLASS_IDS, Symmetry

__all__ = [
    "SelfAlignments",
    "category_symmetry",
    "icp_point_to_point",
    "report",
    "rotation_angle_deg",
    "search_self_alignments",
    "start_rotations",
    "symmetry_distance_deg",
]


class SelfAlignments(NamedTuple):
    """Distinct self-alignments of a mesh, best (lowest :attr:`ratio`) first.

    Attributes:
        R: ``(K, 3, 3)`` rotations; ``x -> R x + t`` maps the mesh (nearly) onto itself.
        t: ``(K, 3)`` translations.
        chamfer: ``(K,)`` Chamfer distance of the aligned dense samples.
        tail: ``(K,)`` the ``quantile`` of their nearest-neighbour distances.
        symmetry_deg: ``(K,)`` degrees from each ``R`` to the nearest declared symmetry
            (the identity included), see :func:`symmetry_distance_deg`.
        floor: Chamfer distance of the two dense samples, unmoved.
        tail_floor: the ``quantile`` of their distances, unmoved.
    """

    R: np.ndarray
    t: np.ndarray
    chamfer: np.ndarray
    tail: np.ndarray
    symmetry_deg: np.ndarray
    floor: float
    tail_floor: float

    @property
    def ratio(self) -> np.ndarray:
        """``(K,)`` the larger of ``chamfer / floor`` and ``tail / tail_floor``."""
        return np.maximum(self.chamfer / self.floor, self.tail / self.tail_floor)

    def worst(self, min_deg: float = 10.0) -> int | None:
        """Index of the best-aligning rotation more than ``min_deg`` from every declared
        symmetry, or ``None`` when there is none."""
        far = np.flatnonzero(self.symmetry_deg > min_deg)
        return None if far.size == 0 else int(far[np.argmin(self.ratio[far])])

    def worst_ratio(self, min_deg: float = 10.0) -> float:
        """:attr:`ratio` of :meth:`worst` (``inf`` when there is none)."""
        i = self.worst(min_deg)
        return float("inf") if i is None else float(self.ratio[i])


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angles of ``R`` ``(*, 3, 3)`` in degrees: ``(*)``.

    >>> round(float(rotation_angle_deg(Rotation.from_euler("x", 30, degrees=True).as_matrix())), 6)
    30.0
    """
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = R - np.swapaxes(R, -1, -2)
    sin = 0.5 * np.linalg.norm(
        np.stack([skew[..., 2, 1], skew[..., 0, 2], skew[..., 1, 0]]), axis=0
    )
    return np.degrees(np.arctan2(sin, cos))  # accurate near 0 and 180, unlike arccos


def _half_turns(axes: np.ndarray) -> np.ndarray:
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    return Rotation.from_rotvec(np.pi * axes).as_matrix()


def start_rotations() -> np.ndarray:
    """ICP start rotations: the 60 of the icosahedral group, plus the half turns about
    x, y, z, the six face diagonals and the four body diagonals of the cube, without
    duplicates (identity first).

    Returns:
        ``(G, 3, 3)``.

    >>> start_rotations().shape
    (70, 3, 3)
    """
    return _start_rotations().copy()


@lru_cache(maxsize=1)
def _start_rotations() -> np.ndarray:
    ico = Rotation.create_group("I").as_matrix()
    axes = np.array(
        [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
        + [[1, 1, 0], [1, -1, 0], [0, 1, 1], [0, 1, -1], [1, 0, 1], [1, 0, -1]]
        + [[1, 1, 1], [1, 1, -1], [1, -1, 1], [-1, 1, 1]],
        dtype=float,
    )
    out = [np.eye(3)]
    for R in np.concatenate([ico, _half_turns(axes)]):
        if rotation_angle_deg(np.stack(out).transpose(0, 2, 1) @ R).min() > 1e-3:
            out.append(R)
    return np.stack(out)


_MAX_TIMES = 16


def _kabsch(P: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid ``(R, t)`` with ``R P + t ~ Y``; ``P (N, 3)``, ``Y (K, N, 3)``
    -> ``(K, 3, 3)``, ``(K, 3)``."""
    mp, my = P.mean(0), Y.mean(1)
    H = np.einsum("ni,knj->kij", P - mp, Y - my[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("kji,kjl->kil", Vt, U.transpose(0, 2, 1))))
    D = np.zeros((len(H), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("kji,kjl,klm->kim", Vt, D, U.transpose(0, 2, 1))
    return R, my - np.einsum("kij,j->ki", R, mp)


def icp_point_to_point(
    source: np.ndarray,
    target: np.ndarray,
    R0: np.ndarray,
    t0: np.ndarray,
    iterations: int = 30,
    tree: cKDTree | None = None,
    accelerate: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigid point-to-point ICP from ``K`` starts at once.

    Point-to-point ICP creeps along directions in which the surface slides over itself
    (a bowl's near-spherical wall, a laptop along its hinge), so with ``accelerate`` a
    step that points the same way as the previous one (cosine > 0.95 of the stacked
    rotation vector and translation) is repeated, twice as often as the time before (up
    to 16 times) until the direction changes: a simple form of Besl and McKay's (1992)
    extrapolation.

    Args:
        source: ``(N, 3)`` points moved by ``x -> R x + t``.
        target: ``(M, 3)`` points they are matched to (nearest neighbour).
        R0: ``(K, 3, 3)`` start rotations.
        t0: ``(K, 3)`` start translations.
        iterations: Kabsch steps.
        tree: a ``cKDTree`` of ``target``, when the caller has one.
        accelerate: repeat the steps that keep their direction.
    Returns:
        ``R (K, 3, 3)``, ``t (K, 3)`` and the mean nearest-neighbour distance ``(K,)``
        of the moved source after the last step.

    >>> P = np.random.default_rng(0).normal(size=(200, 3)) * [3.0, 2.0, 1.0]
    >>> Rt = Rotation.from_euler("z", 20, degrees=True).as_matrix()
    >>> R, t, r = icp_point_to_point(P, P @ Rt.T, np.eye(3)[None], np.zeros((1, 3)))
    >>> bool(rotation_angle_deg(Rt.T @ R[0]) < 1e-3), bool(r[0] < 1e-9)
    (True, True)
    """
    if source.ndim != 2 or source.shape[1] != 3 or target.ndim != 2 or target.shape[1] != 3:
        raise InputError(f"source and target must be (N, 3), got {source.shape}, {target.shape}")
    if R0.ndim != 3 or R0.shape[1:] != (3, 3) or t0.shape != (len(R0), 3):
        raise InputError(f"R0 must be (K, 3, 3) and t0 (K, 3), got {R0.shape}, {t0.shape}")
    tree = cKDTree(target) if tree is None else tree
    R, t = R0.astype(np.float64), t0.astype(np.float64)
    prev = np.zeros((len(R), 6))
    times = np.ones(len(R), dtype=np.int64)
    for _ in range(iterations):
        moved = np.einsum("kij,nj->kni", R, source) + t[:, None]
        _, idx = tree.query(moved.reshape(-1, 3))
        R_new, t_new = _kabsch(source, target[idx.reshape(len(R), -1)])
        if accelerate:
            R_d = R_new @ R.transpose(0, 2, 1)
            t_d = t_new - np.einsum("kij,kj->ki", R_d, t)
            step = np.concatenate([Rotation.from_matrix(R_d).as_rotvec(), t_d], axis=1)
            size = np.linalg.norm(step, axis=1)
            # Steps at rounding level (converged) keep a direction by accident; repeated
            # they would run away.
            same_way = ((step * prev).sum(1) > 0.95 * size * np.linalg.norm(prev, axis=1)) & (
                size > 1e-9
            )
            times = np.where(same_way, np.minimum(2 * times, _MAX_TIMES), 1)
            for j in range(1, int(times.max())):  # the step taken `times` times in all
                more = times > j
                R_new[more] = R_d[more] @ R_new[more]
                t_new[more] = np.einsum("kij,kj->ki", R_d[more], t_new[more]) + t_d[more]
            prev = step
        R, t = R_new, t_new
    moved = np.einsum("kij,nj->kni", R, source) + t[:, None]
    dist, _ = tree.query(moved.reshape(-1, 3))
    return R, t, dist.reshape(len(R), -1).mean(1)


def symmetry_distance_deg(R: np.ndarray, symmetry: Symmetry) -> np.ndarray:
    """Degrees from each rotation to the nearest rotation of ``symmetry``.

    With a continuous axis ``a`` the symmetry set is ``{R_a(theta) R_d}``, and the
    geodesic distance of ``R`` to it is the angle between ``a`` and ``R R_d^T a``
    (minimised over the discrete ``R_d``).

    Args:
        R: ``(K, 3, 3)``.
        symmetry: the category's declared symmetry.
    Returns:
        ``(K,)`` degrees.

    >>> Ry = Rotation.from_euler("y", 70, degrees=True).as_matrix()[None]
    >>> symmetry_distance_deg(Ry, Symmetry(np.eye(3)[None], np.array([0.0, 1.0, 0.0]))).round(6)
    array([0.])
    >>> symmetry_distance_deg(Ry, Symmetry(np.eye(3)[None])).round(6)
    array([70.])
    """
    rel = np.einsum("kij,slj->ksil", R, symmetry.rotations)  # R R_d^T
    if symmetry.axis is None:
        ang = rotation_angle_deg(rel)
    else:
        moved = np.einsum("ksij,j->ksi", rel, symmetry.axis)
        cos = moved @ symmetry.axis
        sin = np.linalg.norm(np.cross(moved, symmetry.axis), axis=-1)
        ang = np.degrees(np.arctan2(sin, cos))
    return ang.min(axis=1)


def _distinct(
    R: np.ndarray, order: np.ndarray, min_deg: float, symmetry: Symmetry | None = None
) -> list[int]:
    """Greedy pick, in ``order``, of the rotations more than ``min_deg`` from every pick
    before them; with ``symmetry``, ``R_i`` and ``R_j`` are the same pick when
    ``R_i R_j^T`` is within ``min_deg`` of a symmetry (self-alignments come in cosets)."""
    keep: list[int] = []
    for i in order:
        rel = R[keep] @ R[i].T
        far = rotation_angle_deg(rel) if symmetry is None else symmetry_distance_deg(rel, symmetry)
        if not keep or far.min() > min_deg:
            keep.append(int(i))
    return keep


def _scores(
    R: np.ndarray,
    t: np.ndarray,
    dense: tuple[np.ndarray, np.ndarray, cKDTree, cKDTree],
    n_query: int,
    quantile: float,
) -> tuple[float, float]:
    """Chamfer distance and distance ``quantile`` of the moved sample ``R a + t`` and
    ``b``, ``dense = (a, b, tree_a, tree_b)``. The first ``n_query`` points of each side
    are matched against the whole other side (so the floor is that of the dense samples);
    the distance of ``b`` to the moved ``a`` is that of ``R^T (b - t)`` to ``a``, so both
    trees stay fixed."""
    a, b, tree_a, tree_b = dense
    d_ab, _ = tree_b.query(a[:n_query] @ R.T + t)
    d_ba, _ = tree_a.query((b[:n_query] - t) @ R)
    both = np.concatenate([d_ab, d_ba])
    return float(both.mean()), float(np.quantile(both, quantile))


def _search(
    a: np.ndarray,
    b: np.ndarray,
    centre: np.ndarray,
    symmetry: Symmetry,
    iterations: int,
    slack: float,
    distinct_deg: float,
) -> tuple[np.ndarray, np.ndarray]:
    """ICP of ``a`` onto ``b`` from every start rotation about ``centre``; the converged
    poses distinct up to ``symmetry`` whose mean residual is within ``slack`` of the
    best, best first."""
    tree = cKDTree(b)
    R0 = start_rotations()
    t0 = centre - R0 @ centre
    R, t, _ = icp_point_to_point(a[: len(a) // 4], b, R0, t0, iterations, tree=tree)
    first = _distinct(R, np.arange(len(R)), distinct_deg)
    R, t, resid = icp_point_to_point(a, b, R[first], t[first], max(1, iterations // 3), tree=tree)
    keep = _distinct(R, np.argsort(resid, kind="stable"), distinct_deg, symmetry)
    keep = [k for k in keep if resid[k] <= slack * resid.min()]
    return R[keep], t[keep]


def search_self_alignments(
    mesh: trimesh.Trimesh,
    symmetry: Symmetry,
    generator: torch.Generator,
    n_icp: int = 800,
    n_eval: int = 50000,
    iterations: int = 20,
    refine_iterations: int = 15,
    quantile: float = 0.98,
    slack: float = 1.5,
    distinct_deg: float = 5.0,
    min_deg: float = 10.0,
) -> SelfAlignments:
    """Every distinct rotation that ICP converges to when aligning ``mesh`` with itself
    about as well as the identity does.

    Two independent area-uniform samples of ``n_icp`` points are aligned by ICP from
    each of :func:`start_rotations` (turning about the surface centroid, which every
    symmetry fixes): ``iterations`` steps with a quarter of the source points, then a
    third as many with all of them. Converged poses within ``distinct_deg`` of a better
    one are dropped, and so are those whose mean residual exceeds ``slack`` times the
    best one: at ``n_icp`` points the floor is so high that 1.5 times it is already a
    misalignment of many dense floors. Of the poses within ``min_deg`` of a declared
    symmetry only the best is kept (it stands for the identity; the others are copies
    along a continuous axis, or the same pose not yet converged on a smooth surface).
    The rest are refined against a dense sample of ``n_eval`` points, once as they are
    and once turned exactly about the centroid, and the better refinement is scored by
    :func:`_scores`; the floors are the scores of the identity.

    Args:
        mesh: ``(V, 3)`` vertices and faces, any frame.
        symmetry: the declared symmetry of ``mesh`` (in the frame of ``mesh``).
        generator: draws the samples.
        n_icp: points per sample during the search.
        n_eval: points per dense sample (refinement, scores and floors).
        iterations: ICP steps of the coarse search.
        refine_iterations: ICP steps of ``2 n_icp`` points against the dense sample.
        quantile: the distance quantile of :attr:`SelfAlignments.tail`.
        slack: residual ratio to the best start that still counts as aligned.
        distinct_deg: converged rotations closer than this are one alignment.
        min_deg: poses this close to a declared symmetry count as that symmetry.
    Returns:
        :class:`SelfAlignments`, best first; one of them is (close to) the identity.
    """
    if min(n_icp, n_eval) < 40:
        raise InputError(f"n_icp and n_eval must be at least 40, got {n_icp}, {n_eval}")
    if not 0.5 <= quantile < 1.0:
        raise InputError(f"quantile must be in [0.5, 1), got {quantile}")
    a, b = sample_surface(mesh, n_icp, generator), sample_surface(mesh, n_icp, generator)
    # Every symmetry fixes the surface's centroid, so the starts turn about it (exact,
    # where the centroids of two samples differ by ~1 % of the diagonal, which ICP then
    # takes many steps to slide away along a flat face).
    centre = (mesh.triangles_center * mesh.area_faces[:, None]).sum(0) / mesh.area
    R, t = _search(a, b, centre, symmetry, iterations, slack, distinct_deg)
    near = symmetry_distance_deg(R, symmetry) <= min_deg
    keep = np.flatnonzero(~near)
    if near.any():
        keep = np.concatenate([[np.flatnonzero(near)[0]], keep])

    da, db = sample_surface(mesh, n_eval, generator), sample_surface(mesh, n_eval, generator)
    dense = (da, db, cKDTree(da), cKDTree(db))
    n_query = min(n_eval, 10 * n_icp)
    R, t, _ = icp_point_to_point(
        da[: 2 * n_icp], db, R[keep], t[keep], refine_iterations, tree=dense[3]
    )
    # ICP slides only slowly along a flat face (the restoring pull comes from its edges
    # alone), so each pose is refined again after turning it exactly about the centroid,
    # where a symmetry must put it; the better of the two counts.
    R2, t2, _ = icp_point_to_point(
        da[: 2 * n_icp], db, R, centre - R @ centre, refine_iterations, tree=dense[3]
    )
    floor, tail_floor = _scores(np.eye(3), np.zeros(3), dense, n_query, quantile)

    def ratio_of(score: tuple[float, float]) -> float:
        return max(score[0] / floor, score[1] / tail_floor)

    scores = np.zeros((len(R), 2))
    for k in range(len(R)):
        tries = [
            (_scores(Rk, tk, dense, n_query, quantile), Rk, tk)
            for Rk, tk in ((R[k], t[k]), (R2[k], t2[k]))
        ]
        scores[k], R[k], t[k] = min(tries, key=lambda x: ratio_of(x[0]))
    ratio = np.maximum(scores[:, 0] / floor, scores[:, 1] / tail_floor)
    kept = _distinct(R, np.argsort(ratio, kind="stable"), distinct_deg, symmetry)
    R, t, scores = R[kept], t[kept], scores[kept]
    return SelfAlignments(
        R, t, scores[:, 0], scores[:, 1], symmetry_distance_deg(R, symmetry), floor, tail_floor
    )


def category_symmetry(category: str, handle_visibility: int = 0) -> Symmetry:
    """The declared symmetry of a synthetic category, as the loss and the metrics use it:
    the y axis for bottle, bowl and can, none for the others, and for the mug the y axis
    when its handle is hidden (``handle_visibility=0``, the default: the most any view
    of the category declares, so that a search finds the ambiguities beyond it).

    >>> category_symmetry("can").axis, category_symmetry("laptop").is_symmetric
    (array([0., 1., 0.]), False)
    >>> category_symmetry("mug").is_symmetric, category_symmetry("mug", 1).is_symmetric
    (True, False)
    """
    if category not in shapes.SHAPE_PARAMS:
        raise InputError(f"category must be one of {list(shapes.CATEGORIES)}, got {category!r}")
    return Symmetry.from_nocs_class(NOCS_CLASS_IDS[category], handle_visibility)


def report(
    categories: tuple[str, ...] = shapes.CATEGORIES, seeds: tuple[int, ...] = (0, 1)
) -> list[dict[str, Any]]:
    """The worst unintended self-alignment of the mean shape and of a train and a novel
    instance per seed of every category: one row each with ``category``, ``instance``,
    ``floor``, ``chamfer`` (of the worst rotation; ``nan`` without one), its ratio to
    the floor ``chamfer_ratio``, ``tail_ratio``, ``ratio`` and ``deg`` (from the nearest
    declared symmetry). ``python -m pipspose.data.synthetic.self_alignment`` prints it."""
    rows: list[dict[str, Any]] = []
    for category in categories:
        named = [("mean", shapes.mean_params(category))]
        for seed in seeds:
            for split in shapes.SPLITS:
                g = torch.Generator().manual_seed(seed)
                named.append((f"{split}{seed}", shapes.sample_params(category, split, g)))
        for name, params in named:
            mesh = shapes.make_shape(category, params)
            res = search_self_alignments(
                mesh, category_symmetry(category), torch.Generator().manual_seed(0)
            )
            i = res.worst()
            nan = float("nan")
            rows.append(
                {
                    "category": category,
                    "instance": name,
                    "floor": res.floor,
                    "chamfer": nan if i is None else float(res.chamfer[i]),
                    "chamfer_ratio": nan if i is None else float(res.chamfer[i] / res.floor),
                    "tail_ratio": nan if i is None else float(res.tail[i] / res.tail_floor),
                    "ratio": res.worst_ratio(),
                    "deg": nan if i is None else float(res.symmetry_deg[i]),
                }
            )
    return rows


if __name__ == "__main__":
    print("category  instance  floor    chamfer  chamfer/floor  tail/floor  deg")
    for row in report():
        print(
            "{category:9s} {instance:8s}  {floor:.5f}  {chamfer:.5f}  {chamfer_ratio:13.2f}"
            "  {tail_ratio:10.2f}  {deg:3.0f}".format(**row)
        )
