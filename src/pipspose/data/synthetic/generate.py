"""Generate the synthetic benchmark on disk: deterministic, parallel, resumable runs.

Every frame's randomness comes from a generator seeded by ``(seed, split, index)``, so a
frame's bytes do not depend on the worker count, the order the frames were done in, or
on an earlier interrupted run. A frame is *done* when its marker
``_synth/frames/<split>/<index:06d>.json`` exists and every file it lists has the
recorded size; the marker is written last, so a rerun skips done frames and rewrites
partial ones. Dataset-level files (BOP scene JSONs, ``models_info.json``,
``synth_stats.json``, the figure and, last, ``synth_info.json``) are rebuilt from the
markers at the end, atomically.

The pieces live beside this module and are re-exported here: :mod:`.presets` (sizes,
splits, pools), :mod:`.instances` (shape instances, procedural or ShapeNet),
:mod:`.shapenet_pools` (ShapeNet-C from real meshes), :mod:`.writers` (NOCS / BOP files).
"""

from __future__ import annotations

import json
import multiprocessing
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from pipspose.data.synthetic import scenes, shapes
from pipspose.data.synthetic.instances import (
    Instance,
    cached_instance_table,
    frame_generator,
    instance_mesh,
    instance_table,
    use_mesh_cache,
)
from pipspose.data.synthetic.presets import (
    FORMATS,
    POOL_OF,
    PRESETS,
    SPLITS,
    SynthPreset,
    _frames,
)
from pipspose.data.synthetic.shapenet_pools import ShapeNetSource, resolve_synsets
from pipspose.data.synthetic.writers import (
    BOP_DEPTH_SCALE,
    BOP_FRAMES_PER_SCENE,
    finalise_bop,
    write_bop_frame,
    write_models,
    write_nocs_frame_of,
)
from pipspose.errors import DegenerateInputError, InputError
from pipspose.utils.atomic import atomic_write_bytes

__all__ = [
    "BOP_DEPTH_SCALE",
    "BOP_FRAMES_PER_SCENE",
    "FORMATS",
    "POOL_OF",
    "PRESETS",
    "SPLITS",
    "GenerateResult",
    "Instance",
    "ShapeNetSource",
    "SynthPreset",
    "_frames",
    "frame_generator",
    "generate_dataset",
    "generate_frame",
    "instance_mesh",
    "instance_table",
    "read_marker",
]

_ATTEMPTS = 5


# ----------------------------------------------------------------------------- one frame
@dataclass(frozen=True)
class _Context:
    out: Path
    fmt: str
    preset: SynthPreset
    seed: int
    table: tuple[Instance, ...]


_CTX: _Context | None = None


def _init_worker(ctx: _Context) -> None:
    global _CTX
    _CTX = ctx
    torch.set_num_threads(1)
    use_mesh_cache(ctx.out / "_synth" / "meshes")


def _marker(out: Path, split: str, index: int) -> Path:
    return out / "_synth" / "frames" / split / f"{index:06d}.json"


def read_marker(out: Path, split: str, index: int) -> dict[str, Any] | None:
    """The frame's record if the frame is complete on disk, else ``None``."""
    path = _marker(out, split, index)
    try:
        record = json.loads(path.read_text())
        complete = all((out / rel).stat().st_size == size for rel, size in record["files"].items())
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return record if complete else None


def _draw_scene(ctx: _Context, split: str, index: int) -> tuple[list[Instance], scenes.Scene, int]:
    spec, p = scenes.SUBSETS[split], ctx.preset
    pool = [i for i in ctx.table if i.pool == POOL_OF[split]]
    for attempt in range(_ATTEMPTS):
        g = frame_generator(ctx.seed, "frame", split, index, attempt)
        if p.scale == "shapenet_c":
            cands = [i for i in pool if i.category == p.categories[index % len(p.categories)]]
            picks = [cands[int(torch.randint(len(cands), (), generator=g))]]
        else:
            n = int(
                torch.randint(p.objects_per_frame[0], p.objects_per_frame[1] + 1, (), generator=g)
            )
            picks = [pool[int(k)] for k in torch.randperm(len(pool), generator=g)[:n]]
        items = [(i.category, i.model_name, instance_mesh(i), i.size_m) for i in picks]
        try:
            objects = scenes.place_objects(items, p.scale, g)
            camera = scenes.sample_camera(spec, p.scale, objects, g)
            colours = np.array([i.colour for i in picks])
            return (
                picks,
                scenes.render_scene_frame(objects, camera, spec, p.width, p.height, colours, g),
                attempt,
            )
        except DegenerateInputError:
            continue  # a fresh, seeded draw: the result still depends on (seed, split, index)
    raise DegenerateInputError(f"{split} frame {index}: no valid scene in {_ATTEMPTS} draws")


