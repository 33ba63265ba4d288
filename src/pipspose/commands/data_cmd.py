"""``pipspose data synth|stats``: build the synthetic benchmark, summarise a dataset."""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

from pipspose.configs.synth_presets import FORMATS, PRESETS

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``pipspose data`` and its sub-commands."""
    p = sub.add_parser("data", help="generate or inspect datasets")
    dsub = p.add_subparsers(dest="data_kind", metavar="KIND", required=True)
    s = dsub.add_parser(
        "synth",
        help="generate the built-in synthetic benchmark (ShapeNet-C-style splits)",
        description="Render procedural category meshes (or, with --shapenet, real "
        "ShapeNetCore.v2 models) into train, test_holdout_pose, test_novel_shape, "
        "test_occlusion and test_noise. Deterministic for a seed, parallel, and "
        "resumable: rerunning an interrupted command finishes it.",
    )
    s.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="tiny",
        help="dataset size (tiny: 3 categories, 160x120, ~2 s of rendering)",
    )
    s.add_argument(
        "--format",
        dest="fmt",
        choices=FORMATS,
        default="nocs",
        help="file layout: NOCS (CAMERA-style) or BOP",
    )
    s.add_argument("--out", type=Path, required=True, help="output folder")
    s.add_argument("--workers", type=int, default=1, help="rendering processes")
    s.add_argument("--seed", type=int, default=0, help="dataset seed")
    s.add_argument(
        "--shapenet",
        type=Path,
        default=None,
        metavar="DIR",
        help="ShapeNetCore.v2 folder: build ShapeNet-C from its real models (novel shape = "
        "held-out models farthest from the category's Chamfer-medoid mean shape)",
    )
    s.add_argument(
        "--synsets",
        nargs="+",
        default=None,
        metavar="S",
        help="with --shapenet: synset ids or category names to use (default: the preset's "
        "categories present in DIR)",
    )
    s.add_argument(
        "--test-frames",
        type=int,
        default=None,
        help="frames in every test split instead of the preset's; train stays the same, "
        "so an existing --out grows in place (a larger test set for trained runs)",
    )
    s.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    s.set_defaults(func=_synth)
    st = dsub.add_parser("stats", help="statistics of a NOCS or BOP dataset folder")
    st.add_argument("path", type=Path, help="dataset root")
    st.add_argument(
        "--format",
        dest="fmt",
        choices=("nocs", "bop"),
        default=None,
        help="dataset layout (detected when omitted)",
    )
    st.add_argument("--json-out", type=Path, default=None, help="also write the stats here")
    st.set_defaults(func=_stats)


def _synth(args: argparse.Namespace) -> int:
    from pipspose.data.synthetic.generate import generate_dataset
    from pipspose.errors import InputError

    if args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    if args.synsets and args.shapenet is None:
        raise InputError("--synsets chooses ShapeNet models: give --shapenet DIR too")
    t0 = time.perf_counter()
    res = generate_dataset(
        args.out,
        args.preset,
        args.fmt,
        seed=args.seed,
        workers=args.workers,
        progress=not args.no_progress,
        shapenet=args.shapenet,
        synsets=args.synsets,
        test_frames=args.test_frames,
    )
    dt = time.perf_counter() - t0
    log.info("%d frames in %s (%d rendered now) in %.1f s", res.frames, res.out, res.rendered, dt)
    for split, d in res.stats.items():
        s = d["summary"]
        log.info(
            "%-18s %5d frames  occlusion %.0f%%  noise %.1f mm  Chamfer %.1f mm",
            split,
            d["frames"],
            100 * s["occlusion"]["mean"],
            s["noise_sigma_mm"]["mean"],
            s["chamfer_mm"]["mean"],
        )
    return 0


def _stats(args: argparse.Namespace) -> int:
    from pipspose.data.stats import dataset_stats  # the loaders' summary of any dataset

    stats = dataset_stats(args.path, args.fmt, cli=True)
    text = json.dumps(stats, indent=1, sort_keys=True, default=str)
    print(text)
    if args.json_out is not None:
        from pipspose.utils.atomic import atomic_write_text

        atomic_write_text(args.json_out, text + "\n")
    return 0
