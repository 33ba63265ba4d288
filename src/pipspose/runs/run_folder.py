"""A run folder's ``run_config.json`` against the config of a new call: what may
differ between calls on one folder, and the refusal that names every other difference.
"""

from __future__ import annotations

import json
from pathlib import Path

from pipspose.configs.run_presets import LEGACY_DEFAULTS, RunConfig
from pipspose.errors import DataFormatError, InputError

__all__ = ["LOOSE_KEYS", "check_run_config", "find_categories", "resolve_category"]

#: RunConfig fields that may change between calls on one run folder: the trainer
#: settings (steps, logging; checked per stage by the trainer), the student's switches
#: (each variant trains into its own folder) and the categories (one folder each).
LOOSE_KEYS = frozenset(
    {
        "teacher",
        "sampler_train",
        "val_data",
        "student",
        "student_strategy",
        "student_uncertainty",
        "student_backbone",
        "sampler_warmup",
        "categories",
    }
)


def check_run_config(out: Path, cfg: RunConfig) -> None:
    """Refuse a run folder made with another config, naming every differing setting
    (dotted keys, e.g. ``sampler.h``); nothing in the folder is changed."""
    from pipspose.training.checkpoint import config_diff, one_line

    path = out / "run_config.json"
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text())
        if not isinstance(old, dict):
            raise ValueError(f"a JSON {type(old).__name__}, not an object")
    except (OSError, ValueError) as err:
        raise DataFormatError(
            path,
            f"unreadable run config ({one_line(err, 100)}); use a new --out folder, or delete "
            "this file to adopt this command's config (each stage checkpoint still checks "
            "its own)",
        ) from None
    new = cfg.to_dict()
    old = {**LEGACY_DEFAULTS, **old}
    old = {k: v for k, v in old.items() if k not in LOOSE_KEYS}
    new = {k: v for k, v in new.items() if k not in LOOSE_KEYS}
    # the preset first, then top-level settings, then nested ones
    diffs = sorted(config_diff(old, new), key=lambda d: (d[0] != "preset", "." in d[0], d[0]))
    if diffs:
        shown = "; ".join(one_line(f"{k}: {a!r} -> {b!r}", 80) for k, a, b in diffs[:4])
        if len(diffs) > 4:
            shown += f"; and {len(diffs) - 4} more: " + ", ".join(k for k, _, _ in diffs[4:12])
            shown += ", ..." if len(diffs) > 12 else ""
        raise DataFormatError(
            path,
            f"this run folder was made with another config ({len(diffs)} settings differ: "
            f"{shown}); use a new --out folder, or rerun with the settings it was made with "
            f"(--preset {old.get('preset')})",
        )


def find_categories(run: Path, student: str = "student") -> list[str]:
    """Category folders of a run that hold a trained ``student`` field, sorted."""
    if not run.is_dir():
        raise DataFormatError(run, "run folder not found (make it with `pipspose train all`)")
    cats = sorted(p.parent.parent.name for p in run.glob(f"*/{student}/checkpoint.pt"))
    if not cats:
        raise DataFormatError(
            run,
            f"no trained category (RUN/<category>/{student}/checkpoint.pt); run `pipspose "
            "train` (baselines: `pipspose train student --strategy ...`)",
        )
    return cats


def resolve_category(run: Path, category: str | None, student: str) -> str:
    """The category to estimate in ``run`` (``--category``, or the run's only trained
    one), checked: trained with the field ``student`` and category level (not a BOP
    ``obj_<id>``)."""
    trained = find_categories(run, student)
    if category is None:
        if len(trained) != 1:
            raise InputError(f"--category is needed: {run} has {len(trained)} trained: {trained}")
        category = trained[0]
    if category not in trained:
        raise InputError(
            f"--category {category!r} is not trained in {run} (trained: {', '.join(trained)}); "
            "pass one of them or train it with `pipspose train all --category ...`"
        )
    if category.startswith("obj_") and category[4:].isdigit():
        raise InputError(
            f"--category {category} is an instance-level (BOP) object of {run}; predict "
            "handles category-level runs (instance level needs the CAD model's size: use "
            "`pipspose eval bop --run RUN --data DIR`)"
        )
    return category
