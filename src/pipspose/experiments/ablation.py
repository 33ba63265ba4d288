"""The ablation (the paper's ablation table, Sec. "Ablation and Parameter Studies").

Every row is a student trained on the same data and seed (the PIPS ones on the sampler
of the seed's shared teacher), with one component switched off:

- w/o PIPS: near-surface sampling (the paper's choice) and dense random sampling;
- w/o PIPS-C: PIPS-S gates over every voxel (``pips_s_no_c``, its own sampler);
- w/o PIPS-S: the student trained on all PIPS-C points (``pips_c``);
- w/o anisotropic variance: the scalar-variance head and loss, Eq. (adv);
- w/o SO(3)-equivariance: a 3D-GCN encoder trained with random rotations;
- w/o RGB: every preset's fields are geometry-only (``RunConfig.rgb = "none"``), so
  this row *is* the full method. The RGB comparison is made the other way round: a
  "with RGB" row retrains teacher, sampler and student with each point's pixel colour
  fused into the field (``rgb="colour"``, :mod:`pipspose.nn.colour`), the stand-in for
  the paper's DINOv2 features (whose weights are not shipped). A preset that took RGB
  would get a true "w/o RGB" row instead.
"""

from __future__ import annotations

from typing import Any

from pipspose.configs.run_presets import run_preset
from pipspose.experiments import paper_numbers as pn
from pipspose.experiments.common import (
    ExperimentContext,
    ExperimentResult,
    difference_verdict,
    ensure_data,
    metric_row,
    run_variants,
    seed_mean,
    skip_rows,
    write_tables,
)
from pipspose.experiments.report import ONE_SEED_AHEAD

__all__ = ["ABLATION_VARIANTS", "run"]

FULL = "full method"
#: ``(row label, run overrides)``; labels match :data:`paper_numbers.ABLATION`.
ABLATION_VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("w/o PIPS (near-surface)", {"student_strategy": "near_surface"}),
    ("w/o PIPS (dense random)", {"student_strategy": "dense"}),
    ("w/o PIPS-C", {"student_strategy": "pips_s_no_c"}),
    ("w/o PIPS-S", {"student_strategy": "pips_c"}),
    ("w/o anisotropic variance", {"student_uncertainty": "scalar"}),
    ("w/o SO(3)-equivariance", {"student_backbone": "gcn3d"}),
    (FULL, {}),
)
_COLS = (
    ("method", "method"),
    ("rot_err_median_deg", "rot median (°)"),
    ("trans_err_median_cm", "trans median (cm)"),
    ("acc_5deg", "5°"),
    ("acc_5deg5cm", "5°5cm"),
)
_HOLDOUT = "test_holdout_pose"


WITH_RGB = "with RGB (pixel colour)"
W_O_RGB_SAME = "w/o RGB (= full method: the preset takes no RGB)"


def rgb_variant(preset: str) -> tuple[str, dict[str, Any]]:
    """The RGB row of the ablation for a run preset: ``"with RGB"`` (colour input) when
    the preset is geometry-only, else ``"w/o RGB"`` (``rgb="none"``)."""
    if run_preset(preset).rgb == "none":
        return WITH_RGB, {"rgb": "colour"}
    return "w/o RGB", {"rgb": "none"}


def run(ctx: ExperimentContext) -> ExperimentResult:
    """``pipspose experiment ablation``."""
    data = ensure_data(ctx)
    rgb_label, rgb_ov = rgb_variant(ctx.preset)
    variants = (*ABLATION_VARIANTS[:-1], (rgb_label, rgb_ov), ABLATION_VARIANTS[-1])
    variants = skip_rows(ctx, variants)
    res = run_variants(ctx, data, variants)
    keys = [k for k, _ in _COLS[1:]]
    rows = [metric_row(res[lab], keys, "all", method=lab) for lab, _ in variants]
    full = rows[-1]
    notes = []
    if ctx.skip:
        notes.append(f"Rows left out of this call (--skip): {', '.join(ctx.skip)}.")
    if rgb_label == WITH_RGB and rgb_label in res:
        rows.insert(-1, {**full, "method": W_O_RGB_SAME})
        rgb_row = rows[-3]
        notes.append(
            "RGB: every preset's fields are geometry-only, so 'w/o RGB' is the full method; "
            "the 'with RGB' row retrains teacher, sampler and student with each point's "
            "pixel colour fused into the field (rgb='colour'), the stand-in for the paper's "
            "DINOv2 features. The synthetic objects have one albedo each, so their colour "
            "carries only Lambertian shading."
        )
        notes.append(difference_verdict(
            rgb_row, full, "acc_5deg5cm", "with RGB beats w/o RGB on 5°5cm (the paper: 0.62 vs 0.59)"
        ))  # fmt: skip
        notes.append(difference_verdict(
            rgb_row, full, "rot_err_median_deg", "with RGB has the lower rotation median",
            higher_better=False, scale=1.0, unit="deg",
        ))  # fmt: skip
    checks = [
        difference_verdict(full, r, "acc_5deg5cm", f"full beats {r['method']} on 5°5cm")
        for r in rows
        if r["method"] not in (FULL, WITH_RGB, W_O_RGB_SAME)
    ]
    wins = sum(c.endswith(": reproduces") for c in checks)
    verdict = (
        f"the full method beats {wins} of {len(checks)} ablated variants on 5°5cm "
        f"(the paper: all of them){': reproduces' if wins == len(checks) else ''}"
    )
    if len(ctx.seeds) == 1:
        ahead = sum(c.endswith(ONE_SEED_AHEAD) for c in checks)
        verdict += f" (one seed: ahead of {ahead}, untested)"
    notes += checks
    # 5°5cm is 0 for most rows at CPU scale, so the rotation median is reported too.
    rot = [
        difference_verdict(full, r, "rot_err_median_deg", f"full has a lower rotation median "
                           f"than {r['method']}", higher_better=False, scale=1.0, unit="deg")
        for r in rows
        if r["method"] not in (FULL, WITH_RGB, W_O_RGB_SAME)
    ]  # fmt: skip
    rot_wins = sum(c.endswith(": reproduces") for c in rot)
    verdict += f"; it has a lower rotation median than {rot_wins} of {len(rot)}"
    if len(ctx.seeds) == 1:
        verdict += f" (one seed: {sum(c.endswith(ONE_SEED_AHEAD) for c in rot)}, untested)"
    notes += rot
    if "w/o SO(3)-equivariance" in res:
        ho_full = metric_row(res[FULL], ["acc_5deg5cm"], _HOLDOUT)
        ho_gcn = metric_row(res["w/o SO(3)-equivariance"], ["acc_5deg5cm"], _HOLDOUT)
        notes.append(
            f"holdout pose, 5°5cm: full {seed_mean(ho_full, 'acc_5deg5cm'):.3f} vs w/o SO(3) "
            f"{seed_mean(ho_gcn, 'acc_5deg5cm'):.3f} (the paper: 0.61 vs 0.38)"
        )
    return write_tables(
        ctx, rows, _COLS, pn.ABLATION, title="Ablation (ShapeNet-C ablation table)",
        verdict=verdict,
        paper_key=lambda r: "w/o RGB" if r["method"].startswith("w/o RGB") else r["method"],
        notes=notes,
    )  # fmt: skip
