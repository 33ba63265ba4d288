"""``pipspose report RUN``: one self-contained HTML page of a run, with the figures as
PNG files beside it.

Sections (each figure also written as a PNG in the report folder):

1. the run: preset, categories, data, and the stages' wall time / steps / last loss
   from ``RUN/train_summary.json``;
2. training curves of every ``RUN/<cat>/<stage>/log.csv`` (teacher, sampler, student
   and every baseline field folder);
3. metric tables of every ``pipspose eval synth --json-out`` summary in
   ``RUN/eval/*.json``, side by side, labelled by file stem, and per-subset bars;
4. a gallery of overlays of the first test frames (estimated box green, ground truth
   blue; :mod:`pipspose.viz.gallery`);
5. an interactive 3-D view (plotly) of a few objects: observed points, PIPS-C, PIPS-S,
   2-sigma ellipsoids of the student's Sigma at the PIPS-S points, the boxes.

The page needs no network: plotly.js is inlined once and images are ``data:`` URIs.
A part that cannot be made (no eval JSON, no data folder, plotly not installed) is a
visible note in the page; only a missing or invalid run folder is an error.
"""

from __future__ import annotations

import base64
import datetime
import html
import json
import logging
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipspose.errors import DataFormatError
from pipspose.utils.atomic import atomic_write_bytes, atomic_write_text

__all__ = ["TABLE_METRICS", "find_eval_summaries", "write_report"]

log = logging.getLogger(__name__)

#: Rows of the metric table: (label, path of keys into the summary JSON).
TABLE_METRICS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("objects", ("count",)),
    ("rotation error mean (deg)", ("rot_err_mean_deg",)),
    ("rotation error median (deg)", ("rot_err_median_deg",)),
    ("translation error mean (cm)", ("trans_err_mean_cm",)),
    ("translation error median (cm)", ("trans_err_median_cm",)),
    ("5deg", ("acc_5deg",)),
    ("10deg", ("acc_10deg",)),
    ("5deg5cm", ("acc_5deg5cm",)),
    ("10deg5cm", ("acc_10deg5cm",)),
    ("mean #PIPS-C", ("num_pips_c",)),
    ("mean #PIPS-S", ("num_pips_s",)),
    ("failed estimates", ("failed",)),
    ("covariance coverage 1 sigma", ("covariance_coverage", "coverage_1sigma")),
    ("covariance coverage 2 sigma", ("covariance_coverage", "coverage_2sigma")),
    ("coverage 1 sigma, 2-fold calibrated", ("covariance_crossfit", "coverage_1sigma")),
    ("coverage 2 sigma, 2-fold calibrated", ("covariance_crossfit", "coverage_2sigma")),
    ("latency total median (ms)", ("latency_per_object", "total", "median_ms")),
)

_CSS = """
body{font-family:system-ui,sans-serif;margin:24px;max-width:1300px;color:#222}
h1{font-size:22px} h3{font-size:15px} h2{font-size:18px;border-bottom:1px solid #ccc;padding-bottom:4px}
table{border-collapse:collapse;margin:8px 0 16px} td,th{border:1px solid #ccc;padding:3px 8px;
font-size:13px;text-align:right} th{background:#f2f2f2} td:first-child,th:first-child{text-align:left}
.note{background:#fff4d6;border-left:4px solid #e0a800;padding:6px 10px;margin:8px 0}
.gallery{display:flex;flex-wrap:wrap;gap:12px} figure{margin:0;max-width:420px} figure.wide{max-width:100%}
figcaption{font-size:12px;color:#444} img{max-width:100%}
"""


def _note(text: str) -> str:
    return f'<p class="note">{html.escape(text)}</p>'


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "x"


