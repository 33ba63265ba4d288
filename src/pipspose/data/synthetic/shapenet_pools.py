"""ShapeNet-C from real meshes: the train / test / novel-shape pools of a ShapeNetCore.v2
folder and each model's Chamfer distance to its category mean shape.

The procedural benchmark draws novel shapes from parameters outside the training range.
With real meshes there are no parameters, so the same protocol is built from distances:

1. **Models used.** Per category, the models of ``<root>/<synset>`` are taken in a seeded
   random order until ``instances + 2 * test_instances`` readable ones are found (an
   unreadable OBJ is skipped and listed in ``skipped``). A category with fewer readable
   models splits what it has in the same proportions, at least one model per pool.
2. **Mean shape** (documented choice; ShapeNet-C used the SPD mean of Tian et al. 2020, a
   learned latent average we cannot train here): the *Chamfer medoid* of the models used,
   i.e. the model whose summed Chamfer distance to all the others is smallest, with every
   model normalised to the canonical frame (box centred, unit diagonal, y up). A real
   model, so it is a valid shape, and the most typical one of the sample.
3. **Pools.** ``novel`` = the ``test_instances`` models farthest (Chamfer) from the medoid:
   the "large shape variation" subset of the paper. ``test`` = a seeded random draw of the
   remaining models, the medoid excluded (unseen instances of the training distribution,
   for the holdout-pose / occlusion / noise subsets). ``train`` = the rest, medoid included.

Every model's Chamfer distance to the medoid is recorded (``Instance.chamfer_mm``, at the
instance's metric size) for the per-subset statistics, exactly as for procedural shapes.
A real mug's handle is found geometrically (:mod:`.mug_handle`), so that its per-view
visibility is measured from the render as for the procedural mugs.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from pipspose.data.shapenet import normalise_vertices, read_shapenet_mesh
from pipspose.data.synthetic import shapes
from pipspose.data.synthetic.mug_handle import handle_faces
from pipspose.data.synthetic.seeds import frame_generator
from pipspose.errors import DataFormatError, InputError

log = logging.getLogger(__name__)

#: Category of every ShapeNet synset the benchmark knows (the NOCS six + ShapeNet-C's extras).
CATEGORY_OF_SYNSET = {syn: cat for cat, syn in shapes.SYNSETS.items()}
MeshLoader = Callable[[str, bool], trimesh.Trimesh]
#: Surface samples per model for the medoid's pairwise Chamfer matrix (``n^2`` pairs).
MEDOID_POINTS = 512


@dataclass(frozen=True)
class ShapeNetSource:
    """Where the real meshes come from.

    Attributes:
        root: the ``ShapeNetCore.v2`` folder.
        synsets: synset ids (or category names) to use; empty: the synsets of the
            preset's categories that exist under ``root``.

    ShapeNetCore.v2's normalised models are y-up, the canonical frame's up axis.
    """

    root: str
    synsets: tuple[str, ...] = ()

    def key(self) -> dict[str, Any]:
        """JSON form, recorded with the dataset (resume / "another dataset" checks)."""
        return {"root": str(Path(self.root).resolve()), "synsets": list(self.synsets)}


@dataclass
class PoolReport:
    """What :func:`shapenet_pools` chose, for ``synth_info.json``."""

    mean_shape: dict[str, str] = field(default_factory=dict)
    """Model id of each category's Chamfer medoid."""
    available: dict[str, int] = field(default_factory=dict)
    """Model folders found per category."""
    skipped: list[dict[str, str]] = field(default_factory=list)
    """``{"path", "problem"}`` of every unreadable model passed over."""


