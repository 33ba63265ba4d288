"""Write the shipped reference model (``src/pipspose/pretrained/run``) from a trained run.

    python3 scripts/export_pretrained.py RUN [--categories bottle,laptop,mug] [--fields teacher]

Keeps the weights, the stage config and the step of each checkpoint, the run's
``run_config.json``, each field's ``estimator.json`` / ``calibration.json`` and each
category's ``field_choice.json`` (``scripts/choose_field.py``); refuses
a run whose checkpoints have not reached their preset's steps, and prints the size.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from pipspose.pretrained import export_run, pretrained_dir
from pipspose.training.checkpoint import load_checkpoint


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--categories", default="bottle,laptop,mug")
    ap.add_argument("--fields", default="teacher")
    ap.add_argument("--out", type=Path, default=pretrained_dir())
    ap.add_argument("--allow-unfinished", action="store_true")
    args = ap.parse_args(argv)
    cats, fields = args.categories.split(","), args.fields.split(",")
    cfg = json.loads((args.run / "run_config.json").read_text())
    for c in cats:
        for f in fields:
            ck = load_checkpoint(args.run / c / f / "checkpoint.pt")
            key = {"teacher": "teacher", "student": "student", "sampler": "sampler_train"}.get(f)
            want = int(cfg[key]["max_steps"]) if key else 0
            if ck.step < want and not args.allow_unfinished:
                sys.exit(f"{c}/{f} is at step {ck.step} of {want}: not finished")
    if args.out.exists():
        shutil.rmtree(args.out)
    written = export_run(args.run, args.out, cats, fields)
    size = sum(p.stat().st_size for p in args.out.rglob("*") if p.is_file())
    for p in written:
        print(p)
    print(f"{size / 1e6:.2f} MB in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
