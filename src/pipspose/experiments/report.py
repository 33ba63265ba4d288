"""The report side of ``pipspose experiment``: seed aggregation, computed verdicts, and
the Markdown + CSV tables and PNG figures every experiment writes into ``--out``.

Re-exported by :mod:`pipspose.experiments.common` (import from either).
"""

from __future__ import annotations

import csv
import io
import math
import os
import platform
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipspose.runs.train_summary import training_threads
from pipspose.utils.atomic import atomic_write_bytes, atomic_write_text

if TYPE_CHECKING:
    from pipspose.experiments.context import ExperimentContext

__all__ = [
    "ONE_SEED_AHEAD",
    "ExperimentResult",
    "PaperTable",
    "difference_verdict",
    "machine_string",
    "markdown_table",
    "mean_std",
    "new_figure",
    "save_figure",
    "seed_mean",
    "write_tables",
]


@dataclass
class ExperimentResult:
    """What one experiment wrote."""

    name: str
    md_path: Path
    csv_path: Path
    figures: list[Path]
    wall_s: float
    seeds: list[int]
    preset: str
    machine: str
    verdict: str = ""


@dataclass(frozen=True)
class PaperTable:
    """The paper's numbers for a table: ``rows[row_label][column_key]``, with the
    table they are transcribed from (``source``, e.g. "Table 1 (ShapeNet-C)")."""

    source: str
    rows: dict[str, dict[str, float]]


def machine_string() -> str:
    """Platform, Python and CPU count, plus the GPU name when torch sees one."""
    s = f"{platform.platform()}, Python {platform.python_version()}, {os.cpu_count()} CPUs"
    try:
        import torch

        if torch.cuda.is_available():
            s += f", GPU {torch.cuda.get_device_name(0)}"
    except Exception:  # noqa: BLE001 - the machine string is informative only
        pass
    return s


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample std (0 for one value) of finite values; NaNs are dropped.

    >>> mean_std([1.0, 3.0])
    (2.0, 1.4142135623730951)
    """
    a = np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=np.float64)
    if a.size == 0:
        return float("nan"), float("nan")
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def _cell(v: Any, digits: int = 3) -> str:
    """A table cell; per-seed lists as ``mean ± std``, naming how many seeds have a
    value when some are NaN.

    >>> _cell([1.0, 3.0]), _cell([float("nan"), 2.0, 4.0]), _cell([float("nan"), 5.0])
    ('2 ± 1.4', '3 ± 1.4 (2 of 3 seeds)', '5 (1 of 2 seeds)')
    >>> _cell([float("nan"), float("nan")]), _cell([0.05, 0.05, 0.05])
    ('nan', '0.05 ± 0')
    """
    if isinstance(v, list | tuple):
        vals = [float(x) for x in v]
        m, s = mean_std(vals)
        k = sum(not math.isnan(x) for x in vals)
        if s < 1e-9 * max(1.0, abs(m)):  # equal values: 0, not float noise (8.5e-18)
            s = 0.0
        of = f" ({k} of {len(vals)} seeds)" if 0 < k < len(vals) else ""
        if k > 1:
            return f"{m:.{digits}g} ± {s:.2g}{of}"
        if k == 1 and of:
            return f"{m:.{digits}g}{of}"
        v = m
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.{digits}g}"
    return "" if v is None else str(v)


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str]]) -> str:
    """A Markdown table of ``rows`` (cells as in :func:`write_tables`: per-seed lists as
    ``mean ± std``).

    >>> print(markdown_table([{"m": "a", "x": [1.0, 3.0]}], [("m", "method"), ("x", "x")]))
    | method | x |
    |---|---|
    | a | 2 ± 1.4 |
    """
    lines = ["| " + " | ".join(h for _, h in columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_cell(r.get(k)) for k, _ in columns) + " |" for r in rows]
    return "\n".join(lines)


def write_tables(
    ctx: ExperimentContext,
    rows: list[dict[str, Any]],
    columns: Sequence[tuple[str, str]],
    paper: PaperTable | None = None,
    *,
    title: str,
    verdict: str,
    label_key: str = "method",
    paper_key: Callable[[dict[str, Any]], str | None] | None = None,
    notes: Sequence[str] = (),
    figures: Sequence[Path] = (),
    extra_md: str = "",
) -> ExperimentResult:
    """Write ``<out>/<name>.md`` and ``.csv``.

    Args:
        rows: one dict per table row; a value is a number, a string, or a list of
            per-seed numbers (shown as mean ± std when it holds more than one).
        columns: ``(key, header)`` of every column, in order.
        paper: the paper's numbers, shown in ``<header> (paper)`` columns next to ours
            for the rows (by ``paper_key(row)``, default ``row[label_key]``) and the
            columns it has.
        verdict: the computed one-line verdict.
    """
    ctx.out_dir.mkdir(parents=True, exist_ok=True)
    keys = [k for k, _ in columns]
    pcols = [k for k in keys if paper and any(k in r for r in paper.rows.values())]
    head = []
    for k, h in columns:
        head.append(h)
        if k in pcols:
            head.append(f"{h} (paper)")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = []
        for k in keys:
            cells.append(_cell(r.get(k)))
            if k in pcols:
                pk = paper_key(r) if paper_key else str(r.get(label_key))
                cells.append(_cell(paper.rows.get(pk, {}).get(k) if pk else None))  # type: ignore[union-attr]
        lines.append("| " + " | ".join(cells) + " |")
    wall = ctx.wall_s()
    md = [
        f"# {title}",
        "",
        f"- command: `{ctx.command or 'pipspose experiment ' + ctx.name}`",
        f"- preset: {ctx.preset}; seeds: {list(ctx.seeds)}"
        + (f"; every stage capped at {ctx.max_steps} steps" if ctx.max_steps else "")
        + (f"; {ctx.test_frames} frames in every test split" if ctx.test_frames else "")
        + (
            f"; one teacher (seed {ctx.teacher_seed}'s) shared by every seed"
            if ctx.teacher_seed is not None
            else ""
        ),
        f"- machine: {machine_string()}",
        *_threads_line(ctx),
        f"- wall time: {wall:.0f} s (including reused training)",
        f"- **verdict**: {verdict}",
        "",
        *lines,
        "",
    ]
    if paper:
        md += [f"Paper numbers: {paper.source}.", ""]
    md += [f"- {n}" for n in notes] + ([""] if notes else [])
    md += [f"![{p.stem}]({p.name})" for p in figures] + ([""] if figures else [])
    if extra_md:
        md += [extra_md, ""]
    md_path = ctx.out_dir / f"{ctx.name}.md"
    atomic_write_text(md_path, "\n".join(md))
    buf = io.StringIO()
    w = csv.writer(buf)
    hdr: list[str] = []
    for k in keys:
        hdr += [k, f"{k}_std"] if any(isinstance(r.get(k), list | tuple) for r in rows) else [k]
    w.writerow(hdr)
    for r in rows:
        out: list[Any] = []
        for k in keys:
            v = r.get(k)
            if any(isinstance(x.get(k), list | tuple) for x in rows):
                m, s = mean_std([float(x) for x in v]) if isinstance(v, list | tuple) else (v, "")
                out += [m, s]
            else:
                out.append(v)
        w.writerow(out)
    csv_path = ctx.out_dir / f"{ctx.name}.csv"
    atomic_write_text(csv_path, buf.getvalue())
    return ExperimentResult(
        ctx.name, md_path, csv_path, list(figures), wall, list(ctx.seeds), ctx.preset,
        machine_string(), verdict,
    )  # fmt: skip


def _threads_line(ctx: ExperimentContext) -> list[str]:
    """The header line on the training calls' torch thread counts (none without runs):
    a run is bit-reproducible only with the same count."""

    if not ctx.runs:
        return []
    threads, unrecorded = training_threads(ctx.runs)
    got = ", ".join(map(str, threads)) if threads else "not recorded"
    if len(threads) > 1:
        got += " (mixed: the seeds are not reproducible run by run)"
    if threads and unrecorded:
        got += f"; not recorded for {unrecorded} training call(s) made before the record"
    return [f"- training threads (torch intra-op): {got}"]


def new_figure(**kw: Any) -> Any:
    """A matplotlib figure and axes on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(**kw)