def resolve_synsets(source: ShapeNetSource, categories: Sequence[str]) -> list[str]:
    """Synset ids to use: ``source.synsets`` (ids or category names), else those of
    ``categories`` present under the root.

    >>> resolve_synsets(ShapeNetSource("/nowhere", ("mug", "02876657")), ())
    ['03797390', '02876657']
    """
    out = []
    for s in source.synsets:
        syn = shapes.SYNSETS.get(s, s)
        if syn not in CATEGORY_OF_SYNSET:
            known = ", ".join(f"{k} ({c})" for k, c in sorted(CATEGORY_OF_SYNSET.items()))
            raise InputError(f"--synsets: unknown synset or category {s!r}; known: {known}")
        if syn not in out:
            out.append(syn)
    if out:
        return out
    root = Path(source.root)
    if not root.is_dir():
        raise DataFormatError(root, "ShapeNetCore folder not found")
    found = [shapes.SYNSETS[c] for c in categories if (root / shapes.SYNSETS[c]).is_dir()]
    if not found:
        want = ", ".join(f"{shapes.SYNSETS[c]} ({c})" for c in categories)
        raise DataFormatError(root, f"holds none of the preset's synset folders: {want}")
    return found


def load_model_mesh(path: str, segment_handle: bool = False) -> trimesh.Trimesh:
    """The canonical mesh of one ShapeNet OBJ (box centred, unit diagonal, y up), with
    ``metadata["part_ids"]`` ``(F,)``: all body, or with ``segment_handle`` (mugs) the
    faces :func:`.mug_handle.handle_faces` finds marked as the handle. Not cached: see
    :func:`pipspose.data.synthetic.instances.instance_mesh`."""
    v, f = read_shapenet_mesh(path)
    try:
        v, _ = normalise_vertices(v, "y")
    except InputError as err:
        raise DataFormatError(path, str(err)) from err
    mesh = trimesh.Trimesh(v, f, process=False)
    if not float(mesh.area) > 0:
        raise DataFormatError(path, "the mesh has zero surface area")
    parts = np.full(len(f), shapes.PART_BODY)
    if segment_handle:
        parts[handle_faces(mesh)] = shapes.PART_HANDLE
    mesh.metadata["part_ids"] = parts
    return mesh


def _chamfer_points(mesh: trimesh.Trimesh, n: int, generator: torch.Generator) -> np.ndarray:
    return shapes.sample_surface(mesh, n, generator)


def chamfer_matrix(points: Sequence[np.ndarray]) -> np.ndarray:
    """Symmetric Chamfer distances ``(M, M)`` between point sets ``(N_i, 3)``, same
    definition as :func:`pipspose.data.synthetic.shapes.chamfer_distance`.

    >>> p = [np.zeros((1, 3)), np.ones((1, 3))]
    >>> chamfer_matrix(p).round(4).tolist()
    [[0.0, 1.7321], [1.7321, 0.0]]
    """
    trees = [cKDTree(p) for p in points]
    m = len(points)
    one_way = np.zeros((m, m))
    for i in range(m):
        for j in range(m):
            if i != j:
                one_way[i, j] = trees[j].query(points[i])[0].mean()
    return 0.5 * (one_way + one_way.T)


