"""The shipped reference model: a trained ``cpu``-preset run (weights only) inside the
package, so a fresh clone estimates poses without training.

``--run pretrained`` (every command that takes ``--run``) and
``PoseEstimator.from_run("pretrained", ...)`` name it; :func:`resolve_run` turns the
name into the folder. What it was trained on and what it is good for: ``README.md`` in
this folder (and the project README). :func:`export_run` writes such a folder from a
trained run, keeping only the weights, the stage config and the step of each checkpoint
(no optimiser moments, no RNG state).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from pipspose.errors import DataFormatError, InputError

__all__ = [
    "FIELD_CHOICE",
    "PRETRAINED",
    "default_field",
    "field_choice",
    "export_run",
    "pretrained_dir",
    "resolve_run",
    "run_arg",
]

#: The name that stands for the shipped run wherever a run folder is expected.
PRETRAINED = "pretrained"


def pretrained_dir() -> Path:
    """The folder of the shipped run (``pipspose/pretrained/run``)."""
    return Path(__file__).resolve().parent / "run"


def resolve_run(run: str | Path) -> Path:
    """``run`` as a folder: ``"pretrained"`` is the shipped run, anything else a path.

    >>> resolve_run("runs/x").as_posix()
    'runs/x'
    >>> resolve_run("pretrained").name
    'run'
    """
    if str(run) == PRETRAINED:
        folder = pretrained_dir()
        if not (folder / "run_config.json").is_file():
            raise DataFormatError(
                folder, "the shipped pretrained run is missing from this installation"
            )
        return folder
    return Path(run)


def export_run(
    run: str | Path, out: str | Path, categories: list[str], fields: list[str]
) -> list[Path]:
    """Copy ``RUN/<category>/<field>/checkpoint.pt`` for every category and field into
    ``out`` as weights-only checkpoints, with the run's ``run_config.json``.

    Args:
        run: a trained run folder.
        out: the folder to write (created; existing files are replaced).
        categories: category folder names, e.g. ``["bottle", "laptop", "mug"]``.
        fields: field / sampler folder names, e.g. ``["teacher"]``.
    Returns:
        The written checkpoint paths.
    """
    from pipspose.training.checkpoint import load_checkpoint, save_checkpoint

    run, out = Path(run), Path(out)
    if not (run / "run_config.json").is_file():
        raise DataFormatError(run, "not a run folder (no run_config.json)")
    if not categories or not fields:
        raise InputError("export_run needs at least one category and one field")
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / "run_config.json", out / "run_config.json")
    written = []
    for cat in categories:
        for name in fields:
            src = run / cat / name / "checkpoint.pt"
            ck = load_checkpoint(src)  # names the file when it is missing or corrupt
            dst = out / cat / name / "checkpoint.pt"
            dst.parent.mkdir(parents=True, exist_ok=True)
            save_checkpoint(
                dst,
                model={k: v.detach().clone() for k, v in ck.model.items()},
                step=ck.step,
                config=ck.config,
                extra={"losses": dict(ck.extra.get("losses", {})), "exported_from": str(src)},
            )
            for side in ("calibration.json", "estimator.json"):
                if (src.parent / side).is_file():
                    shutil.copyfile(src.parent / side, dst.parent / side)
            written.append(dst)
        if (run / cat / FIELD_CHOICE).is_file():
            shutil.copyfile(run / cat / FIELD_CHOICE, out / cat / FIELD_CHOICE)
    return written


#: Per category, which field a command uses when none is named, and why
#: (``scripts/choose_field.py``): ``{"field": "student" | "teacher", "reason": str, ...}``.
FIELD_CHOICE = "field_choice.json"


def field_choice(run: str | Path, category: str) -> dict | None:
    """``RUN/<category>/field_choice.json`` (:data:`FIELD_CHOICE`), checked: its
    ``field`` names a trained field folder of the category. None when there is none."""
    import json

    path = Path(run) / category / FIELD_CHOICE
    if not path.is_file():
        return None
    try:
        choice = json.loads(path.read_text())
        field = choice["field"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise DataFormatError(
            path, f"unreadable field choice ({err}); expected {{'field': ...}}"
        ) from None
    if not isinstance(field, str) or not (path.parent / field / "checkpoint.pt").is_file():
        raise DataFormatError(
            path, f"field {field!r} is not a trained field of {path.parent} (no checkpoint.pt)"
        )
    return dict(choice)


def default_field(run: str | Path, category: str | None = None) -> str:
    """The field folder a command uses when none is named: the category's
    ``field_choice.json`` when it has one (the shipped run: the PIPS-S student where it
    is at least as accurate as the teacher on validation data, else the teacher);
    otherwise ``student`` when any category of ``run`` has one, else ``teacher`` (a run
    trained with ``pipspose train teacher`` only)."""
    run = Path(run)
    if category is not None:
        choice = field_choice(run, category)
        if choice is not None:
            return str(choice["field"])
    if any(run.glob("*/student/checkpoint.pt")) or not any(run.glob("*/teacher/checkpoint.pt")):
        return "student"
    return "teacher"


def run_arg(value: str) -> Path:
    """``argparse`` type of every ``--run``: a folder, or ``pretrained``."""
    import argparse

    try:
        return resolve_run(value)
    except DataFormatError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