def save_figure(ctx: ExperimentContext, fig: Any, stem: str) -> Path:
    """Save ``fig`` as ``<out>/<stem>.png`` (atomically) and close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)

    ctx.out_dir.mkdir(parents=True, exist_ok=True)
    path = ctx.out_dir / f"{stem}.png"
    atomic_write_bytes(path, buf.getvalue())
    return path


def seed_mean(row: dict[str, Any], key: str) -> float:
    """Mean over seeds of one cell of a :func:`metric_row` row."""
    v = row.get(key)
    return mean_std(v if isinstance(v, list | tuple) else [float("nan") if v is None else v])[0]


#: :func:`difference_verdict`'s word for a favourable difference on a single seed.
ONE_SEED_AHEAD = "ahead on one seed, untested (no spread over seeds)"


def difference_verdict(
    ours: dict[str, Any],
    other: dict[str, Any],
    key: str,
    claim: str,
    higher_better: bool = True,
    scale: float = 100.0,
    unit: str = "points",
) -> str:
    """``"<claim>: ours - other = X <unit> (mean over seeds; std S): reproduces"``, or
    "does not reproduce at this scale", from two metric rows. Reproduces when the mean
    difference favours ours by more than its std over seeds. With one seed there is no
    spread to test against, so a favourable difference is :data:`ONE_SEED_AHEAD`."""
    a, b = ours.get(key), other.get(key)
    a = list(a) if isinstance(a, list | tuple) else [a]
    b = list(b) if isinstance(b, list | tuple) else [b]
    diffs = [(x - y) * scale for x, y in zip(a, b)]
    m, s = mean_std(diffs)
    if math.isnan(m):
        return f"{claim}: no finite numbers to compare"
    good = m > 0 if higher_better else m < 0
    if len(diffs) > 1 and abs(m) <= s:
        good = False
    word = "reproduces" if good else "does not reproduce at this scale"
    if good and len(diffs) == 1:
        word = ONE_SEED_AHEAD
    spread = f", std {s:.3g} over {len(diffs)} seeds" if len(diffs) > 1 else ", one seed"
    return f"{claim}: difference {m:+.3g} {unit}{spread}: {word}"
