"""The mechanics of a trained PIPS run, as the paper claims them (issue 5, "Must show"):

* the **positive fraction of the pseudo ground truth**, per query and per voxel;
* **#P_C and #P_S per object** on the training and the test objects (mean, std) and the
  realised sparsity ``#P_S / #P_C`` against the target ``rho`` (Eq. sparsity), with a
  stated tolerance (:attr:`MechanicsConfig.ratio_tolerance`);
* the **stability** of the selected set ``P_S`` against random subsets of ``P_C`` of the
  same size: the smallest eigenvalue of the normalised 6x6 matrix ``C`` of
  Eq. (alignerror5) and the Eq. (stability) loss ``sum_i exp(-lambda_i)``, computed
  exactly as in training (:func:`pipspose.losses.sampler.stability_matrix` on the voxel
  centres in the canonical frame with the teacher's Sigma there, as stored in the
  pseudo ground truth). On a test split the teacher labels the test objects the same
  way (:func:`pipspose.training.pseudo_gt.compute_pseudo_gt`), using their ground-truth
  poses only to put points and Sigma in one frame.

The sampler runs in eval mode (no Gumbel noise), as at inference.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from pipspose.configs.run_presets import RunConfig
from pipspose.configs.synth_presets import TEST_SPLITS
from pipspose.errors import DataFormatError, InputError
from pipspose.training.data import load_training_set, nocs_split_folder
from pipspose.training.pseudo_gt import compute_pseudo_gt, load_pseudo_gt
from pipspose.training.sampler_stage import load_sampler
from pipspose.training.selection import random_subset_masks, selection_records, subset_stability
from pipspose.training.stages import load_field

__all__ = [
    "MechanicsConfig",
    "subset_stability",
    "random_subset_masks",
    "selection_records",
    "summarize_records",
    "run_mechanics",
    "format_mechanics",
]


@dataclass(frozen=True)
class MechanicsConfig:
    """Settings of :func:`run_mechanics`."""

    num_random: int = 20
    """Random subsets of ``P_C`` per object (each of ``#P_S`` points)."""
    ratio_tolerance: float = 0.5
    """The sparsity target counts as met when ``|mean(#P_S/#P_C) - rho| <= tol * rho``
    (relative; 0.5 with rho = 0.1 accepts a mean ratio in [0.05, 0.15])."""
    splits: tuple[str, ...] | None = None
    """Test splits to measure; None: every split of :data:`TEST_SPLITS` present."""
    batch_size: int = 8
    """Objects per sampler / teacher forward pass."""
    seed: int = 0
    """Seed of the random subsets (and of the test splits' pseudo-GT queries)."""

    def __post_init__(self) -> None:
        if self.num_random < 1 or self.batch_size < 1 or not self.ratio_tolerance > 0:
            raise InputError(
                f"num_random and batch_size must be >= 1 and ratio_tolerance > 0, got "
                f"{self.num_random}, {self.batch_size}, {self.ratio_tolerance}"
            )


def _ms(x: torch.Tensor) -> tuple[float | None, float | None]:
    x = x[torch.isfinite(x)]
    if len(x) == 0:
        return None, None
    return float(x.mean()), float(x.std(unbiased=False))


def summarize_records(rec: dict[str, torch.Tensor], rho: float, tol: float) -> dict[str, Any]:
    """Means and standard deviations of :func:`selection_records` (None where no
    object qualifies), and whether the mean ratio meets ``rho`` within ``tol * rho``."""
    out: dict[str, Any] = {"objects": int(len(rec["n_c"]))}
    for k in ("n_c", "n_s", "ratio"):
        out[f"{k}_mean"], out[f"{k}_std"] = _ms(rec[k])
    r = out["ratio_mean"]
    out["ratio_target"] = rho
    out["ratio_tolerance"] = [rho * (1 - tol), rho * (1 + tol)]
    out["ratio_within_tolerance"] = None if r is None else bool(abs(r - rho) <= tol * rho)
    ok = torch.isfinite(rec["ratio"])
    out["objects_ratio_within_tolerance"] = (
        float((abs(rec["ratio"][ok] - rho) <= tol * rho).double().mean()) if ok.any() else None
    )
    out["fallback_pips_c"] = int((rec["source"] == 1).sum())
    out["fallback_top_c"] = int((rec["source"] == 2).sum())
    out["c_accuracy"] = _ms(rec["c_acc"])[0]
    gt = float(rec["gt_pos"].sum())
    out["c_recall"] = float(rec["c_hit"].sum()) / gt if gt > 0 else None
    stab: dict[str, Any] = {"objects_compared": int(torch.isfinite(rec["eig_sel"]).sum())}
    for k, name in (
        ("eig_sel", "min_eig_selected"),
        ("eig_rand", "min_eig_random"),
        ("loss_sel", "loss_selected"),
        ("loss_rand", "loss_random"),
        ("better", "frac_random_worse"),
    ):
        stab[f"{name}_mean"], stab[f"{name}_std"] = _ms(rec[k])
    out["stability"] = stab
    return out


def _cat_records(recs: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.cat([r[k] for r in recs]) for k in recs[0]}


def run_mechanics(
    run: str | Path,
    data: str | Path | None = None,
    categories: list[str] | None = None,
    cfg: MechanicsConfig | None = None,
) -> dict[str, Any]:
    """Measure the mechanics of the run folder ``run`` (see the module docstring).

    Args:
        run: a ``pipspose train`` run folder (``run_config.json``, ``<cat>/teacher``,
            ``<cat>/pseudo_gt.pt``, ``<cat>/sampler``).
        data: the dataset root; None: the one recorded in ``run_config.json``.
        categories: None: every category of the run.
    Returns:
        A JSON-able dict: ``{"run", "data", "rho", "num_random", "ratio_tolerance",
        "categories": {cat: {"pseudo_gt": {...}, "splits": {"train": {...}, <test
        split>: {...}, "test": {...} (all test objects)}}}}``.
    """

    cfg = cfg or MechanicsConfig()
    run = Path(run)
    rc_path = run / "run_config.json"
    if not rc_path.is_file():
        raise DataFormatError(
            rc_path, "not a run folder (no run_config.json); make one with `pipspose train all`"
        )
    try:
        rcfg = RunConfig.from_dict(json.loads(rc_path.read_text()))
    except (ValueError, TypeError) as err:
        raise DataFormatError(rc_path, f"unreadable run config ({err})") from None
    data_dir = Path(data) if data is not None else Path(rcfg.data)
    cats = list(categories or rcfg.categories)
    result: dict[str, Any] = {
        "run": str(run),
        "data": str(data_dir),
        "rho": rcfg.rho,
        "omega": rcfg.omega,
        "h": rcfg.h,
        "num_random": cfg.num_random,
        "ratio_tolerance": cfg.ratio_tolerance,
        "categories": {},
    }
    gen = torch.Generator().manual_seed(cfg.seed)
    for cat in cats:
        cdir = run / cat
        pgt = load_pseudo_gt(cdir / "pseudo_gt.pt")
        sampler = load_sampler(cdir / "sampler" / "checkpoint.pt")
        train = load_training_set(
            data_dir,
            rcfg.train_split,
            cat,
            rcfg.n_points,
            torch.Generator().manual_seed(rcfg.seed),
            fmt=rcfg.fmt,
            sym_steps=rcfg.sym_steps,
        )  # the same generator as training: the same points
        if list(pgt.meta.get("sources", [])) != list(train.sources):
            raise DataFormatError(
                cdir / "pseudo_gt.pt",
                f"pseudo ground truth is for other objects than {data_dir}/{rcfg.train_split} "
                "(sources differ); pass the --data the run was trained on",
            )
        pos = pgt.labels.sum(-1).double()
        entry: dict[str, Any] = {
            "pseudo_gt": {
                "objects": len(pgt),
                "query_positive_fraction": pgt.meta.get("query_positive_fraction"),
                "voxel_positive_fraction": float(pgt.labels.double().mean()),
                "positive_voxels_per_object_mean": float(pos.mean()),
                "positive_voxels_per_object_std": float(pos.std(unbiased=False)),
                "omega": pgt.meta.get("omega"),
                "omega_mode": pgt.meta.get("omega_mode"),
            },
            "splits": {},
        }
        rec = selection_records(sampler, train, pgt, gen, cfg.num_random, cfg.batch_size)
        entry["splits"]["train"] = summarize_records(rec, rcfg.rho, cfg.ratio_tolerance)
        splits = cfg.splits
        if splits is None and rcfg.fmt == "nocs":
            splits = tuple(s for s in TEST_SPLITS if _has_split(nocs_split_folder, data_dir, s))
        teacher = load_field(cdir / "teacher" / "checkpoint.pt") if splits else None
        test_recs = []
        for split in splits or ():
            diag = None if math.isnan(train.diagonal) else train.diagonal
            ts = load_training_set(
                data_dir,
                split,
                cat,
                rcfg.n_points,
                torch.Generator().manual_seed(rcfg.seed),
                fmt=rcfg.fmt,
                diagonal=diag,
                sym_steps=rcfg.sym_steps,
            )
            assert teacher is not None  # loaded above whenever there are splits
            tpgt = compute_pseudo_gt(
                teacher,
                ts,
                rcfg.sampler.replace(pgt_batch=cfg.batch_size),
                torch.Generator().manual_seed(cfg.seed + 1),
            )
            r = selection_records(sampler, ts, tpgt, gen, cfg.num_random, cfg.batch_size)
            s = summarize_records(r, rcfg.rho, cfg.ratio_tolerance)
            s["pseudo_gt_voxel_positive_fraction"] = float(tpgt.labels.double().mean())
            entry["splits"][split] = s
            test_recs.append(r)
        if test_recs:
            entry["splits"]["test"] = summarize_records(
                _cat_records(test_recs), rcfg.rho, cfg.ratio_tolerance
            )
        result["categories"][cat] = entry
    return result


def _has_split(finder: Any, data_dir: Path, split: str) -> bool:
    try:
        finder(data_dir, split)
    except DataFormatError:
        return False
    return True


def _f(x: float | None, fmt: str = ".2f") -> str:
    return "-" if x is None else format(x, fmt)


def format_mechanics(res: dict[str, Any]) -> str:
    """The result of :func:`run_mechanics` as a small text table."""
    tol = res["ratio_tolerance"]
    lines = []
    for cat, e in res["categories"].items():
        p = e["pseudo_gt"]
        lines.append(
            f"{cat}: pseudo GT positive {_f(p['query_positive_fraction'], '.3f')} of queries, "
            f"{_f(p['voxel_positive_fraction'], '.3f')} of voxels "
            f"({_f(p['positive_voxels_per_object_mean'], '.1f')} +- "
            f"{_f(p['positive_voxels_per_object_std'], '.1f')} per object; "
            f"omega {p['omega']} {p['omega_mode']}, h {res['h']})"
        )
        lines.append(
            f"  {'split':<18}{'obj':>4} {'#P_C':>13} {'#P_S':>12} {'ratio':>6} "
            f"{'rho ' + format(res['rho'], 'g') + ' +-' + format(100 * tol, 'g') + '%':>13} "
            f"{'fallb':>5} {'cmp':>4} {'min-eig P_S/rand':>17} {'loss P_S/rand':>14} {'P_S>rand':>8}"
        )
        for split, s in e["splits"].items():
            st = s["stability"]
            met = s["ratio_within_tolerance"]
            lines.append(
                f"  {split:<18}{s['objects']:>4} "
                f"{_f(s['n_c_mean'], '.1f'):>6} +-{_f(s['n_c_std'], '.1f'):>5} "
                f"{_f(s['n_s_mean'], '.1f'):>5} +-{_f(s['n_s_std'], '.1f'):>5} "
                f"{_f(s['ratio_mean'], '.3f'):>6} {'-' if met is None else ('yes' if met else 'no'):>13} "
                f"{s['fallback_pips_c'] + s['fallback_top_c']:>5} {st['objects_compared']:>4} "
                f"{_f(st['min_eig_selected_mean'], '.3f'):>8}/{_f(st['min_eig_random_mean'], '.3f'):<8} "
                f"{_f(st['loss_selected_mean'], '.3f'):>7}/{_f(st['loss_random_mean'], '.3f'):<6} "
                f"{_f(st['frac_random_worse_mean'], '.2f'):>8}"
            )
    lines.append(
        "ratio = mean #P_S/#P_C; cmp = objects with #P_S >= 3 in the stability comparison; "
        f"rand = mean over {res['num_random']} random subsets of P_C of #P_S points; "
        "loss = Eq. (stability), optimum 2.207; P_S>rand = fraction of subsets less stable"
    )
    return "\n".join(lines)