def generate_frame(ctx: _Context, split: str, index: int) -> dict[str, Any]:
    """Render and write one frame unless it is already complete; returns its record."""
    done = read_marker(ctx.out, split, index)
    if done is not None:
        return done
    picks, sc, attempt = _draw_scene(ctx, split, index)
    bop = None
    if ctx.fmt == "nocs":
        paths = write_nocs_frame_of(ctx.out, split, index, picks, sc)
    else:
        paths, bop = write_bop_frame(ctx.out, split, index, picks, sc)
    valid = sc.clean_depth_m > 0
    record = {
        "split": split,
        "index": index,
        "attempt": attempt,
        "bop": bop,
        "files": {p.relative_to(ctx.out).as_posix(): p.stat().st_size for p in paths},
        "camera": asdict(sc.camera),
        "noise_sigma_mm": sc.noise_sigma_mm,
        "noise_measured_mm": float(
            1000 * np.std((sc.depth_m - sc.clean_depth_m)[valid & (sc.depth_m > 0)])
        )
        if valid.any()
        else 0.0,
        "objects": [
            {
                "obj_id": i.obj_id,
                "category": i.category,
                "model_name": i.model_name,
                "occlusion": float(sc.occlusion[k]),
                "chamfer_mm": i.chamfer_mm,
                "handle_fraction": float(sc.handle_fraction[k]),
                "px_count_all": int(sc.amodal[k].sum()),
            }
            for k, i in enumerate(picks)
        ],
    }
    atomic_write_bytes(_marker(ctx.out, split, index), json.dumps(record, sort_keys=True).encode())
    return record


def _job(key: tuple[str, int]) -> dict[str, Any]:
    if _CTX is None:
        raise InputError("worker used before _init_worker")
    return generate_frame(_CTX, *key)


@dataclass(frozen=True)
class GenerateResult:
    """What :func:`generate` did."""

    out: Path
    frames: int
    """Frames in the dataset."""
    rendered: int
    """Frames rendered by this run (the others were already complete)."""
    stats: dict[str, Any]


def _resolve_preset(
    preset: SynthPreset | str, source: ShapeNetSource | None
) -> tuple[SynthPreset, ShapeNetSource | None]:
    if isinstance(preset, str):
        if preset not in PRESETS:
            raise InputError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
        preset = PRESETS[preset]
    unknown = sorted(set(preset.categories) - set(shapes.CATEGORIES))
    if unknown or {s for s, _ in preset.frames} - set(SPLITS):
        raise InputError(f"preset {preset.name!r}: unknown categories {unknown} or splits")
    if source is not None:
        # The categories are those of the ShapeNet synsets used (ids kept in the source).
        synsets = resolve_synsets(source, preset.categories)
        cats = tuple(next(c for c, s in shapes.SYNSETS.items() if s == syn) for syn in synsets)
        preset, source = replace(preset, categories=cats), replace(source, synsets=tuple(synsets))
    return preset, source


def _check_existing(
    out: Path, preset: SynthPreset, seed: int, fmt: str, source: ShapeNetSource | None
) -> None:
    """Refuse a folder that holds (part of) another dataset."""
    info_path = info_path_of(out)
    if not info_path.exists():
        return
    old = json.loads(info_path.read_text())
    want = json.loads(json.dumps(asdict(preset)))
    src = source.key() if source is not None else None
    old_src = (old.get("shapenet") or {}).get("source")

    def but_test_frames(p: Any) -> Any:  # the test frame counts may grow (test_frames)
        if not isinstance(p, dict) or not isinstance(p.get("frames"), list):
            return p
        return {**p, "frames": [f for f in p["frames"] if f and f[0] == "train"]}

    old_key = (but_test_frames(old.get("preset")), old.get("seed"), old.get("format"), old_src)
    if old_key != (but_test_frames(want), seed, fmt, src):
        raise InputError(
            f"{out} already holds a dataset with another preset/seed/format/ShapeNet source "
            f"({old.get('preset', {}).get('name')}, seed {old.get('seed')}, "
            f"{old.get('format')}, {old_src}); choose an empty --out"
        )
    have = {s: n for s, n in old.get("splits", {}).items() if s != "train"}
    asked = preset.test_frames()
    if any(n < have.get(s, 0) for s, n in asked.items()):
        raise InputError(
            f"{out} holds {max(have.values())} frames in each test split, more than the "
            f"{min(asked.values())} asked: pass test frames {max(have.values())} "
            f"(--test-frames) or choose an empty --out (a test set only grows in place)"
        )


def _render(ctx: _Context, todo: list[tuple[str, int]], workers: int, bar: tqdm) -> None:
    if workers == 1 or len(todo) < 2:
        threads = torch.get_num_threads()
        _init_worker(ctx)
        try:
            for k in todo:
                _job(k)
                bar.update()
        finally:  # in-process: give the caller its thread count back
            torch.set_num_threads(threads)
        return
    mp = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
    with mp.Pool(min(workers, len(todo)), _init_worker, (ctx,)) as pool:
        for _ in pool.imap_unordered(_job, todo, chunksize=2):
            bar.update()


