"""The ``"sampler"`` training stage: PIPS-C and PIPS-S on the pseudo ground truth, for
the generic trainer (:func:`pipspose.training.trainer.train`).

Loss: ``L = L_PIPS-C + [step >= warmup_steps] * L_PIPS-S`` with Eq. (loss1) the voxel
cross-entropy against the pseudo-GT labels and Eq. (loss2) ``L_PIPS-S = w_sp KL(rho||g)
+ w_st sum_i exp(-lambda_i(C))``, ``C`` the normalised stability matrix of the selected
voxel centres with the teacher's Sigma there (:mod:`pipspose.losses.sampler`).

Schedule (the paper leaves it open): **one joint stage with a PIPS-C warm-up**. For
the first ``warmup_steps`` only PIPS-C learns (PIPS-S' input mask is still noise); then
both losses are optimised together, with the PIPS-S losses stopped at the PIPS-C
features (:attr:`SamplerConfig.detach_c_features`), so this is equivalent to two phases
but needs one checkpoint and one resume path. During warm-up the PIPS-S losses enter
with weight 0 (not dropped) so every parameter has a gradient, which DDP requires.
PIPS-S is trained on the *predicted* PIPS-C mask, as at inference.

Objects with fewer than 3 candidates have no defined stability (a similarity needs
3 points); they are left out of the PIPS-S losses of that step. Objects with fewer than
2 selected points are left out of Eq. (stability) (still in Eq. sparsity, which pushes
their selection up): their normalised C is undefined and its gradient overflows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import torch

from pipspose.errors import DataFormatError, InputError
from pipspose.losses.sampler import (
    sparsity_kl,
    stability_loss,
    stability_matrix,
    voxel_cross_entropy,
)
from pipspose.models.sampler import PipsNet, SamplerConfig, SamplerOutput
from pipspose.training.checkpoint import load_checkpoint
from pipspose.training.data import TrainingSet, pick_indices
from pipspose.training.pseudo_gt import PseudoGT
from pipspose.training.selection import selection_records

__all__ = ["SamplerStage", "SelectionStats", "evaluate_selection", "load_sampler"]

#: Fewest candidates for which an object enters the PIPS-S losses.
MIN_CANDIDATES = 3
#: Fewest selected points for which an object enters Eq. (stability) (below 2 the
#: selection has no spread to normalise by).
MIN_SELECTED = 2


@dataclass
class SamplerStage:
    """PIPS-C + PIPS-S stage (see the module docstring).

    Args:
        cfg: the sampler config; its ``grid_diagonal`` is set from ``data.diagonal``.
        data: the category's training set (points ``(S, N, 3)``).
        pgt: its pseudo ground truth (``S`` objects, same order, same ``h``).
        batch_size: global batch (split over DDP ranks).
        warmup_steps: PIPS-C-only steps before the PIPS-S losses switch on.
        anneal_steps: after warm-up, the Gumbel noise decays linearly from
            ``cfg.noise_scale`` to 0 over this many steps (0: constant noise). Set it to
            the remaining steps so that training ends with the noise-free decisions used
            at inference.
    """

    cfg: SamplerConfig
    data: TrainingSet
    pgt: PseudoGT
    batch_size: int = 8
    warmup_steps: int = 0
    anneal_steps: int = 0
    name: str = "sampler"

    def __post_init__(self) -> None:
        S = len(self.data)
        if len(self.pgt) != S or self.pgt.meta.get("h") != self.cfg.h:
            raise InputError(
                f"pseudo ground truth ({len(self.pgt)} objects, h={self.pgt.meta.get('h')}) "
                f"does not match the training set ({S} objects) and SamplerConfig.h={self.cfg.h}"
            )
        if list(self.pgt.meta.get("sources", [])) != list(self.data.sources):
            raise InputError(
                "pseudo ground truth was made for other objects than this training set "
                "(sources differ); regenerate it"
            )
        if self.batch_size < 1 or self.warmup_steps < 0 or self.anneal_steps < 0:
            raise InputError(
                f"batch_size must be >= 1, warmup_steps and anneal_steps >= 0, got "
                f"{self.batch_size}, {self.warmup_steps}, {self.anneal_steps}"
            )
        diag = 0.0 if math.isnan(self.data.diagonal) else float(self.data.diagonal)
        self.cfg = self.cfg.replace(grid_diagonal=diag)

    def build_model(self) -> torch.nn.Module:
        return PipsNet(self.cfg)

    def batch(self, step: int, generator: torch.Generator, rank: int, world_size: int) -> Any:
        if self.batch_size % world_size != 0:
            raise InputError(
                f"batch_size={self.batch_size} must be divisible by the world size {world_size}"
            )
        idx = pick_indices(len(self.data), self.batch_size, generator)
        share = self.batch_size // world_size
        idx = idx[rank * share : (rank + 1) * share]
        out = self.pgt.index(idx)
        out["points"] = self.data.points[idx]
        out["step"] = torch.tensor(step)
        return out

    def loss_dict(
        self, model: torch.nn.Module, batch: Any, generator: torch.Generator
    ) -> dict[str, torch.Tensor]:
        dev = next(model.parameters()).device
        b = {k: v.to(dev) for k, v in batch.items()}
        step = int(b["step"])
        out: SamplerOutput = model(
            b["points"],
            b["grid_centre"],
            b["grid_side"],
            generator=generator,
            noise_scale=self.noise_at(step),
        )
        losses = pips_losses(self.cfg, out, b, active=step >= self.warmup_steps)
        losses["noise"] = torch.tensor(self.noise_at(step))
        return losses

    def noise_at(self, step: int) -> float:
        """Gumbel noise scale of ``step`` (constant through warm-up, then the linear
        anneal).

        >>> from pipspose.models.sampler import SamplerConfig
        >>> st = SamplerStage.__new__(SamplerStage)
        >>> st.cfg, st.warmup_steps, st.anneal_steps = SamplerConfig(), 10, 20
        >>> st.noise_at(5), st.noise_at(20), st.noise_at(40)
        (1.0, 0.5, 0.0)
        """
        if self.anneal_steps == 0:
            return self.cfg.noise_scale
        frac = (step - self.warmup_steps) / self.anneal_steps
        return self.cfg.noise_scale * min(1.0, max(0.0, 1.0 - frac))

    def config_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "sampler": self.cfg.to_dict(),
            "batch_size": self.batch_size,
            "warmup_steps": self.warmup_steps,
            "anneal_steps": self.anneal_steps,
            "num_objects": len(self.data),
            "category": self.data.category,
            "pseudo_gt": {
                k: self.pgt.meta.get(k) for k in ("h", "omega", "omega_mode", "teacher_step")
            },
        }


def pips_losses(
    cfg: SamplerConfig, out: SamplerOutput, batch: dict[str, torch.Tensor], active: bool = True
) -> dict[str, torch.Tensor]:
    """Eq. (loss1) + Eq. (loss2) for one batch, with diagnostics.

    Args:
        cfg: weights, ``rho``, ``use_pips_c``.
        out: the network output for ``B`` objects.
        batch: ``labels (B, V)``, ``std (B, V, 3)``, ``axes (B, V, 3, 3)``,
            ``stab_points (B, V, 3)`` from the pseudo ground truth.
        active: False during warm-up (PIPS-S losses weighted 0).
    Returns:
        ``loss`` and its parts, ``n_c`` / ``n_s`` (mean points per object),
        ``ratio`` (mean ``n_s / n_c``), ``c_acc`` (voxel accuracy), ``min_eig``.
    """
    cand = out.pos_c
    if cfg.use_pips_c:
        ce = voxel_cross_entropy(out.logits_c, batch["labels"].long(), cfg.pos_weight)
    else:
        ce = 0.0 * out.logits_c.sum()  # no PIPS-C loss, but keep every parameter in the graph
    weights = out.gate_hard * cand.to(out.gate_hard.dtype)
    sparsity = sparsity_kl(out.gate_hard, cand, cfg.rho)  # Eq. (sparsity), (B,)
    n_c = cand.sum(-1).to(weights.dtype)
    n_s = (weights > 0.5).sum(-1).to(weights.dtype)
    # Objects with too few candidates, or fewer than 2 selected points (no spread, so the
    # RMS normalisation divides by ~0 and the gradient w.r.t. the gates is ~1e24, inf
    # after a few layers), get the optimum C = I in place of theirs: they add neither
    # loss nor gradient to Eq. (stability). Their C is computed on all voxels (a
    # well-conditioned stand-in, detached) so that no huge intermediate enters autograd.
    skip = (n_c < MIN_CANDIDATES) | (n_s < MIN_SELECTED)
    safe = torch.where(skip[:, None], torch.ones_like(weights), weights)
    C = stability_matrix(batch["stab_points"], batch["std"], batch["axes"], safe)
    C = torch.where(
        skip[:, None, None], torch.eye(6, dtype=C.dtype, device=C.device).expand_as(C), C
    )
    stability = stability_loss(C)  # Eq. (stability), (B,)
    ok = (n_c >= MIN_CANDIDATES).to(weights.dtype)
    ok_s = (~skip).to(weights.dtype)
    denom = ok.sum().clamp_min(1.0)
    sp = (sparsity * ok).sum() / denom
    st = (stability * ok_s).sum() / ok_s.sum().clamp_min(1.0)
    loss_s = cfg.sparsity_weight * sp + cfg.stability_weight * st  # Eq. (loss2)
    loss = ce + (1.0 if active else 0.0) * loss_s
    with torch.no_grad():
        pred = out.logits_c.argmax(1)
        Cd = torch.nan_to_num(0.5 * (C + C.transpose(-1, -2)).detach())
        lam = torch.linalg.eigvalsh(Cd)[:, 0]
    return {
        "loss": loss,
        "ce": ce.detach(),
        "sparsity": sp.detach(),
        "stability": st.detach(),
        "n_c": n_c.mean().detach(),
        "n_s": n_s.mean().detach(),
        "ratio": ((n_s / n_c.clamp_min(1.0)) * ok).sum().detach() / denom,
        "c_acc": (pred == batch["labels"].long()).to(weights.dtype).mean(),
        "min_eig": ((lam * ok_s).sum() / ok_s.sum().clamp_min(1.0)).detach(),
    }


class SelectionStats(NamedTuple):
    """Result of :func:`evaluate_selection` (means over objects)."""

    n_c: float
    """Mean ``#P_C`` per object."""
    n_s: float
    """Mean ``#P_S`` per object."""
    ratio: float
    """Mean ``#P_S / #P_C`` (the realised sparsity; target ``rho``)."""
    c_accuracy: float
    """Voxel accuracy of PIPS-C against the pseudo ground truth (mean over objects)."""
    c_recall: float
    """Fraction of pseudo-GT positive voxels that PIPS-C predicts positive."""
    min_eig_selected: float
    """Mean smallest eigenvalue of the normalised C of ``P_S``."""
    min_eig_random: float
    """Mean over objects of the mean smallest eigenvalue of random subsets of ``P_C``
    with ``#P_S`` points."""
    frac_better: float
    """Fraction of (object, random subset) pairs where ``P_S`` has the larger minimum
    eigenvalue."""
    objects: int
    """Objects with ``#P_S >= 3`` that entered the eigenvalue comparison."""


