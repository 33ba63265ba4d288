"""Learning curves of field stages from their ``log.csv``: validation ``coord_rms`` and
quick ``5deg5cm`` per split against process CPU time (the trainer's ``cpu_s``).

    python3 scripts/plot_curves.py --out docs/results/cpu_curves.png \
        --title "cpu teachers" mug=RUN/mug/teacher bottle=RUN/bottle/teacher ...

Each ``LABEL=FOLDER`` is one stage folder (its ``log.csv``); one line per label and
split. Also prints a markdown table of the last validation row of each.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path


def read_log(folder: Path) -> tuple[dict[str, list[tuple[float, float]]], dict[int, float]]:
    """``{val name: [(cpu_s, value)]}`` and ``{step: cpu_s}``."""
    rows = list(csv.DictReader((folder / "log.csv").open()))
    cpu: dict[int, float] = {}
    vals: dict[int, dict[str, float]] = defaultdict(dict)
    for r in rows:
        step, name, value = int(r["step"]), r["name"], float(r["value"])
        if name == "cpu_s":
            cpu[step] = value  # the last cpu_s of a step is the one after validation
        elif name.startswith("val/"):
            vals[step][name[4:]] = value
    out: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for step in sorted(vals):
        for k, v in vals[step].items():
            out[k].append((cpu.get(step, float("nan")), v))
    return out, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", help="LABEL=STAGE_FOLDER")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--title", default="")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    table = ["| run | split | CPU min | coord_rms | quick 5deg5cm |", "|---|---|---|---|---|"]
    styles = ("-", "--", ":", "-.", (0, (5, 1)), (0, (1, 3)))
    colours = {}
    for i, spec in enumerate(args.runs):
        label, folder = spec.split("=", 1)
        curves, _ = read_log(Path(folder))
        for key, pts in sorted(curves.items()):
            if "/" not in key:
                continue
            split, metric = key.rsplit("/", 1)
            ax = {"coord_rms": axes[0], "5deg5cm": axes[1]}.get(metric)
            if ax is None:
                continue
            xs = [p[0] / 60 for p in pts]
            c = colours.setdefault(split, f"C{len(colours)}")
            ax.plot(xs, [p[1] for p in pts], marker=".", color=c, ls=styles[i % len(styles)],
                    label=f"{label} {split[5:]}")  # fmt: skip
        for key, pts in sorted(curves.items()):
            if key.endswith("/coord_rms"):
                split = key.rsplit("/", 1)[0]
                acc = curves.get(f"{split}/5deg5cm", [(0, float("nan"))])[-1][1]
                table.append(
                    f"| {label} | {split} | {pts[-1][0] / 60:.1f} | {pts[-1][1]:.3f} | {acc:.2f} |"
                )
    for ax, name in zip(axes, ("coord_rms (canonical units)", "quick 5deg5cm")):
        ax.set_xlabel("process CPU minutes")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=6, ncol=2)
    fig.suptitle(args.title)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print("\n".join(table))


if __name__ == "__main__":
    main()
