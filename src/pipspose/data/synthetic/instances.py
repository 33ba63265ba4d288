"""The shape instances of a generated benchmark: pools, meshes, Chamfer to the mean shape.

An :class:`Instance` is one row of ``synth_info.json``: a procedural shape (its
parameters, :mod:`.shapes`) or, with a ShapeNet source, a real model (its OBJ path,
:mod:`.shapenet_pools`). Instances are numbered ``obj_id = 1, 2, ...`` pool-major
(train, test, novel), then category, then index, for both kinds.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
import trimesh

from pipspose.data.synthetic import scenes, shapes
from pipspose.data.synthetic.presets import SynthPreset
from pipspose.data.synthetic.seeds import frame_generator
from pipspose.data.synthetic.shapenet_pools import (
    PoolReport,
    ShapeNetSource,
    load_model_mesh,
    shapenet_pools,
)
from pipspose.utils.atomic import atomic_write_bytes

__all__ = [
    "Instance",
    "cached_instance_table",
    "frame_generator",
    "instance_mesh",
    "instance_table",
    "use_mesh_cache",
]

POOLS = ("train", "test", "novel")


@dataclass(frozen=True)
class Instance:
    """One shape instance of a pool (a row of ``synth_info.json``)."""

    obj_id: int
    pool: str
    category: str
    model_name: str
    params: dict[str, float]
    """Shape parameters (procedural); empty for a ShapeNet model."""
    size_m: float
    """Box diagonal in metres."""
    colour: tuple[float, float, float]
    chamfer_mm: float = field(default=0.0)
    """Chamfer distance to the category mean shape, millimetres at ``size_m``."""
    source: str = field(default="")
    """The OBJ of a ShapeNet model; empty for a procedural shape."""


@lru_cache(maxsize=4096)
def _mesh(category: str, params: tuple[tuple[str, float], ...]) -> trimesh.Trimesh:
    return shapes.make_shape(category, dict(params))


#: Folder of the binary copies of ShapeNet meshes (``use_mesh_cache``); ``None``: none.
_MESH_CACHE: list[Path] = []


def use_mesh_cache(folder: Path | None) -> None:
    """Keep binary copies of the (canonical, segmented) ShapeNet meshes in ``folder``:
    parsing a large OBJ takes ~0.1-1 s, loading its copy milliseconds, and a worker
    cannot hold every model of a full-size run in memory."""
    _MESH_CACHE[:] = [] if folder is None else [Path(folder)]


@lru_cache(maxsize=64)
def _shapenet_mesh(source: str, mug: bool, cache: Path | None) -> trimesh.Trimesh:
    if cache is None:
        return load_model_mesh(source, mug)
    name = hashlib.sha256(f"{source}|{mug}".encode()).hexdigest()[:24]
    path = cache / f"{name}.npy"  # three arrays in a row: vertices, faces, part ids
    try:
        with open(path, "rb") as f:
            v, faces, parts = (np.load(f, allow_pickle=False) for _ in range(3))
        mesh = trimesh.Trimesh(v, faces, process=False)
        mesh.metadata["part_ids"] = parts
        return mesh
    except (OSError, ValueError, EOFError):
        pass  # absent or partial: rebuild it from the OBJ
    mesh = load_model_mesh(source, mug)
    buf = io.BytesIO()  # .npy bytes are deterministic (an .npz holds zip timestamps)
    for a in (mesh.vertices, mesh.faces, mesh.metadata["part_ids"]):
        np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())
    return mesh


def instance_mesh(inst: Instance) -> trimesh.Trimesh:
    """The canonical mesh (box centred, unit diagonal, ``metadata["part_ids"]``)."""
    if inst.source:
        cache = _MESH_CACHE[0] if _MESH_CACHE else None
        return _shapenet_mesh(inst.source, inst.category == "mug", cache)
    return _mesh(inst.category, tuple(sorted(inst.params.items())))


def _size_colour(preset: SynthPreset, g: torch.Generator) -> tuple[float, tuple]:
    size = 1.0 if preset.scale == "shapenet_c" else scenes.uniform(g, 0.1, 0.3)
    return size, tuple(scenes.uniform(g, 0.25, 0.95) for _ in range(3))


def _procedural_table(preset: SynthPreset, seed: int, with_chamfer: bool) -> list[Instance]:
    out: list[Instance] = []
    for pool, count in zip(POOLS, (preset.instances, preset.test_instances, preset.test_instances)):
        for category in preset.categories:
            for k in range(count):
                g = frame_generator(seed, "instance", pool, category, k)
                params = shapes.sample_params(category, "novel" if pool == "novel" else "train", g)
                size, colour = _size_colour(preset, g)
                name = f"{category}_{pool}_{k:03d}"
                out.append(Instance(len(out) + 1, pool, category, name, params, size, colour))
    if not with_chamfer:
        return out
    means = {c: shapes.mean_shape(c) for c in preset.categories}
    for k, i in enumerate(out):
        g = frame_generator(seed, "chamfer", i.obj_id)
        cd = shapes.chamfer_distance(instance_mesh(i), means[i.category], preset.chamfer_points, g)
        out[k] = replace(i, chamfer_mm=1000.0 * i.size_m * cd)
    return out


def _shapenet_table(
    preset: SynthPreset, seed: int, source: ShapeNetSource
) -> tuple[list[Instance], PoolReport]:
    synsets = [shapes.SYNSETS[c] for c in preset.categories]
    cache = _MESH_CACHE[0] if _MESH_CACHE else None
    pools, report = shapenet_pools(
        source,
        synsets,
        (preset.instances, preset.test_instances),
        seed,
        preset.chamfer_points,
        load=lambda path, mug: _shapenet_mesh(path, mug, cache),
    )
    out: list[Instance] = []
    for pool in POOLS:
        for category in preset.categories:
            for k, (model_id, path, cd) in enumerate(pools[category][pool]):
                g = frame_generator(seed, "instance", pool, category, k)
                size, colour = _size_colour(preset, g)
                out.append(
                    Instance(
                        len(out) + 1,
                        pool,
                        category,
                        model_id,
                        {},
                        size,
                        colour,
                        chamfer_mm=1000.0 * size * cd,
                        source=path,
                    )
                )
    return out, report


def instance_table(
    preset: SynthPreset,
    seed: int,
    with_chamfer: bool = True,
    shapenet: ShapeNetSource | None = None,
) -> list[Instance]:
    """All instances of every pool, numbered ``obj_id = 1, 2, ...`` in a fixed order.

    Args:
        shapenet: take real models from this source (its categories are
            ``preset.categories``) instead of procedural shapes; Chamfer distances are
            always computed then (they choose the novel pool).
    """
    if shapenet is not None:
        return _shapenet_table(preset, seed, shapenet)[0]
    return _procedural_table(preset, seed, with_chamfer)


def cached_instance_table(
    out: Path, preset: SynthPreset, seed: int, shapenet: ShapeNetSource | None = None
) -> tuple[list[Instance], dict | None]:
    """:func:`instance_table`, kept in ``_synth/instances.json`` so that a resumed run
    does not recompute every Chamfer distance (tens of seconds at the default size).

    Returns:
        The instances and, with ``shapenet``, the JSON form of its :class:`PoolReport`.
    """
    path = out / "_synth" / "instances.json"
    key = {
        "preset": json.loads(json.dumps(asdict(preset))),
        "seed": seed,
        **({"shapenet": shapenet.key()} if shapenet is not None else {}),
    }
    try:
        cached = json.loads(path.read_text())
        if cached["key"] == key:
            rows = cached["instances"]
            table = [Instance(**{**row, "colour": tuple(row["colour"])}) for row in rows]
            return table, cached.get("report")
    except (OSError, ValueError, KeyError, TypeError):
        pass  # absent or stale: recompute below
    report = None
    if shapenet is None:
        table = _procedural_table(preset, seed, True)
    else:
        table, rep = _shapenet_table(preset, seed, shapenet)
        report = asdict(rep)
    rows = [asdict(i) for i in table]
    text = json.dumps({"key": key, "instances": rows, "report": report}, sort_keys=True)
    atomic_write_bytes(path, text.encode())
    return table, report
