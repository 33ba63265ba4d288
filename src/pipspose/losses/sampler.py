"""Losses of the PIPS estimation network: the voxel cross-entropy of PIPS-C
(Eq. loss1), and the sparsity (Eq. sparsity) and stability (Eq. stability) losses of
PIPS-S, with the straight-through gate of Eqs. (gating1, gating2).

Normalisation of the stability matrix (the paper leaves it open, DESIGN.md asks for
it): the points are centred at their gate-weighted centroid and divided by their
gate-weighted RMS radius, ``C`` is averaged over the gates (not summed), and then scaled
to trace 6. The loss ``sum_i exp(-lambda_i)`` of a trace-6 matrix is smallest (6/e) when
all six eigenvalues equal 1, and approaches ``1 + 5 exp(-6/5)`` as one eigenvalue goes to
0, so it measures how well *all* six degrees of freedom are constrained, independently of
units and of the number of points, and keeps a useful gradient (``exp(-lambda)`` near
``lambda ~ 1``) instead of vanishing for large raw eigenvalues.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from pipspose.errors import InputError
from pipspose.geometry.rotations import hat


def voxel_cross_entropy(
    logits: torch.Tensor, labels: torch.Tensor, pos_weight: float = 1.0
) -> torch.Tensor:
    """Eq. (loss1): two-class cross-entropy of every voxel, averaged over voxels.

    Args:
        logits: ``(B, 2, V)`` (or ``(B, 2, h, h, h)``) class logits (0 = negative).
        labels: ``(B, V)`` (or ``(B, h, h, h)``) long pseudo ground truth in {0, 1}.
        pos_weight: weight of the positive class (pseudo ground truth is often sparse).
    Returns:
        ``()`` scalar loss.

    >>> voxel_cross_entropy(torch.zeros(1, 2, 4), torch.ones(1, 4, dtype=torch.long))
    tensor(0.6931)
    """
    if (
        logits.shape[1] != 2
        or logits.shape[2:] != labels.shape[1:]
        or logits.shape[0] != labels.shape[0]
    ):
        raise InputError(
            f"logits (B, 2, *V) and labels (B, *V) expected, got {tuple(logits.shape)} and "
            f"{tuple(labels.shape)}"
        )
    w = torch.tensor([1.0, float(pos_weight)], dtype=logits.dtype, device=logits.device)
    return F.cross_entropy(logits, labels.long(), weight=w)


def straight_through_gate(
    logits: torch.Tensor,
    generator: torch.Generator | None = None,
    noise_scale: float = 1.0,
    training: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eqs. (gating1, gating2): ``G_soft = tanh(G(F) + eta)`` with Gumbel noise ``eta``
    (the difference of two Gumbel samples, i.e. logistic noise, as in binary
    Gumbel-softmax), and the hard decision ``G_soft > 0`` in the forward pass with the
    gradient of ``(G_soft + 1) / 2`` in the backward pass.

    Args:
        logits: ``(*)`` gate logits.
        generator: source of the Gumbel noise (used only when ``training``).
    Returns:
        ``(hard, soft)``: ``(*)`` straight-through decisions in {0, 1} and the soft gates
        ``(G_soft + 1) / 2`` in (0, 1).
    """
    if training and noise_scale > 0:
        u = torch.rand(logits.shape, generator=generator, device=logits.device, dtype=logits.dtype)
        u = u.clamp(1e-6, 1 - 1e-6)
        logits = logits + noise_scale * (torch.log(u) - torch.log1p(-u))
    soft = (torch.tanh(logits) + 1) / 2
    hard = (soft > 0.5).to(soft.dtype)
    return hard + soft - soft.detach(), soft


def expected_size_gate(
    logits: torch.Tensor, candidates: torch.Tensor, noise_scale: float
) -> torch.Tensor:
    """The inference-time PIPS-S decision of a gate trained with logistic noise: per
    object the ``k`` candidates with the largest logits, ``k = round(sum sigma(l / s))``
    over the candidates.

    During training a voxel is selected when ``l + s * eta > 0`` (``eta`` logistic), which
    has probability ``sigma(l / s)``; the sparsity loss (Eq. sparsity) drives the
    *expected* selection to ``rho |P_C|``. A gate can meet that with every logit below 0
    and the noise doing the selecting, and then the noiseless threshold ``l > 0`` selects
    nothing (measured: 107 of 120 training objects for one `cpu` sampler, session 5). The
    top-``k`` set keeps the training-time size and the gate's ranking. ``noise_scale = 0``
    (a gate trained without noise) is the threshold ``l > 0``.

    Args:
        logits: ``(B, V)`` gate logits ``G(F)``.
        candidates: ``(B, V)`` bool, ``P_C``.
        noise_scale: the training noise scale ``s`` (``SamplerConfig.noise_scale``).
    Returns:
        ``(B, V)`` bool, a subset of ``candidates``.

    >>> l = torch.tensor([[-2.0, -2.5, -3.0, -1.0, 4.0]])
    >>> c = torch.tensor([[True, True, True, True, False]])
    >>> expected_size_gate(l, c, 1.0).tolist()  # sum sigma = 0.51 over P_C -> k = 1
    [[False, False, False, True, False]]
    >>> expected_size_gate(l, c, 0.0).tolist()  # threshold: no candidate has l > 0
    [[False, False, False, False, False]]
    """
    if logits.shape != candidates.shape or logits.dim() != 2:
        raise InputError(
            f"logits and candidates must both be (B, V), got {tuple(logits.shape)} and "
            f"{tuple(candidates.shape)}"
        )
    if noise_scale < 0:
        raise InputError(f"noise_scale must be >= 0, got {noise_scale}")
    cand = candidates.bool()
    if noise_scale == 0:
        return (logits > 0) & cand
    p = torch.sigmoid(logits / noise_scale) * cand.to(logits.dtype)
    k = torch.round(p.sum(-1)).to(torch.int64)  # (B,)
    masked = logits.masked_fill(~cand, float("-inf"))
    order = masked.argsort(dim=-1, descending=True, stable=True)
    rank = torch.empty_like(order)
    rank.scatter_(-1, order, torch.arange(order.shape[-1], device=order.device).expand_as(order))
    return (rank < k[:, None]) & cand