class _Page:
    """HTML parts and the PNGs written beside the page."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.parts: list[str] = []
        self.pngs: list[Path] = []

    def add(self, fragment: str) -> None:
        self.parts.append(fragment)

    def image(self, name: str, png: bytes, caption: str = "", wide: bool = False) -> str:
        """Write ``name`` (a PNG) beside the page; return an ``<img>`` with a data URI."""
        path = self.folder / name
        atomic_write_bytes(path, png)
        self.pngs.append(path)
        uri = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        cls = ' class="wide"' if wide else ""
        return f'<figure{cls}><img alt="{html.escape(name)}" src="{uri}">{cap}</figure>'


def _png_of(image: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DataFormatError(path, f"not readable JSON ({err})") from None


def _check_run(run: Path) -> dict[str, Any]:
    if not run.is_dir():
        raise DataFormatError(run, "run folder not found (make it with `pipspose train all`)")
    cfg_path = run / "run_config.json"
    if not cfg_path.is_file():
        raise DataFormatError(
            run, "not a run folder: no run_config.json (make one with `pipspose train all`)"
        )
    cfg = _read_json(cfg_path)
    if not isinstance(cfg, dict):
        raise DataFormatError(cfg_path, f"expected a JSON object, got {type(cfg).__name__}")
    return cfg


def find_eval_summaries(run: Path) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """``{file stem: summary}`` of the ``eval synth`` summaries in ``RUN/eval/*.json``
    (a JSON object with ``rot_err_mean_deg``), and notes on the files skipped."""
    found: dict[str, dict[str, Any]] = {}
    notes = []
    for path in sorted((run / "eval").glob("*.json")):
        try:
            obj = _read_json(path)
        except DataFormatError as err:
            notes.append(f"skipped {err}")
            continue
        if isinstance(obj, dict) and "rot_err_mean_deg" in obj:
            found[path.stem] = obj
        else:
            notes.append(f"skipped {path}: not a `pipspose eval synth --json-out` summary")
    return found, notes


def _value(summary: Mapping[str, Any], keys: tuple[str, ...]) -> Any:
    v: Any = summary
    for k in keys:
        if not isinstance(v, Mapping) or k not in v:
            return None
        v = v[k]
    return v


def _fmt(v: Any) -> str:
    if v is None:
        return "&ndash;"
    if isinstance(v, bool | int):
        return str(v)
    if isinstance(v, float):
        return "nan" if v != v else f"{v:.4g}"
    return html.escape(str(v))


def _table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _section_run(page: _Page, run: Path, cfg: dict[str, Any]) -> None:
    cats = ", ".join(map(str, cfg.get("categories", []))) or "?"
    preset, data = html.escape(str(cfg.get("preset"))), html.escape(str(cfg.get("data")))
    when = datetime.datetime.now().isoformat(timespec="seconds")
    page.add(
        f"<p>run <code>{html.escape(str(run))}</code>, preset <b>{preset}</b>, categories "
        f"<b>{html.escape(cats)}</b>, data <code>{data}</code>. Generated {when}.</p>"
    )
    path = run / "train_summary.json"
    if not path.is_file():
        page.add(_note(f"{path} not found: no training record"))
        return
    from pipspose.runs.train_summary import stage_totals

    try:
        runs = _read_json(path)
        if not isinstance(runs, list):
            raise TypeError("not a JSON list")
        rows = stage_totals(runs)
    except (DataFormatError, AttributeError, TypeError) as err:
        page.add(_note(f"{path}: unreadable training record ({err})"))
        return
    table = []
    for r in rows:
        last = r.get("last_losses") or {}
        table.append(
            [
                html.escape(r["category"]),
                html.escape(r["stage"]),
                _fmt(r.get("steps")) + (" (interrupted)" if r.get("interrupted") else ""),
                _fmt(r["wall_s"]),
                _fmt(r["calls"]),
                _fmt(last.get("loss")),
            ]
        )
    page.add(
        "<p>Wall time summed over every <code>pipspose train</code> call that worked on "
        "the stage (an interrupted and resumed stage counts both parts).</p>"
    )
    page.add(_table(["category", "stage", "steps", "wall (s)", "calls", "last loss"], table))


def _section_curves(page: _Page, run: Path) -> None:
    from pipspose.viz.plots import find_stage_logs, plot_training_log, read_training_log

    logs = find_stage_logs(run)
    if not logs:
        page.add(_note(f"no training log (RUN/<category>/<stage>/log.csv) in {run}"))
        return
    figs = []
    for cat, stage, path in logs:
        try:
            tl = read_training_log(path)
        except DataFormatError as err:
            page.add(_note(str(err)))
            continue
        png = plot_training_log(tl, f"{cat} / {stage}")
        name = f"curves_{_slug(cat)}_{_slug(stage)}.png"
        figs.append(page.image(name, png, f"{cat} / {stage}: {path}", wide=True))
    page.add("".join(figs))


def _section_metrics(page: _Page, run: Path) -> None:
    from pipspose.viz.plots import BAR_METRICS, plot_subset_bars

    sums, notes = find_eval_summaries(run)
    for n in notes:
        page.add(_note(n))
    if not sums:
        page.add(
            _note(
                f"no evaluation summary in {run / 'eval'}; make one with `pipspose eval synth "
                f"--run {run} --data DATA --json-out {run / 'eval' / 'student.json'}`"
            )
        )
        return
    labels = sorted(sums, key=lambda k: (k != "student", k))
    sums = {k: sums[k] for k in labels}
    rows = [
        [html.escape(name)] + [_fmt(_value(sums[k], keys)) for k in labels]
        for name, keys in TABLE_METRICS
    ]
    page.add("<h3>All test subsets</h3>" + _table(["metric", *labels], rows))
    splits: list[str] = []
    for s in sums.values():
        splits += [sp for sp in s.get("per_split", {}) if sp not in splits]
    if splits:
        header = ["subset"] + [
            f"{lab}: {m}" for lab in labels for m in ("rot mean", "trans mean", "5deg5cm")
        ]
        rows = []
        for sp in splits:
            row = [html.escape(sp)]
            for lab in labels:
                per = sums[lab].get("per_split", {}).get(sp, {})
                row += [_fmt(per.get(key)) for key, _ in BAR_METRICS]
            rows.append(row)
        page.add("<h3>Per test subset</h3>" + _table(header, rows))
    page.add(page.image("subset_bars.png", plot_subset_bars(sums), "per-subset metrics", wide=True))


def _section_gallery(page: _Page, run: Path, data: Path | None, frames: int, device: str) -> list:
    """Overlays; returns the 3-D scenes for the next section."""
    if frames <= 0:
        page.add(_note("gallery and 3-D view skipped (--frames 0)"))
        return []
    if data is None:
        page.add(_note("no data folder: pass --data DIR (run_config.json names none)"))
        return []
    if not data.is_dir():
        page.add(_note(f"{data}: data folder not found; pass --data DIR"))
        return []
    from pipspose.viz.gallery import build_gallery

    res = build_gallery(run, data, frames=frames, device=device)
    for n in res.notes:
        page.add(_note(n))
    figs = [
        page.image(f"overlay_{i:02d}_{_slug(it.name)}.png", _png_of(it.image), it.caption)
        for i, it in enumerate(res.items)
    ]
    if figs:
        page.add(
            "<p>Estimated box and axes in green (x red, y green, z blue), ground truth in blue.</p>"
            '<div class="gallery">' + "".join(figs) + "</div>"
        )
    return res.scenes


def _section_scenes(page: _Page, scenes: list) -> None:
    from pipspose.viz.scene3d import scene_figure, scene_png

    if not scenes:
        page.add(_note("no 3-D view: no object was estimated (see the gallery's notes)"))
        return
    try:
        import plotly.io as pio
    except ImportError:
        pio = None
        page.add(_note("plotly is not installed (pip install plotly): static views only"))
    for i, sc in enumerate(scenes):
        if sc.cov is None:
            page.add(_note(f"{sc.title}: the field has no uncertainty head: no ellipsoids"))
        elif sc.cov_where != "PIPS-S":
            page.add(
                _note(
                    f"{sc.title}: PIPS-S selected {len(sc.pips_s)} point(s) (< 3), so the "
                    f"estimator queried the field at the {sc.cov_where} points; the ellipsoids "
                    "are drawn there"
                )
            )
        if pio is not None:
            page.add(
                pio.to_html(
                    scene_figure(sc),
                    include_plotlyjs=i == 0,
                    full_html=False,
                    default_height="520px",
                )
            )
        page.add(page.image(f"scene3d_{i:02d}.png", scene_png(sc), sc.title))


#: Name prefixes of the PNGs a report writes (a rerun removes its own stale ones).
_PNG_PREFIXES = ("curves_", "overlay_", "scene3d_", "subset_bars")


def _remove_stale(folder: Path, written: list[Path]) -> None:
    """Delete report PNGs of an earlier run of the report that this one did not write
    (fewer frames, a removed eval summary), so the folder matches the page."""
    keep = {p.name for p in written}
    for p in folder.glob("*.png"):
        if p.name.startswith(_PNG_PREFIXES) and p.name not in keep:
            p.unlink(missing_ok=True)


def write_report(
    run: Path,
    out: Path | None = None,
    data: Path | None = None,
    frames: int = 6,
    device: str = "cpu",
) -> Path:
    """Write the HTML report of ``run`` and its PNGs; return the HTML path.

    Args:
        run: the run folder (``pipspose train all --out RUN``).
        out: the HTML file (default ``RUN/report/index.html``); a path without the
            ``.html`` suffix is a folder that gets ``index.html``. PNGs go beside it.
        data: the dataset of the gallery (default ``run_config.json["data"]``).
        frames: test frames in the gallery.
        device: torch device of the estimator.

    Raises:
        DataFormatError: ``run`` is missing or not a run folder (no ``run_config.json``).
    """
    run = Path(run)
    cfg = _check_run(run)
    out = Path(out) if out is not None else run / "report" / "index.html"
    if out.suffix.lower() not in (".html", ".htm"):
        out = out / "index.html"
    out.parent.mkdir(parents=True, exist_ok=True)
    if data is None and cfg.get("data"):
        data = Path(str(cfg["data"]))
    page = _Page(out.parent)
    page.add(f"<h1>pipspose report: {html.escape(run.name or str(run))}</h1>")
    _section_run(page, run, cfg)
    page.add("<h2>Training curves</h2>")
    _section_curves(page, run)
    page.add("<h2>Metrics</h2>")
    _section_metrics(page, run)
    page.add("<h2>Gallery</h2>")
    scenes = _section_gallery(page, run, None if data is None else Path(data), frames, device)
    page.add("<h2>3-D view: PIPS points, uncertainty and box</h2>")
    page.add(
        "<p>Grey: observed points; orange: PIPS-C (positive voxel centres); red: PIPS-S; "
        "purple: 2-sigma ellipsoids of the student's Sigma at the PIPS-S points, or at "
        "the estimator's fallback queries when PIPS-S selects fewer than 3 (camera frame, "
        "s<sup>2</sup>R&Sigma;R<sup>T</sup>); green: estimated box; blue: ground truth.</p>"
    )
    _section_scenes(page, scenes)
    doc = (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f"<title>pipspose report {html.escape(run.name)}</title><style>{_CSS}</style></head>"
        "<body>" + "\n".join(page.parts) + "</body></html>\n"
    )
    atomic_write_text(out, doc)
    _remove_stale(out.parent, page.pngs)
    log.info("wrote %s and %d PNGs", out, len(page.pngs))
    return out