@torch.no_grad()
def evaluate_selection(
    model: PipsNet,
    data: TrainingSet,
    pgt: PseudoGT,
    generator: torch.Generator,
    num_random: int = 20,
    batch_size: int = 8,
) -> SelectionStats:
    """Mechanics check of a trained sampler (eval mode, no Gumbel noise): realised
    sparsity and the stability of ``P_S`` against random subsets of ``P_C`` of the
    same size, using the teacher's Sigma from the pseudo ground truth. The means over
    objects of :func:`pipspose.training.selection.selection_records` (one loop for both).
    """
    rec = selection_records(model, data, pgt, generator, num_random, batch_size)

    def mean(x: torch.Tensor) -> float:
        x = x[~torch.isnan(x)]
        return float(x.mean()) if len(x) else float("nan")

    gt_pos = float(rec["gt_pos"].sum())
    return SelectionStats(
        n_c=mean(rec["n_c"]),
        n_s=mean(rec["n_s"]),
        ratio=mean(rec["ratio"]),
        c_accuracy=mean(rec["c_acc"]),
        c_recall=float(rec["c_hit"].sum()) / gt_pos if gt_pos else float("nan"),
        min_eig_selected=mean(rec["eig_sel"]),
        min_eig_random=mean(rec["eig_rand"]),
        frac_better=mean(rec["better"]),
        objects=int((~torch.isnan(rec["eig_sel"])).sum()),
    )


def load_sampler(ckpt_path: str | Path, map_location: str | torch.device = "cpu") -> PipsNet:
    """Rebuild a trained :class:`PipsNet` from a sampler-stage checkpoint (its config
    holds the :class:`SamplerConfig`), in eval mode.

    Raises :class:`DataFormatError` naming the file when it is missing, corrupt, or not
    a sampler checkpoint.
    """
    ck = load_checkpoint(ckpt_path, map_location=map_location)
    stage = ck.config.get("stage", {}) if isinstance(ck.config, dict) else {}
    if not isinstance(stage, dict) or "sampler" not in stage:
        raise DataFormatError(
            ckpt_path,
            f"not a sampler checkpoint (config.stage has keys {sorted(stage) if isinstance(stage, dict) else stage!r}); "
            "it is written by `pipspose train sampler`",
        )
    net = PipsNet(SamplerConfig.from_dict(stage["sampler"]))
    try:
        net.load_state_dict(ck.model)
    except RuntimeError as err:
        raise DataFormatError(
            ckpt_path, f"weights do not fit the recorded SamplerConfig: {str(err)[:200]}"
        ) from None
    return net.eval()
