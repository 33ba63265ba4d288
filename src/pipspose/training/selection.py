"""Per-object records of what a trained PIPS sampler selects (realised sparsity, the
stability of ``P_S`` against random subsets of ``P_C`` of the same size), shared by the
sampler stage's end-of-training check
(:func:`pipspose.training.sampler_stage.evaluate_selection`) and the mechanics report
(:mod:`pipspose.analysis.mechanics`)."""

from __future__ import annotations

import torch

from pipspose.errors import InputError
from pipspose.losses.sampler import stability_loss, stability_matrix
from pipspose.models.sampler import PipsNet, select_points
from pipspose.training.data import TrainingSet
from pipspose.training.pseudo_gt import PseudoGT

__all__ = ["random_subset_masks", "selection_records", "subset_stability"]


def subset_stability(
    points: torch.Tensor, std: torch.Tensor, axes: torch.Tensor, mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Smallest eigenvalue of the normalised ``C`` (trace 6, so at most 1) and the
    Eq. (stability) loss of the masked points, as the sampler stage computes them.

    Args:
        points: ``(B, V, 3)`` canonical points; std ``(B, V, 3)`` principal standard
            deviations; axes ``(B, V, 3, 3)`` principal axes (columns).
        mask: ``(B, V)`` bool, the subset.
    Returns:
        ``(min_eig (B,), loss (B,))``; larger ``min_eig`` and smaller ``loss`` (optimum
        ``6/e`` = 2.207) is more stable.
    """
    if mask.shape != points.shape[:2]:
        raise InputError(f"mask must be {tuple(points.shape[:2])}, got {tuple(mask.shape)}")
    C = stability_matrix(points, std, axes, mask.to(points.dtype))
    C = 0.5 * (C + C.transpose(-1, -2))
    return torch.linalg.eigvalsh(C)[:, 0], stability_loss(C)


def random_subset_masks(
    candidates: torch.Tensor, k: int, num: int, generator: torch.Generator
) -> torch.Tensor:
    """``num`` uniformly random subsets of ``k`` of the ``candidates``.

    Args:
        candidates: ``(V,)`` bool.
        k: subset size, ``<= candidates.sum()``.
    Returns:
        ``(num, V)`` bool, each row with exactly ``k`` True, all inside ``candidates``.
    """
    idx = candidates.nonzero()[:, 0]
    if not 0 <= k <= len(idx):
        raise InputError(f"subset size {k} must be in [0, {len(idx)}] (the candidates)")
    masks = torch.zeros(num, candidates.shape[0], dtype=torch.bool, device=candidates.device)
    for r in range(num):
        pick = idx[torch.randperm(len(idx), generator=generator)[:k].to(idx.device)]
        masks[r, pick] = True
    return masks


@torch.no_grad()
def selection_records(
    sampler: PipsNet,
    data: TrainingSet,
    pgt: PseudoGT,
    generator: torch.Generator,
    num_random: int = 20,
    batch_size: int = 8,
) -> dict[str, torch.Tensor]:
    """Per-object measurements of a sampler on ``S`` objects with their pseudo GT.

    Returns:
        ``(S,)`` tensors: ``n_c``, ``n_s`` (#P_C, #P_S), ``ratio`` (NaN where #P_C = 0),
        ``source`` (0: P_S used, 1: fell back to P_C, 2: to the top voxels),
        ``c_acc`` (voxel accuracy of PIPS-C against the pseudo GT), ``c_hit`` /
        ``gt_pos`` (true positives / pseudo-GT positives), and, NaN where #P_S < 3,
        ``eig_sel`` / ``loss_sel`` of P_S, ``eig_rand`` / ``loss_rand`` (means over
        ``num_random`` random subsets of P_C of #P_S points) and ``better`` (fraction of
        those subsets with a smaller min eigenvalue than P_S).
    """
    was = sampler.training
    sampler.eval()
    dev = next(sampler.parameters()).device
    code = {"pips_s": 0, "pips_c": 1, "top_c": 2}
    rec: dict[str, list[float]] = {
        k: []
        for k in (
            "n_c",
            "n_s",
            "source",
            "c_acc",
            "c_hit",
            "gt_pos",
            "eig_sel",
            "loss_sel",
            "eig_rand",
            "loss_rand",
            "better",
        )
    }
    nan = float("nan")
    for a in range(0, len(data), batch_size):
        idx = torch.arange(a, min(a + batch_size, len(data)))
        b = {k: v.to(dev) for k, v in pgt.index(idx).items()}
        out = sampler(data.points[idx].to(dev), b["grid_centre"], b["grid_side"])
        ps = out.pos_c & (out.gate_hard > 0.5)
        lab = b["labels"].bool()
        rec["n_c"] += out.pos_c.sum(-1).tolist()
        rec["n_s"] += ps.sum(-1).tolist()
        rec["source"] += [code[s.source] for s in select_points(out)]
        rec["c_acc"] += (out.pos_c == lab).float().mean(-1).tolist()
        rec["c_hit"] += (out.pos_c & lab).sum(-1).tolist()
        rec["gt_pos"] += lab.sum(-1).tolist()
        for i in range(len(idx)):
            k = int(ps[i].sum())
            if k < 3:  # no defined stability below 3 points (as in training)
                for key in ("eig_sel", "loss_sel", "eig_rand", "loss_rand", "better"):
                    rec[key].append(nan)
                continue
            one = slice(i, i + 1)
            e_sel, l_sel = subset_stability(
                b["stab_points"][one], b["std"][one], b["axes"][one], ps[one]
            )
            masks = random_subset_masks(out.pos_c[i], k, num_random, generator)
            e_rnd, l_rnd = subset_stability(
                b["stab_points"][i].expand(num_random, -1, -1),
                b["std"][i].expand(num_random, -1, -1),
                b["axes"][i].expand(num_random, -1, -1, -1),
                masks,
            )
            rec["eig_sel"].append(float(e_sel))
            rec["loss_sel"].append(float(l_sel))
            rec["eig_rand"].append(float(e_rnd.mean()))
            rec["loss_rand"].append(float(l_rnd.mean()))
            rec["better"].append(float((e_sel > e_rnd).float().mean()))
    sampler.train(was)
    t = {k: torch.tensor(v, dtype=torch.float64) for k, v in rec.items()}
    t["ratio"] = torch.where(t["n_c"] > 0, t["n_s"] / t["n_c"].clamp_min(1), torch.nan)
    return t
