"""Shared machinery of ``pipspose experiment NAME``: data, training variants that
share stages, evaluation, seed aggregation and the Markdown/CSV/PNG report.

Work folder (``--work``, reused between calls)::

    data/<fmt>_s<seed>/      the synthetic benchmark (``pipspose data synth``)
    runs/s<seed>/            the seed's base run: teacher, sampler, every student
                             variant that only changes the student's strategy,
                             uncertainty head or backbone (``field_<...>/`` folders)
    runs/s<seed>-<label>/    a variant that changes the teacher, the sampler or another
                             student setting (h, rho, omega, noise ...); finished stages
                             it shares with the base run are hard-linked in, not retrained

Every stage resumes (``run_training``), so a rerun of an experiment skips finished
training and evaluation results are cached next to each student checkpoint. The report
helpers (``write_tables``, ``mean_std``, ``difference_verdict`` ...) live in
:mod:`pipspose.experiments.report` and are re-exported here.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import re
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipspose.configs.field_presets import FieldConfig
from pipspose.configs.run_presets import RunConfig, run_preset
from pipspose.configs.synth_presets import PRESETS
from pipspose.data.synthetic.generate import generate_dataset
from pipspose.errors import DataFormatError, InputError
from pipspose.experiments.context import SYNTH_PRESET, ExperimentContext
from pipspose.experiments.eval_cache import cached_summary, student_eval_key
from pipspose.experiments.frame_counts import split_frames
from pipspose.experiments.report import (
    ExperimentResult,
    PaperTable,
    difference_verdict,
    machine_string,
    markdown_table,
    mean_std,
    new_figure,
    save_figure,
    seed_mean,
    write_tables,
)
from pipspose.models.sampler import SamplerConfig
from pipspose.pose.estimator import PoseEstimator
from pipspose.runs import evaluate as run_eval
from pipspose.runs import train as run_train
from pipspose.runs.eval_bounds import add_bounds
from pipspose.runs.run_folder import check_run_config
from pipspose.utils.atomic import atomic_write_json

__all__ = [
    "SYNTH_PRESET",
    "ExperimentContext",
    "ExperimentResult",
    "PaperTable",
    "VariantResult",
    "base_config",
    "difference_verdict",
    "default_work_dir",
    "ensure_data",
    "estimate",
    "evaluate",
    "link_shared_teacher",
    "link_tree",
    "machine_string",
    "markdown_table",
    "mean_std",
    "metric_row",
    "new_figure",
    "run_variants",
    "save_figure",
    "seed_mean",
    "split_summary",
    "stage_wall_s",
    "train_stats",
    "train_variant",
    "write_tables",
]

log = logging.getLogger(__name__)

#: RunConfig keys that only pick the student stage folder (``student_stage_name``), so
#: variants differing only in these share the seed's base run folder.
_STUDENT_SWITCHES = ("student_strategy", "student_uncertainty", "student_backbone", "student")
#: Keys the teacher stage (and so a copied teacher checkpoint) depends on.
_TEACHER_KEYS = (
    "data", "fmt", "categories", "train_split", "n_points", "field", "teacher_queries",
    "batch_size", "prior_std", "sym_steps", "seed", "teacher", "rgb",
)  # fmt: skip
#: Further keys the pseudo ground truth and the sampler depend on.
_SAMPLER_KEYS = ("sampler", "sampler_train", "sampler_batch", "sampler_warmup")


def skip_rows(
    ctx: ExperimentContext, variants: Sequence[tuple[str, Any]], keep: str | None = None
) -> tuple[tuple[str, Any], ...]:
    """``variants`` without the rows named in ``ctx.skip``; an unknown name, or one that
    would drop the last row (the full method, which every comparison needs), is an
    :class:`InputError` listing the rows."""
    labels = [lab for lab, _ in variants]
    full = keep if keep is not None else labels[-1]
    unknown = [s for s in ctx.skip if s not in labels]
    if unknown:
        raise InputError(f"--skip {unknown[0]!r}: no such row; rows: {labels}")
    if full in ctx.skip:
        raise InputError(f"--skip {full!r}: every comparison needs that row")
    return tuple(v for v in variants if v[0] not in ctx.skip)


def default_work_dir(preset: str) -> Path:
    """``~/.cache/pipspose/experiments/<preset>``."""
    return Path.home() / ".cache" / "pipspose" / "experiments" / preset


def ensure_data(ctx: ExperimentContext, fmt: str = "nocs", seed: int = 0) -> Path:
    """The synthetic benchmark of the context's preset in ``work/data/<fmt>_s<seed>``,
    generated (or finished) if needed; returns its root."""
    out = ctx.work_dir / "data" / f"{fmt}_s{seed}"
    preset = PRESETS[SYNTH_PRESET[ctx.preset]]
    if ctx.test_frames is not None:
        preset = preset.with_test_frames(ctx.test_frames)
    info = out / "synth_info.json"
    # Generate when missing, or when the folder's test splits are not the ones asked
    # (generate_dataset grows them in place, or refuses to shrink them with the reason).
    if not info.is_file() or split_frames(out) != preset.test_frames():
        # Rendering is per-frame parallel and the bytes do not depend on the worker count.
        workers = max(1, min(8, os.cpu_count() or 1))
        generate_dataset(
            out, preset, fmt=fmt, seed=seed, workers=workers, progress=ctx.progress,
        )  # fmt: skip
    return out


def _apply_overrides(cfg: RunConfig, overrides: dict[str, Any]) -> RunConfig:
    """RunConfig keys directly; ``h``/``rho``/``omega`` and ``sampler__<key>`` into the
    sampler config; ``field__<key>`` into the teacher's field config; ``rgb`` through
    :meth:`RunConfig.with_rgb` (the field's ``rgb_dim`` follows)."""
    run_keys = {f.name for f in dataclasses.fields(RunConfig)}
    s_keys = {f.name for f in dataclasses.fields(SamplerConfig)}
    f_keys = {f.name for f in dataclasses.fields(FieldConfig)}
    direct, s_ch, f_ch = {}, {}, {}
    for k, v in overrides.items():
        if k in ("h", "rho", "omega"):
            s_ch[k] = v
        elif k.startswith("sampler__") and k[9:] in s_keys:
            s_ch[k[9:]] = v
        elif k.startswith("field__") and k[7:] in f_keys:
            f_ch[k[7:]] = v
        elif k in run_keys:
            direct[k] = v
        else:
            raise InputError(
                f"unknown run override {k!r}; expected a RunConfig field, h, rho, omega, "
                "sampler__<SamplerConfig field> or field__<FieldConfig field>"
            )
    if s_ch:
        direct["sampler"] = direct.get("sampler", cfg.sampler).replace(**s_ch)
    if f_ch:
        direct["field"] = direct.get("field", cfg.field).replace(**f_ch)
    if "rgb" in direct:
        cfg = cfg.replace(field=direct.pop("field", cfg.field)).with_rgb(direct.pop("rgb"))
    return cfg.replace(**direct) if direct else cfg


def base_config(ctx: ExperimentContext, data: Path, seed: int, fmt: str = "nocs") -> RunConfig:
    """The preset's run config for ``data`` and ``seed`` (``--max-steps`` applied)."""
    cfg = run_preset(ctx.preset, data=str(Path(data).resolve()), seed=int(seed), fmt=fmt)
    if ctx.categories:
        cfg = cfg.replace(categories=tuple(ctx.categories))
    if ctx.max_steps is not None:
        cfg = cfg.with_max_steps(int(ctx.max_steps))
    return cfg


def _slug(label: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.=-]+", "_", label).strip("_")
    if not s:
        raise InputError(f"variant label {label!r} has no usable characters")
    return s


def link_tree(src: Path, dst: Path) -> None:
    """Hard-link (copy where links fail) a finished stage folder or file into another
    run (parent folders made); nothing when ``dst`` exists."""

    def link(a: str, b: str) -> None:
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    if dst.exists():
        return
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.is_dir():
        shutil.copytree(src, dst, copy_function=link)
    elif src.is_file():
        link(str(src), str(dst))


def _retire_if_stale(run_dir: Path, cfg: RunConfig) -> None:
    """Move a run folder made with another config (the code's presets changed since)
    aside to ``<name>.stale-<k>`` so training starts afresh; nothing is deleted. Step
    counts and student switches may differ (``run_training`` resumes across those)."""
    try:
        check_run_config(run_dir, cfg)
    except DataFormatError as err:
        k = 1
        while run_dir.with_name(f"{run_dir.name}.stale-{k}").exists():
            k += 1
        dst = run_dir.with_name(f"{run_dir.name}.stale-{k}")
        log.warning("%s; moving the old run to %s and training afresh", err, dst)
        run_dir.rename(dst)


def _same(a: RunConfig, b: RunConfig, keys: Sequence[str]) -> bool:
    da, db = a.to_dict(), b.to_dict()
    return all(da[k] == db[k] for k in keys)


#: Written into a teacher folder linked from another seed's run (``--teacher-seed``).
SHARED_TEACHER = "shared_from.json"


def _shared_from(teacher_dir: Path) -> int | None:
    """The seed whose teacher ``teacher_dir`` holds when it was linked in, else None."""
    path = teacher_dir / SHARED_TEACHER
    if not path.is_file():
        return None
    try:
        return int(json.loads(path.read_text())["seed"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise DataFormatError(path, f"unreadable shared-teacher record ({err})") from None


def link_shared_teacher(ctx: ExperimentContext, data: Path, seed: int, cfg: RunConfig) -> None:
    """Make ``runs/s<seed>`` use the teacher of ``ctx.teacher_seed`` (``--teacher-seed``).

    The source seed's teacher is trained first if needed, then hard-linked into each
    category of ``runs/s<seed>`` with a ``shared_from.json`` naming its seed. A run
    folder whose teacher is not the one this call asks for (its own, or another seed's)
    is an :class:`InputError`, so one page never mixes the two; nothing is moved.
    """
    want = None if ctx.teacher_seed in (None, seed) else ctx.teacher_seed  # None: its own
    base_dir = ctx.work_dir / "runs" / f"s{seed}"
    for cat in cfg.categories:
        t_dir = base_dir / cat / "teacher"
        if not t_dir.is_dir():
            continue
        have = _shared_from(t_dir)
        if have != want:
            own = "its own teacher" if have is None else f"seed {have}'s teacher"
            asked = "its own" if want is None else f"seed {want}'s (--teacher-seed)"
            raise InputError(
                f"{t_dir} holds {own}, this call asks for {asked}: rerun with the "
                f"--teacher-seed it was made with, or use another --work"
            )
    if want is None:
        return
    src = base_config(ctx, data, want, cfg.fmt).replace(categories=cfg.categories)
    src_dir = ctx.work_dir / "runs" / f"s{want}"
    _retire_if_stale(src_dir, src)
    run_train.run_training(src, "teacher", src_dir, ctx.device, ctx.progress)
    for cat in cfg.categories:
        t_dir = base_dir / cat / "teacher"
        if t_dir.is_dir():
            continue
        tmp = t_dir.with_name("teacher.linking")
        shutil.rmtree(tmp, ignore_errors=True)  # a link interrupted before
        link_tree(src_dir / cat / "teacher", tmp)
        atomic_write_json(tmp / SHARED_TEACHER, {"seed": want, "from": str(src_dir / cat)})
        tmp.rename(t_dir)


def train_variant(
    ctx: ExperimentContext, data: Path, seed: int, label: str, **run_overrides: Any
) -> tuple[Path, str, float]:
    """Train (or reuse) the variant ``label`` of the seed's base run.

    ``run_overrides`` are RunConfig fields (``student_strategy="dense"``), ``h``,
    ``rho``, ``omega``, ``sampler__<key>`` or ``field__<key>``. Variants changing only
    the student's strategy, uncertainty or backbone train into the base run folder
    ``runs/s<seed>`` (sharing its teacher and sampler); other variants get
    ``runs/s<seed>-<label>`` with the base run's finished teacher (and sampler, when
    the sampler settings are unchanged) linked in. With ``ctx.teacher_seed`` the base
    run's teacher is that seed's (:func:`link_shared_teacher`).

    Returns:
        ``(run_dir, student_stage_name, wall_s)``: ``wall_s`` is the recorded training
        time of the student stage (summed over resumed calls), not this call's time.
    """
    fmt = str(run_overrides.pop("fmt", "nocs"))
    base = base_config(ctx, data, seed, fmt)
    cfg = _apply_overrides(base, run_overrides)
    if ctx.max_steps is not None:
        cfg = cfg.with_max_steps(int(ctx.max_steps))
    base_dir = ctx.work_dir / "runs" / f"s{seed}"
    link_shared_teacher(ctx, data, seed, base)
    db, dc = base.to_dict(), cfg.to_dict()
    only_student = all(k in _STUDENT_SWITCHES for k in db if db[k] != dc[k])
    run_dir = base_dir if only_student else ctx.work_dir / "runs" / f"s{seed}-{_slug(label)}"
    if run_dir != base_dir:
        share_teacher = _same(base, cfg, _TEACHER_KEYS)
        share_sampler = share_teacher and _same(base, cfg, _SAMPLER_KEYS)
        if share_teacher:
            _retire_if_stale(base_dir, base)
            for what in ("teacher", "sampler") if share_sampler else ("teacher",):
                run_train.run_training(base, what, base_dir, ctx.device, ctx.progress)
            names = ["teacher"] + (["sampler", "pseudo_gt.pt"] if share_sampler else [])
            for cat in cfg.categories:
                (run_dir / cat).mkdir(parents=True, exist_ok=True)
                for n in names:
                    link_tree(base_dir / cat / n, run_dir / cat / n)
    log.info("experiment %s: training %s (seed %d) into %s", ctx.name, label, seed, run_dir)
    _retire_if_stale(run_dir, cfg)
    run_train.run_training(cfg, "all", run_dir, ctx.device, ctx.progress)
    ctx.runs.add(run_dir)
    name = run_train.student_stage_name(cfg)
    return run_dir, name, stage_wall_s(run_dir, name)


def stage_wall_s(run_dir: Path, stage: str) -> float:
    """Total recorded training seconds of ``stage`` (all categories, all calls) from
    ``RUN/train_summary.json``; 0 when it was never trained in this folder."""
    path = Path(run_dir) / "train_summary.json"
    if not path.is_file():
        return 0.0
    try:
        records = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise DataFormatError(path, f"unreadable train summary ({err})") from None
    return float(
        sum(r.get("wall_s", 0.0) for rec in records for r in rec["rows"] if r["stage"] == stage)
    )


def train_stats(run_dir: Path) -> dict[str, Any]:
    """Mechanics recorded in ``RUN/train_summary.json``, averaged over categories:
    ``query_positive_fraction`` and ``voxel_positive_fraction`` (pseudo ground truth),
    ``points_per_object[<strategy>]`` (the cached PIPS training queries),
    ``wall_s[<stage>]`` (summed over calls) and ``trained`` (the stages with a record
    of training, not only of being skipped: a call stopped before it wrote its summary
    leaves a stage trained but unrecorded)."""
    path = Path(run_dir) / "train_summary.json"
    out: dict[str, Any] = {"points_per_object": {}, "wall_s": {}, "trained": set()}
    if not path.is_file():
        return out
    try:
        records = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise DataFormatError(path, f"unreadable train summary ({err})") from None
    acc: dict[str, dict[str, list[float]]] = {}
    for rec in records:
        for r in rec["rows"]:
            st = r["stage"]
            out["wall_s"][st] = out["wall_s"].get(st, 0.0) + float(r.get("wall_s", 0.0))
            if "steps" in r and not r.get("skipped"):
                out["trained"].add(st)
            for k in ("query_positive_fraction", "voxel_positive_fraction"):
                if r.get(k) is not None:
                    acc.setdefault(k, {}).setdefault(r["category"], []).append(float(r[k]))
            if st.startswith("pips_cache_") and r.get("points_per_object") is not None:
                acc.setdefault(st[11:], {}).setdefault(r["category"], []).append(
                    float(r["points_per_object"])
                )
    for k, per_cat in acc.items():
        # The last record of each category is the one the finished stage used.
        v = float(np.mean([vals[-1] for vals in per_cat.values()]))
        if k.endswith("_fraction"):
            out[k] = v
        else:
            out["points_per_object"][k] = v
    return out


def _trained_categories(run: Path, student: str) -> list[str]:
    cats = sorted(p.parent.parent.name for p in run.glob(f"*/{student}/checkpoint.pt"))
    if not cats:
        raise DataFormatError(run, f"no trained student {student!r} (RUN/<category>/{student}/)")
    return cats


def _load_estimator(
    run: Path, category: str, student: str, device: str, overrides: dict[str, Any]
) -> Any:
    return PoseEstimator.from_run(
        run, category=category, device=device, student=student, **overrides
    )


def estimate(
    ctx: ExperimentContext,
    run: Path,
    data: Path,
    student_name: str,
    splits: Sequence[str] | None = None,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    bounds: bool = False,
) -> list[Any]:
    """Estimate every test object of ``splits`` (default: all test subsets) with the
    student ``student_name`` of ``run``; a list of ``eval_run.ObjectResult``.
    ``overrides`` are :class:`~pipspose.pose.estimator.EstimatorConfig` fields
    (``query_noise``, ``query_dropout``, ``ransac_iters`` ...); ``bounds``: also each
    object's oracle pose and ``coord_rms`` (:mod:`pipspose.runs.eval_bounds`)."""
    run, data = Path(run), Path(data)
    ests = {c: _load_estimator(run, c, student_name, ctx.device, dict(overrides or {})) for c in
            _trained_categories(run, student_name)}  # fmt: skip
    n = next(iter(ests.values())).config.n_points
    results, _ = run_eval.estimate_samples(
        ests,
        run_eval.synth_samples(data, run_eval.default_splits(data, splits), n, seed),
        8,
        ctx.device,
        bounds=bounds,
    )
    return results


def evaluate(
    ctx: ExperimentContext,
    run: Path,
    data: Path,
    student_name: str,
    splits: Sequence[str] | None = None,
    overrides: dict[str, Any] | None = None,
    bounds: bool = False,
) -> dict[str, Any]:
    """``{"all": summary, "per_split": {split: summary}, "per_category": {category:
    summary}}`` (``eval_run.summarize_results`` keys: rot_err_mean_deg, acc_5deg5cm,
    num_pips_s, ...) of :func:`estimate`. ``bounds``: every summary also gets
    ``coord_rms`` and ``broken``, and ``all`` the ``bounds`` rows (oracle and centroid,
    each with ``per_split`` and ``per_category``; :func:`~pipspose.runs.eval_bounds.add_bounds`).
    Cached in ``RUN/eval/exp_<student>[_<hash of overrides>][_bounds].json`` under
    :func:`~pipspose.experiments.eval_cache.student_eval_key` (data, splits, overrides,
    checkpoint mtimes, estimation code)."""
    run, data = Path(run), Path(data)
    cats = _trained_categories(run, student_name)
    ovr = dict(sorted((overrides or {}).items()))
    # layout 2: the summary has per_category (caches written before it are misses)
    extra: dict[str, Any] = {"layout": 2, **({"bounds": True} if bounds else {})}
    key = student_eval_key(run, data, student_name, cats,
                           splits=sorted(splits) if splits else None, overrides=ovr,
                           **extra)  # fmt: skip
    tag = ""
    if overrides:
        import hashlib

        tag = "_" + hashlib.sha1(json.dumps(key["overrides"]).encode()).hexdigest()[:10]
    cache = run / "eval" / f"exp_{student_name}{tag}{'_bounds' if bounds else ''}.json"
    hit = cached_summary(cache, key)
    if hit is not None:
        return hit
    results = estimate(ctx, run, data, student_name, splits, overrides=overrides, bounds=bounds)
    names = sorted({r.split for r in results})
    out = {
        "all": run_eval.summarize_results(results),
        "per_split": {
            sp: run_eval.summarize_results([r for r in results if r.split == sp]) for sp in names
        },
        "per_category": {
            c: run_eval.summarize_results(
                [r for r in results if run_eval.estimator_key(r.sample) == c]
            )
            for c in sorted({run_eval.estimator_key(r.sample) for r in results})
        },
    }
    if bounds:
        payload = {**out["all"], "per_split": out["per_split"], "per_category": out["per_category"]}
        add_bounds(payload, results, names, list(out["per_category"]))
        out["all"] = {k: v for k, v in payload.items() if k not in ("per_split", "per_category")}
    out = json.loads(json.dumps(out, default=float, allow_nan=True))
    atomic_write_json(cache, {"key": key, "summary": out})
    return out


@dataclass
class VariantResult:
    """One trained and evaluated variant of one seed."""

    label: str
    seed: int
    run_dir: Path
    student: str
    train_wall_s: float
    """Recorded training seconds of the student stage."""
    summary: dict[str, Any]
    """:func:`evaluate` output: ``{"all": ..., "per_split": {...}}``."""


def run_variants(
    ctx: ExperimentContext,
    data: Path,
    variants: Sequence[tuple[str, dict[str, Any]]],
    splits: Sequence[str] | None = None,
    bounds: bool = False,
) -> dict[str, list[VariantResult]]:
    """Train and evaluate every ``(label, run_overrides)`` for every seed of ``ctx``;
    ``{label: [VariantResult per seed]}`` in the variants' order (``bounds``: as in
    :func:`evaluate`)."""
    out: dict[str, list[VariantResult]] = {label: [] for label, _ in variants}
    for seed in ctx.seeds:
        for label, ov in variants:
            run_dir, name, wall = train_variant(ctx, data, seed, label, **dict(ov))
            summ = evaluate(ctx, run_dir, data, name, splits, bounds=bounds)
            out[label].append(VariantResult(label, seed, run_dir, name, wall, summ))
    return out


def split_summary(v: VariantResult, split: str = "all") -> dict[str, Any]:
    """The summary of one split (``"all"``: every test object)."""
    return v.summary["all"] if split == "all" else v.summary["per_split"][split]


def metric_row(
    results: Sequence[VariantResult], keys: Sequence[str], which: str = "all", **labels: Any
) -> dict[str, Any]:
    """One table row: ``labels`` plus, per key, the list of per-seed values of the split
    ``which`` (``"all"``: every test object; NaN where a seed lacks the split)."""
    row: dict[str, Any] = dict(labels)
    for k in keys:
        vals = []
        for v in results:
            s = v.summary["all"] if which == "all" else v.summary["per_split"].get(which, {})
            x = s.get(k)
            vals.append(float(x) if isinstance(x, int | float) else float("nan"))
        row[k] = vals
    return row
