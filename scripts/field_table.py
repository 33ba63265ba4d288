"""Markdown tables of `pipspose eval synth --json-out` files: per category and split,
the learned field beside its bounds (the oracle and the centroid rows).

    python3 scripts/field_table.py EVAL_bottle.json EVAL_laptop.json EVAL_mug.json

Prints one table of 5deg5cm / rotation median / translation median / coord_rms, rows
learned / oracle / centroid per category, columns the splits and "all".
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

SPLITS = ("test_holdout_pose", "test_noise", "test_novel_shape", "test_occlusion")
SHORT = {"test_holdout_pose": "holdout pose", "test_noise": "noise",
         "test_novel_shape": "novel shape", "test_occlusion": "occlusion"}  # fmt: skip


def _cell(row: dict, key: str, fmt: str) -> str:
    v = row.get(key)
    return "n/a" if v is None else format(v, fmt)


def table(paths: list[Path]) -> str:
    lines = [
        "| category | row | " + " | ".join(SHORT[s] for s in SPLITS) + " | all |",
        "|---|---|" + "---|" * (len(SPLITS) + 1),
    ]
    metrics = (("acc_5deg5cm", ".2f", "5deg5cm"), ("rot_err_median_deg", ".1f", "deg med"),
               ("trans_err_median_cm", ".1f", "cm med"), ("coord_rms", ".3f", "coord_rms"))  # fmt: skip
    for path in paths:
        d = json.loads(path.read_text())
        cat = ",".join(sorted(d["per_category"]))
        bounds = d.get("bounds", {})
        for key, fmt, label in metrics:
            rows = [("learned", d)]
            if key != "coord_rms":
                rows += [
                    ("oracle", bounds.get("oracle", {})),
                    ("centroid", bounds.get("centroid", {})),
                ]
            for name, src in rows:
                per = src.get("per_split", {})
                cells = [_cell(per.get(s, {}), key, fmt) for s in SPLITS] + [_cell(src, key, fmt)]
                lines.append(f"| {cat} | {label}, {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: field_table.py EVAL.json [EVAL.json ...]")
    print(table([Path(p) for p in sys.argv[1:]]))