def sparsity_kl(
    gates: torch.Tensor, candidates: torch.Tensor, rho: float, eps: float = 1e-6
) -> torch.Tensor:
    """Eq. (sparsity): ``KL(rho || g)`` with ``g = #P_S / #P_C`` per object.

    Args:
        gates: ``(B, V)`` gate values in [0, 1] (straight-through, so ``g`` counts the
            hard selection and still has a gradient).
        candidates: ``(B, V)`` bool/float mask of the PIPS-C points ``P_C``.
        rho: target sparsity in (0, 1).
    Returns:
        ``(B,)``.

    >>> float(sparsity_kl(torch.full((1, 10), 0.5), torch.ones(1, 10), 0.5)[0])
    0.0
    """
    if not 0 < rho < 1:
        raise InputError(f"rho must be in (0, 1), got {rho}")
    m = candidates.to(gates.dtype)
    g = (gates * m).sum(-1) / m.sum(-1).clamp_min(1.0)
    g = g.clamp(eps, 1 - eps)
    return rho * torch.log(rho / g) + (1 - rho) * torch.log((1 - rho) / (1 - g))


def stability_matrix(
    points: torch.Tensor,
    std: torch.Tensor,
    axes: torch.Tensor,
    weights: torch.Tensor,
    min_std: float = 1e-4,
) -> torch.Tensor:
    """The 6x6 matrix ``C = sum_p J_p^T J_p`` of Eq. (alignerror5), with
    ``J_p = [-S_p^-1 R_p^T x_p^, S_p^-1 R_p^T]``, gate-weighted and normalised (see the
    module docstring).

    Args:
        points: ``(B, V, 3)`` point coordinates ``x_p``.
        std: ``(B, V, 3)`` diagonal of ``S_p`` (the teacher's standard deviations).
        axes: ``(B, V, 3, 3)`` rotations ``R_p`` of the principal axes.
        weights: ``(B, V)`` gate values (0 = not selected).
    Returns:
        ``(B, 6, 6)`` symmetric positive semi-definite, trace 6 (where any weight > 0).
    """
    B, V = points.shape[:2]
    if points.shape != (B, V, 3) or std.shape != (B, V, 3) or axes.shape != (B, V, 3, 3):
        raise InputError(
            f"points (B, V, 3), std (B, V, 3), axes (B, V, 3, 3) expected, got "
            f"{tuple(points.shape)}, {tuple(std.shape)}, {tuple(axes.shape)}"
        )
    if weights.shape != (B, V):
        raise InputError(f"weights must be (B, V) = {(B, V)}, got {tuple(weights.shape)}")
    w = weights.to(points.dtype)
    wsum = w.sum(-1, keepdim=True).clamp_min(1e-12)  # (B, 1)
    centre = (w[..., None] * points).sum(1) / wsum
    x = points - centre[:, None]
    # clamp before the sqrt: its gradient at 0 (an empty selection) is inf -> NaN
    rms = ((w * (x**2).sum(-1)).sum(-1, keepdim=True) / wsum).clamp_min(1e-24).sqrt()
    x = x / rms[..., None]
    s = std.clamp_min(min_std) / rms[..., None]
    A = axes.transpose(-1, -2) / s[..., None]  # S^-1 R^T, (B, V, 3, 3)
    J = torch.cat([-A @ hat(x), A], dim=-1)  # (B, V, 3, 6)
    C = torch.einsum("bv,bvki,bvkj->bij", w, J, J) / wsum[..., None]
    tr = C.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(1e-12)
    return 6 * C / tr[:, None, None]


def stability_loss(C: torch.Tensor) -> torch.Tensor:
    """Eq. (stability): ``sum_i exp(-lambda_i)`` over the eigenvalues of ``C``.

    Args:
        C: ``(B, 6, 6)`` from :func:`stability_matrix`.
    Returns:
        ``(B,)``.

    >>> float(stability_loss(torch.eye(6, dtype=torch.float64)[None])[0])  # optimum at trace 6
    2.207276647028654
    """
    # sum_i exp(-lambda_i) = tr(expm(-C)) for symmetric C. The matrix exponential has a
    # well-defined gradient where eigenvalues repeat (an empty or tiny selection gives
    # C = 0), which the gradient of ``eigvalsh`` does not (it divides by their gaps).
    S = 0.5 * (C + C.transpose(-1, -2))
    return torch.linalg.matrix_exp(-S).diagonal(dim1=-2, dim2=-1).sum(-1)