def pool_sizes(n: int, train: int, test: int) -> tuple[int, int, int]:
    """``(train, test, novel)`` counts for ``n`` usable models when ``train + 2 test``
    are wanted: the wanted counts if there are enough, else the same proportions with
    at least one model per pool.

    >>> pool_sizes(10, 4, 2), pool_sizes(3, 4, 2), pool_sizes(5, 4, 2)
    ((4, 2, 2), (1, 1, 1), (3, 1, 1))
    """
    want = train + 2 * test
    if n >= want:
        return train, test, test
    if n < 3:
        raise InputError(f"need at least 3 models (train, test, novel), got {n}")
    k = max(1, int(round(n * test / want)))
    k = min(k, (n - 1) // 2)
    return n - 2 * k, k, k


def _readable_models(
    root: Path, synset: str, wanted: int, seed: int, report: PoolReport, load: MeshLoader
) -> list[tuple[str, str, trimesh.Trimesh]]:
    """``(model_id, obj path, mesh)`` of up to ``wanted`` readable models (seeded draw),
    sorted by model id."""
    d = root / synset
    if not d.is_dir():
        raise DataFormatError(d, f"synset folder {synset} not found")
    ids = sorted(p.name for p in d.iterdir() if p.is_dir())
    report.available[CATEGORY_OF_SYNSET[synset]] = len(ids)

    order = torch.randperm(len(ids), generator=frame_generator(seed, "shapenet", synset)).tolist()
    picked: list[tuple[str, str, trimesh.Trimesh]] = []
    for i in order:
        if len(picked) == wanted:
            break
        path = d / ids[i] / "models" / "model_normalized.obj"
        try:
            mesh = load(str(path), synset == shapes.SYNSETS["mug"])
        except DataFormatError as err:
            report.skipped.append({"path": str(path), "problem": str(err)})
            log.warning("skipping unreadable ShapeNet model: %s", err)
            continue
        picked.append((ids[i], str(path), mesh))
    return sorted(picked, key=lambda m: m[0])


def shapenet_pools(
    source: ShapeNetSource,
    synsets: Sequence[str],
    counts: tuple[int, int],
    seed: int,
    chamfer_points: int,
    load: MeshLoader = load_model_mesh,
) -> tuple[dict[str, dict[str, list[tuple[str, str, float]]]], PoolReport]:
    """Split each synset's models into pools.

    Args:
        synsets: from :func:`resolve_synsets`.
        counts: ``(instances, test_instances)`` of the preset.
        chamfer_points: surface samples per model for the recorded Chamfer distance.
        load: ``(obj path, segment_handle) -> canonical mesh`` (a caching loader).
    Returns:
        ``{category: {pool: [(model_id, obj path, Chamfer to the medoid in units of the
        box diagonal)]}}`` for pools ``train``, ``test``, ``novel``, and the report.
    """

    root, report = Path(source.root).resolve(), PoolReport()
    if not root.is_dir():
        raise DataFormatError(root, "ShapeNetCore folder not found")
    out: dict[str, dict[str, list[tuple[str, str, float]]]] = {}
    for syn in synsets:
        cat = CATEGORY_OF_SYNSET[syn]
        found = _readable_models(root, syn, counts[0] + 2 * counts[1], seed, report, load)
        models = [(mid, path) for mid, path, _ in found]
        meshes = [mesh for _, _, mesh in found]
        try:
            n_train, n_test, n_novel = pool_sizes(len(models), *counts)
        except InputError as err:
            raise DataFormatError(root / syn, f"{err} readable models of {cat}") from None
        pts = [
            _chamfer_points(m, MEDOID_POINTS, frame_generator(seed, "medoid", syn, mid))
            for m, (mid, _) in zip(meshes, models)
        ]
        medoid = int(np.argmin(chamfer_matrix(pts).sum(axis=1)))
        mean = meshes[medoid]
        report.mean_shape[cat] = models[medoid][0]
        cd = np.array(
            [
                shapes.chamfer_distance(
                    m, mean, chamfer_points, frame_generator(seed, "chamfer", syn, mid)
                )
                if k != medoid
                else 0.0
                for k, (m, (mid, _)) in enumerate(zip(meshes, models))
            ]
        )
        # Farthest from the mean shape first; ties by model id (the list is id-sorted).
        far = sorted((k for k in range(len(models)) if k != medoid), key=lambda k: -cd[k])
        novel = sorted(far[:n_novel])
        rest = far[n_novel:]
        g = frame_generator(seed, "shapenet_test_pool", syn)
        test = sorted(rest[i] for i in torch.randperm(len(rest), generator=g)[:n_test].tolist())
        train = sorted(set(range(len(models))) - set(novel) - set(test))  # n_train models
        out[cat] = {
            pool: [(models[k][0], models[k][1], float(cd[k])) for k in ks]
            for pool, ks in (("train", train), ("test", test), ("novel", novel))
        }
    return out, report
