"""Robustness to perturbations of the PIPS-S points (paper Sec. "Robustness Evaluation",
"Robustness to perturbation on sample points"): Gaussian noise of std 0, 0.5, 1, 2 cm
and random dropout of 0, 10, 30, 50 % of the points, at test time and at training time.

* **test time**: the seed's full-method student, evaluated with
  ``PoseEstimator.from_run(..., query_noise=sigma / object_scale, query_dropout=p)``
  (``object_scale`` is the category mean diagonal in metres, so ``sigma`` is metric);
* **training time** (left out by ``--skip train``): a student retrained with
  ``RunConfig.noise = sigma / diagonal`` (the noise is a fraction of the grid
  diagonal, the category mean diagonal; with
  several categories their mean is used) or ``RunConfig.pips_dropout = p``, sharing the
  seed's teacher and sampler, evaluated unperturbed.

The paper's claims (no table): noise below 1 cm has no significant influence, and the
performance is robust with about 30 % of the points dropped. The verdicts test them:
"no significant influence" = the 5°5cm drop from the unperturbed value is within
max(0.05, 2 std over seeds).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

from pipspose.experiments.common import (
    ExperimentContext,
    ExperimentResult,
    base_config,
    ensure_data,
    evaluate,
    mean_std,
    new_figure,
    save_figure,
    skip_rows,
    train_variant,
    write_tables,
)
from pipspose.experiments.eval_cache import cached_summary, student_eval_key
from pipspose.pose.estimator import PoseEstimator
from pipspose.runs.evaluate import (
    default_splits,
    estimate_samples,
    find_categories,
    summarize_results,
    synth_samples,
)
from pipspose.utils.atomic import atomic_write_json

__all__ = ["DROPOUTS", "NOISES_CM", "run", "evaluate_perturbed", "robust_within"]

log = logging.getLogger(__name__)

#: Gaussian noise std on the PIPS-S points, centimetres.
NOISES_CM = (0.0, 0.5, 1.0, 2.0)
#: Fraction of the PIPS-S points dropped.
DROPOUTS = (0.0, 0.1, 0.3, 0.5)
METRICS: tuple[tuple[str, str], ...] = (
    ("rot_err_median_deg", "rot median (°)"),
    ("trans_err_median_cm", "trans median (cm)"),
    ("acc_5deg", "5°"),
    ("acc_5deg5cm", "5°5cm"),
)
#: Tolerated 5°5cm drop for "no significant influence" (and 2 std over seeds).
TOLERANCE = 0.05


def evaluate_perturbed(
    ctx: ExperimentContext,
    run: Path,
    data: Path,
    noise_cm: float,
    dropout: float,
    student: str = "student",
) -> dict[str, Any]:
    """Summary (``eval_run.summarize_results``) of the run's student with test-time
    perturbed PIPS points; cached in ``RUN/eval/exp_perturb_<noise>_<dropout>.json``
    under :func:`~pipspose.experiments.eval_cache.student_eval_key`."""
    run, data = Path(run), Path(data)
    cats = find_categories(run, student)
    key = student_eval_key(run, data, student, cats, noise_cm=noise_cm, dropout=dropout)
    cache = run / "eval" / f"exp_perturb_{student}_{noise_cm:g}_{dropout:g}.json"
    hit = cached_summary(cache, key)
    if hit is not None:
        return hit
    ests = {}
    for c in cats:
        base = PoseEstimator.from_run(run, category=c, device=ctx.device, student=student)
        frac = noise_cm / 100.0 / base.config.object_scale
        ests[c] = PoseEstimator.from_run(
            run, category=c, device=ctx.device, student=student, query_noise=frac,
            query_dropout=dropout,
        )  # fmt: skip
    n = next(iter(ests.values())).config.n_points
    results, _ = estimate_samples(ests, synth_samples(data, default_splits(data, None), n), 8,
                                  ctx.device)  # fmt: skip
    summ = json.loads(json.dumps(summarize_results(results), default=float))
    atomic_write_json(cache, {"key": key, "summary": summ})
    return summ


def _category_diagonal(run: Path) -> float:
    """Mean over the run's categories of the sampler's grid diagonal (metres)."""
    scales = [PoseEstimator.from_run(run, category=c).config.object_scale
              for c in find_categories(run)]  # fmt: skip
    return float(sum(scales) / len(scales))


def robust_within(base: list[float], other: list[float]) -> tuple[bool, float]:
    """Whether ``other`` (5°5cm per seed) stays within the tolerance of ``base``:
    mean drop <= max(:data:`TOLERANCE`, 2 std of the per-seed drops); and the drop.

    >>> robust_within([0.6, 0.62], [0.58, 0.6])
    (True, 0.020000000000000018)
    """
    drops = [a - b for a, b in zip(base, other)]
    m, s = mean_std(drops)
    return bool(m <= max(TOLERANCE, 2 * s)), m


def _plot(ctx: ExperimentContext, rows: list[dict[str, Any]]) -> Path:
    fig, axes = new_figure(nrows=2, ncols=2, figsize=(10, 7))
    settings = (("noise", "noise std (cm)"), ("dropout", "dropout (%)"))
    for col, (kind, unit) in enumerate(settings):
        for row_i, (key, lab) in enumerate((("acc_5deg5cm", "5°5cm"),
                                            ("rot_err_median_deg", "median rot error (°)"))):  # fmt: skip
            ax = axes[row_i][col]
            for when, style in (("test", "o-"), ("train", "s--")):
                sel = [r for r in rows if r["kind"] == kind and r["when"] == when]
                if not sel:
                    continue
                sel.sort(key=lambda r: r["level"])
                m = [mean_std(r[key])[0] for r in sel]
                e = [mean_std(r[key])[1] for r in sel]
                x = [r["level"] * (100 if kind == "dropout" else 1) for r in sel]
                ax.errorbar(x, m, yerr=e, fmt=style, capsize=3, label=f"at {when}")
            ax.set_xlabel(unit)
            ax.set_ylabel(lab)
            if key == "acc_5deg5cm":
                ax.set_ylim(0, 1)
            ax.legend(fontsize=8)
    return save_figure(ctx, fig, ctx.name)


def run(ctx: ExperimentContext) -> ExperimentResult:
    """``pipspose experiment perturbation``."""
    # "--skip train" leaves the retrained students out (6 a seed): the test-time rows
    # need only the seed's full-method student.
    whens = [w for w, _ in skip_rows(ctx, [("train", None), ("test", None)], keep="test")]
    data = ensure_data(ctx)
    keys = [k for k, _ in METRICS]
    cells: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for seed in ctx.seeds:
        run_dir, name, _ = train_variant(ctx, data, seed, "full")
        diag = _category_diagonal(run_dir)
        default_noise = base_config(ctx, data, seed).noise
        for sigma in NOISES_CM:
            cells.setdefault(("noise", "test", sigma), []).append(
                evaluate_perturbed(ctx, run_dir, data, sigma, 0.0, name)
            )
        for p in DROPOUTS:
            cells.setdefault(("dropout", "test", p), []).append(
                evaluate_perturbed(ctx, run_dir, data, 0.0, p, name)
            )
        if "train" not in whens:
            continue
        for sigma in NOISES_CM:
            frac = sigma / 100.0 / diag
            if abs(frac - default_noise) <= 0.02 * default_noise:  # the default student
                rd, nm = run_dir, name
            else:
                rd, nm, _ = train_variant(ctx, data, seed, f"noise{frac:.4g}", noise=frac)
            cells.setdefault(("noise", "train", sigma), []).append(
                evaluate(ctx, rd, data, nm)["all"]
            )
        for p in DROPOUTS:
            if p == 0.0:
                rd, nm = run_dir, name
            else:
                rd, nm, _ = train_variant(ctx, data, seed, f"drop{p:g}", pips_dropout=p)
            cells.setdefault(("dropout", "train", p), []).append(evaluate(ctx, rd, data, nm)["all"])
    rows = []
    for (kind, when, level), summs in cells.items():
        row: dict[str, Any] = {"kind": kind, "when": when, "level": level,
                               "setting": f"{level:g} cm" if kind == "noise" else f"{level:.0%}"}  # fmt: skip
        for k in keys:
            row[k] = [float(s.get(k, math.nan)) for s in summs]
        row["num_pips_s"] = [float(s.get("num_pips_s", math.nan)) for s in summs]
        row["num_queries"] = [float(s.get("num_queries", math.nan)) for s in summs]
        rows.append(row)

    def acc(kind: str, when: str, level: float) -> list[float]:
        return next(r["acc_5deg5cm"] for r in rows if (r["kind"], r["when"], r["level"]) ==
                    (kind, when, level))  # fmt: skip

    parts = []
    for when in [w for w in ("test", "train") if w in whens]:
        base = mean_std(acc("noise", when, 0.0))[0]
        if not base > TOLERANCE:  # nothing to lose: a drop cannot be measured
            parts.append(f"at {when}: inconclusive (unperturbed 5°5cm {base:.3f} <= {TOLERANCE})")
            continue
        ok_n, drop_n = robust_within(acc("noise", when, 0.0), acc("noise", when, 1.0))
        ok_d, drop_d = robust_within(acc("dropout", when, 0.0), acc("dropout", when, 0.3))
        parts.append(
            f"at {when}: 1 cm noise costs {drop_n:+.3f} 5°5cm "
            f"({'reproduces' if ok_n else 'does not reproduce'}), 30 % dropout costs "
            f"{drop_d:+.3f} ({'reproduces' if ok_d else 'does not reproduce'})"
        )
    n_ps = mean_std(next(r["num_pips_s"] for r in rows if r["when"] == "test"))[0]
    if not n_ps >= 3:
        parts.append(
            f"note: the student's queries fell back from P_S (mean #P_S {n_ps:.1f} < 3), so "
            "the test-time perturbation did not act on PIPS-S points"
        )
    verdict = ("paper: noise < 1 cm and ~30 % dropout do not hurt significantly "
               f"(tolerance {TOLERANCE} 5°5cm or 2 std); " + "; ".join(parts))  # fmt: skip
    notes = [
        "Test-time rows: the same full-method student per seed, its PIPS-S points "
        "perturbed before the field is queried. Training-time rows: a student retrained "
        "with the perturbation (teacher and sampler shared), evaluated unperturbed; the "
        "'1 cm' training row is the preset's default student noise (1 % of the diagonal).",
        "#P_S is the sampler's selection; 'fit points' are the queries left after the "
        "test-time dropout, which the field and the pose fit use.",
        "The paper gives no numbers for this study, only the two sentences tested here.",
    ]
    if ctx.skip:
        notes.append("Training-time rows left out of this call (--skip train).")
    fig = _plot(ctx, rows)
    cols = [("kind", "perturbation"), ("when", "applied at"), ("setting", "level"), *METRICS,
            ("num_pips_s", "#P_S"), ("num_queries", "fit points")]  # fmt: skip
    return write_tables(ctx, rows, cols, None, title="Perturbation of the PIPS-S points",
                        verdict=verdict, notes=notes, figures=[fig])  # fmt: skip