def generate_dataset(
    out: Path | str,
    preset: SynthPreset | str = "tiny",
    fmt: str = "nocs",
    seed: int = 0,
    workers: int = 1,
    progress: bool = True,
    figure: bool = True,
    frame_filter: Callable[[str, int], bool] | None = None,
    shapenet: Path | str | None = None,
    synsets: Sequence[str] | None = None,
    test_frames: int | None = None,
) -> GenerateResult:
    """Generate (or finish) the synthetic benchmark in ``out``.

    Args:
        preset: a :class:`SynthPreset` or the name of one in :data:`PRESETS`.
        fmt: ``"nocs"`` or ``"bop"``.
        seed: the dataset seed; the same seed gives byte-identical files.
        workers: processes rendering frames (1 = in this process).
        frame_filter: render only frames with ``frame_filter(split, index)`` true and
            stop before the dataset-level files (tests use it to simulate a killed run).
        shapenet: a ``ShapeNetCore.v2`` folder: render its real models instead of the
            procedural shapes (ShapeNet-C from real meshes, :mod:`.shapenet_pools`);
            the preset's instance counts, sizes and frame counts are kept.
        synsets: with ``shapenet``, the synset ids or category names to use (default:
            the preset's categories found in the folder); they become the categories.
        test_frames: frames in every test split instead of the preset's. The training
            split and the first test frames do not change, so an existing folder grows
            in place (a larger test set for runs trained on it); it never shrinks.
    """
    if fmt not in FORMATS:
        raise InputError(f"format must be one of {FORMATS}, got {fmt!r}")
    if not isinstance(workers, int) or workers < 1:
        raise InputError(f"workers must be a positive int, got {workers!r}")
    if synsets and shapenet is None:
        raise InputError("synsets choose ShapeNet models: give the ShapeNetCore folder too")
    source = None if shapenet is None else ShapeNetSource(str(shapenet), tuple(synsets or ()))
    preset, source = _resolve_preset(preset, source)
    if test_frames is not None:
        preset = preset.with_test_frames(test_frames)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_existing(out, preset, seed, fmt, source)
    # A killed run can leave the writers' hidden temporaries (".<name>.*.tmp") behind;
    # nobody else writes here, so they are debris.
    for debris in out.rglob(".*.tmp"):
        debris.unlink()
    use_mesh_cache(out / "_synth" / "meshes")  # ShapeNet meshes parsed once, then copied
    table, report = cached_instance_table(out, preset, seed, source)
    ctx = _Context(out, fmt, preset, seed, tuple(table))
    write_models(out, fmt, ctx.table)
    keys = [(s, i) for s, n in preset.frames for i in range(n)]
    if frame_filter is not None:
        keys = [k for k in keys if frame_filter(*k)]
    todo = [k for k in keys if read_marker(out, *k) is None]
    bar = tqdm(
        total=len(keys),
        initial=len(keys) - len(todo),
        desc="synth frames",
        unit="frame",
        disable=not progress,
    )
    _render(ctx, todo, workers, bar)
    bar.close()
    if frame_filter is not None:
        return GenerateResult(out, len(keys), len(todo), {})
    records = []
    for k in keys:
        r = read_marker(out, *k)
        if r is None:
            raise DegenerateInputError(f"frame {k} is incomplete after generation")
        records.append(r)
    if fmt == "bop":
        finalise_bop(out, ctx.table, records)
    from pipspose.data.synthetic.stats_plot import plot_dataset_figure, subset_statistics

    stats = subset_statistics(records)
    atomic_write_bytes(
        out / "synth_stats.json", json.dumps(stats, indent=1, sort_keys=True).encode()
    )
    if figure:
        plot_dataset_figure(stats, out / "dataset_figure.png")
    info = {
        "preset": asdict(preset),
        "seed": seed,
        "format": fmt,
        "splits": {s: n for s, n in preset.frames},
        "classes": {
            c: {
                "cls_id": shapes.CLASS_IDS[c],
                "synset": shapes.SYNSETS[c],
                "symmetric_about_y": c in shapes.SYMMETRIC_ABOUT_Y,
            }
            for c in preset.categories
        },
        "pools": POOL_OF,
        "instances": [asdict(i) for i in ctx.table],
        "shapenet": None if source is None else {"source": source.key(), **(report or {})},
    }
    atomic_write_bytes(info_path_of(out), json.dumps(info, indent=1, sort_keys=True).encode())
    return GenerateResult(out, len(keys), len(todo), stats)


def info_path_of(out: Path) -> Path:
    """``<out>/synth_info.json``, written last: a dataset is complete when it exists."""
    return out / "synth_info.json"
