"""Similarity transforms and their least-squares fits.

A similarity maps canonical (object) coordinates to the camera frame,
``x_cam = s * R @ x_obj + t`` (see :mod:`pipspose.geometry`). This module holds the
transform itself (:class:`SimilarityTransform`), the closed-form weighted fit of
Umeyama (1991) (:func:`umeyama`) and the uncertainty-aware Gauss-Newton refinement the
paper's pose fit ends with (:func:`anisotropic_refine`, Sec. "Training and Inference":
"a modified Umeyama algorithm considering the anisotropic uncertainty").

Degeneracy tolerance, used everywhere below: with ``eps`` the machine epsilon of the
dtype and ``tol = 100 * eps`` (float64: 2.2e-14, float32: 1.2e-5), a weighted point set
is *degenerate* (collinear or coincident) when the second-largest eigenvalue of its
weighted centred covariance is ``<= tol *`` the largest, or when the largest is
``<= tol**2 *`` its weighted mean squared norm (all points in one place, to rounding).
The same test is applied to the singular values of the ``dst``-``src`` cross-covariance,
whose rank >= 2 is what makes the rotation unique (Umeyama 1991, Lemma).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from pipspose.errors import DegenerateInputError, InputError
from pipspose.geometry.rotations import axis_angle_to_matrix

__all__ = [
    "AnisotropicFit",
    "SimilarityTransform",
    "anisotropic_refine",
    "degeneracy_tolerance",
    "similarity_from_matrix",
    "umeyama",
    "umeyama_batched",
]


class SimilarityTransform(NamedTuple):
    """``x -> s * R @ x + t``, batched over ``*``.

    Attributes:
        R: ``(*, 3, 3)`` rotation matrices.
        t: ``(*, 3)`` translations (metres when the target is the camera frame).
        s: ``(*)`` positive scales.

    >>> T = SimilarityTransform(torch.eye(3), torch.ones(3), torch.tensor(2.0))
    >>> T.apply(torch.tensor([[1.0, 0.0, 0.0]]))
    tensor([[3., 1., 1.]])
    """

    R: torch.Tensor
    t: torch.Tensor
    s: torch.Tensor

    def apply(self, x: torch.Tensor) -> torch.Tensor:
        """Map points: ``(*, N, 3) -> (*, N, 3)``, ``s R x + t`` for every point."""
        if not isinstance(x, torch.Tensor) or x.dim() < 2 or x.shape[-1] != 3:
            got = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise InputError(f"x must be a torch.Tensor of shape (*, N, 3), got {got}")
        return self.s[..., None, None] * (x @ self.R.transpose(-1, -2)) + self.t[..., None, :]

    def inverse(self) -> SimilarityTransform:
        """The inverse similarity, ``x -> R^T (x - t) / s``.

        >>> T = SimilarityTransform(torch.eye(3), torch.ones(3), torch.tensor(2.0))
        >>> T.inverse().apply(T.apply(torch.zeros(1, 3)))
        tensor([[0., 0., 0.]])
        """
        Rt = self.R.transpose(-1, -2)
        return SimilarityTransform(
            Rt, -(Rt @ self.t[..., None])[..., 0] / self.s[..., None], 1 / self.s
        )

    def matrix(self) -> torch.Tensor:
        """Homogeneous ``(*, 4, 4)`` matrix ``[[s R, t], [0, 0, 0, 1]]``."""
        top = torch.cat([self.s[..., None, None] * self.R, self.t[..., :, None]], dim=-1)
        bottom = torch.zeros(*top.shape[:-2], 1, 4, dtype=top.dtype, device=top.device)
        bottom[..., 0, 3] = 1
        return torch.cat([top, bottom], dim=-2)


def similarity_from_matrix(M: torch.Tensor) -> SimilarityTransform:
    """Split a homogeneous ``[[s R, t], [0, 1]]`` matrix, with ``s = cbrt(det(s R))``.

    Args:
        M: ``(*, 4, 4)``; its upper-left block must be a positive multiple of a rotation
            (orthogonality checked to ``1e-3`` in float32, ``1e-8`` in float64).
    Returns:
        :class:`SimilarityTransform` with batch shape ``*``.

    >>> similarity_from_matrix(torch.diag(torch.tensor([2.0, 2.0, 2.0, 1.0]))).s
    tensor(2.)
    """
    if not isinstance(M, torch.Tensor) or M.dim() < 2 or tuple(M.shape[-2:]) != (4, 4):
        got = tuple(M.shape) if isinstance(M, torch.Tensor) else type(M).__name__
        raise InputError(f"M must be a torch.Tensor of shape (*, 4, 4), got {got}")
    if not bool(torch.isfinite(M).all()):
        raise InputError("M contains NaN or inf")
    tol = 1e-8 if M.dtype == torch.float64 else 1e-3
    last = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=M.dtype, device=M.device)
    if bool(((M[..., 3, :] - last).abs() > tol).any()):
        raise InputError(
            f"M's last row must be (0, 0, 0, 1), got e.g. {M[..., 3, :].reshape(-1, 4)[0].tolist()}"
        )
    A = M[..., :3, :3]
    det = torch.linalg.det(A)
    if bool((det <= 0).any()):
        raise InputError(
            f"M's 3x3 block must have det > 0 (a scaled rotation), got det {det.min().item():.3g}"
        )
    s = det.sign() * det.abs().pow(1.0 / 3.0)
    R = A / s[..., None, None]
    eye = torch.eye(3, dtype=M.dtype, device=M.device)
    err = (R.transpose(-1, -2) @ R - eye).abs().amax(dim=(-1, -2))
    if bool((err > tol).any()):
        raise InputError(
            f"M's 3x3 block is not a scaled rotation: |R^T R - I| = {err.max().item():.3g} "
            f"> {tol:g}"
        )
    return SimilarityTransform(R, M[..., :3, 3], s)


def _as_tensor(x: object, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise InputError(
            f"{name} must be a torch.Tensor, got {type(x).__name__} "
            "(convert numpy arrays explicitly with torch.from_numpy)"
        )
    if not x.is_floating_point():
        raise InputError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
    if not bool(torch.isfinite(x).all()):
        raise InputError(f"{name} contains NaN or inf ({int((~torch.isfinite(x)).sum())} entries)")
    return x


def _check_pairs(
    src: object, dst: object, weights: object | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Validate ``src``/``dst`` ``(*, N, 3)`` and optional ``weights`` ``(*, N)``."""
    src_t = _as_tensor(src, "src")
    dst_t = _as_tensor(dst, "dst")
    if src_t.dim() < 2 or src_t.shape[-1] != 3:
        raise InputError(f"src must have shape (*, N, 3), got {tuple(src_t.shape)}")
    if dst_t.shape != src_t.shape:
        raise InputError(
            f"dst must have the same shape as src {tuple(src_t.shape)}, got {tuple(dst_t.shape)}"
        )
    if dst_t.dtype != src_t.dtype or dst_t.device != src_t.device:
        raise InputError(
            f"src and dst must share dtype and device, got {src_t.dtype}/{src_t.device} "
            f"and {dst_t.dtype}/{dst_t.device}"
        )
    if src_t.shape[-2] < 3:
        raise DegenerateInputError(
            f"a similarity fit needs N >= 3 points, got src of shape {tuple(src_t.shape)}"
        )
    if weights is None:
        return src_t, dst_t, None
    w = _as_tensor(weights, "weights")
    if w.shape != src_t.shape[:-1]:
        raise InputError(
            f"weights must have shape {tuple(src_t.shape[:-1])} (src's without the last), "
            f"got {tuple(w.shape)}"
        )
    if bool((w < 0).any()):
        raise InputError(f"weights must be >= 0, got min {w.min().item():.3g}")
    return src_t, dst_t, w.to(src_t.dtype)


def degeneracy_tolerance(dtype: torch.dtype) -> float:
    """The relative tolerance ``100 * eps`` of the module docstring for ``dtype``.

    >>> degeneracy_tolerance(torch.float32) > degeneracy_tolerance(torch.float64)
    True
    """
    return 100 * torch.finfo(dtype).eps


class _Fit(NamedTuple):
    transform: SimilarityTransform
    src_degenerate: torch.Tensor  # (*) bool
    cross_degenerate: torch.Tensor  # (*) bool
    spread_ratio: torch.Tensor  # (*) lambda_2 / lambda_1 of the src covariance


def umeyama_batched(
    src: torch.Tensor, dst: torch.Tensor, w: torch.Tensor, with_scale: bool
) -> _Fit:
    """Closed-form fit with degeneracy flags instead of errors (RANSAC needs both).

    ``src``, ``dst``: ``(*, N, 3)``; ``w`` is ``(*, N)``, non-negative with a positive sum along the last axis.
    """
    w = w / w.sum(-1, keepdim=True)
    mu_s = (w[..., None] * src).sum(-2)
    mu_d = (w[..., None] * dst).sum(-2)
    xs = src - mu_s[..., None, :]
    xd = dst - mu_d[..., None, :]
    wxs = w[..., None] * xs
    cov_ss = wxs.transpose(-1, -2) @ xs
    # Umeyama (1991) Eq. (38): Sigma_xy = sum_i w_i (y_i - mu_y)(x_i - mu_x)^T.
    sigma = xd.transpose(-1, -2) @ wxs
    U, D, Vh = torch.linalg.svd(sigma)
    # Reflection fix, Umeyama Eq. (39)/(43): flip the last axis when det(U) det(V) < 0.
    d = torch.linalg.det(U) * torch.linalg.det(Vh)
    signs = torch.ones_like(D)
    signs[..., 2] = torch.where(d < 0, -1.0, 1.0).to(D.dtype)
    R = (U * signs[..., None, :]) @ Vh
    var_s = cov_ss.diagonal(dim1=-2, dim2=-1).sum(-1)
    if with_scale:
        s = (D * signs).sum(-1) / var_s.clamp_min(torch.finfo(src.dtype).tiny)  # Eq. (42)
    else:
        s = torch.ones_like(var_s)
    t = mu_d - s[..., None] * (R @ mu_s[..., None])[..., 0]  # Eq. (41)

    with torch.no_grad():
        tol = degeneracy_tolerance(src.dtype)
        lam = torch.linalg.eigvalsh(cov_ss.detach())  # ascending
        ms_src = (w * (src.detach() ** 2).sum(-1)).sum(-1)
        ms_dst = (w * (dst.detach() ** 2).sum(-1)).sum(-1)
        spread = lam[..., 1] / lam[..., 2].clamp_min(torch.finfo(src.dtype).tiny)
        src_deg = (lam[..., 1] <= tol * lam[..., 2]) | (lam[..., 2] <= tol**2 * ms_src)
        Dd = D.detach()
        cross_floor = tol * (lam[..., 2].clamp_min(0) * ms_dst).sqrt()
        cross_deg = (Dd[..., 1] <= tol * Dd[..., 0]) | (Dd[..., 0] <= cross_floor)
    return _Fit(SimilarityTransform(R, t, s), src_deg, cross_deg, spread)


def umeyama(
    src: torch.Tensor,
    dst: torch.Tensor,
    weights: torch.Tensor | None = None,
    with_scale: bool = True,
) -> SimilarityTransform:
    """Weighted least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991).

    Minimises ``sum_i w_i |dst_i - (s R src_i + t)|^2`` in closed form, with the
    reflection fix, so ``R`` is always a proper rotation. Differentiable wherever the
    singular values of the cross-covariance are distinct.

    Args:
        src: ``(*, N, 3)`` source points (e.g. canonical coordinates).
        dst: ``(*, N, 3)`` target points (e.g. camera-frame points, metres).
        weights: ``(*, N)``, ``>= 0``, normalised internally; ``None`` = uniform. At
            least 3 points per problem need a positive weight.
        with_scale: fit ``s``; otherwise ``s = 1``.
    Returns:
        :class:`SimilarityTransform` with batch shape ``*``.
    Raises:
        InputError: non-tensors, NaN/inf, mismatched shapes, negative weights.
        DegenerateInputError: fewer than 3 (positively weighted) points, or ``src`` or
            the cross-covariance of rank < 2 (tolerance in the module docstring).

    >>> src = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> T = umeyama(src, 2 * src + 1)
    >>> round(float(T.s), 4), T.t.round(decimals=4).tolist()
    (2.0, [1.0, 1.0, 1.0])
    """
    src, dst, w = _check_pairs(src, dst, weights)
    if w is None:
        w = torch.ones(src.shape[:-1], dtype=src.dtype, device=src.device)
    npos = (w > 0).sum(-1)
    if bool((npos < 3).any()):
        idx = tuple(torch.nonzero(npos < 3)[0].tolist())
        raise DegenerateInputError(
            f"weights: a similarity fit needs >= 3 points with positive weight, problem "
            f"{idx} has {int(npos[idx])}"
        )
    fit = umeyama_batched(src, dst, w, with_scale)
    if bool(fit.src_degenerate.any()):
        idx = tuple(torch.nonzero(fit.src_degenerate)[0].tolist())
        raise DegenerateInputError(
            f"src points are collinear or coincident (problem {idx}: spread ratio "
            f"lambda2/lambda1 = {float(fit.spread_ratio[idx]):.3g} <= tolerance "
            f"{degeneracy_tolerance(src.dtype):.3g}); the rotation is not determined"
        )
    if bool(fit.cross_degenerate.any()):
        idx = tuple(torch.nonzero(fit.cross_degenerate)[0].tolist())
        raise DegenerateInputError(
            f"dst points are collinear or coincident (problem {idx}): the dst-src "
            "cross-covariance has rank < 2, so the rotation is not determined"
        )
    return fit.transform


class AnisotropicFit(NamedTuple):
    """Result of :func:`anisotropic_refine`.

    The 7 parameters, in this order everywhere: a left rotation increment ``dr`` (axis-
    angle, radians; ``R <- exp(dr^) R``), a translation increment ``dt`` (units of
    ``dst``, metres), and a log-scale increment ``ds`` (``s <- s * exp(ds)``).

    Attributes:
        transform: the refined :class:`SimilarityTransform`, batch shape ``*``.
        normal_matrix: ``(*, 7, 7)`` Gauss-Newton normal matrix ``J^T W J`` at the
            solution, the information matrix; its rotation-translation block plays the
            role of the paper's stability matrix ``C`` (Eq. (alignerror5)), here for the
            camera-frame left perturbation of the fitted pose.
        covariance: ``(*, 7, 7)`` its inverse, the parameter covariance; the
            ``[:6, :6]`` block is the pose (rotation, translation) covariance.
        cost: ``(*)`` the weighted cost at the solution.
        cost_init: ``(*)`` the same cost at ``init`` (always ``>= cost``).
    """

    transform: SimilarityTransform
    normal_matrix: torch.Tensor
    covariance: torch.Tensor
    cost: torch.Tensor
    cost_init: torch.Tensor


def _inverse_spd3(A: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of symmetric ``(*, 3, 3)`` matrices by the adjugate, and whether each is
    positive definite (Sylvester: all leading minors > 0). Elementwise, so it is far
    faster than batched LAPACK calls on millions of 3x3 matrices."""
    a, b, c = A[..., 0, 0], A[..., 0, 1], A[..., 0, 2]
    d, e, f = A[..., 1, 1], A[..., 1, 2], A[..., 2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    ok = (a > 0) & (c22 > 0) & (det > 0)
    adj = torch.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22], dim=-1)
    inv = adj.reshape(*A.shape) / torch.where(ok, det, torch.ones_like(det))[..., None, None]
    return inv, ok


def _information(cov: torch.Tensor, w: torch.Tensor, eps: float) -> torch.Tensor:
    """``(Sigma_i + eps * v * I)^{-1}`` with ``v`` = max(own, mean) variance per axis,
    the mean taken over the points with positive weight ``w`` ``(*, N)``."""
    cov = 0.5 * (cov + cov.transpose(-1, -2))
    var = cov.diagonal(dim1=-2, dim2=-1).sum(-1) / 3  # (*, N)
    if bool((cov.flatten(-3).abs().amax(-1) == 0).any()):
        raise DegenerateInputError("cov is zero for every point of a problem; nothing to weight")
    # A non-PSD input can have a negative mean variance; the PD test below rejects it.
    used = (w > 0).to(var.dtype)
    mean_var = (var.clamp_min(0) * used).sum(-1, keepdim=True) / used.sum(
        -1, keepdim=True
    ).clamp_min(1)
    mean_var = mean_var.clamp_min(torch.finfo(cov.dtype).tiny)
    ridge = eps * torch.maximum(var, mean_var)
    eye = torch.eye(3, dtype=cov.dtype, device=cov.device)
    P, ok = _inverse_spd3(cov + ridge[..., None, None] * eye)
    if not bool(ok.all()):
        idx = tuple(torch.nonzero(~ok)[0].tolist())
        raise InputError(
            f"cov{list(idx)} is not positive semi-definite (eigenvalues "
            f"{torch.linalg.eigvalsh(cov[idx]).tolist()})"
        )
    return P


def _canonical_residual(
    src: torch.Tensor, dst: torch.Tensor, T: SimilarityTransform
) -> tuple[torch.Tensor, torch.Tensor]:
    """``e_i = src_i - q_i`` with ``q_i = R^T (dst_i - t) / s``, both canonical frame."""
    q = ((dst - T.t[..., None, :]) @ T.R) / T.s[..., None, None]
    return src - q, q


def _quad(P: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
    """``e_i^T P_i e_i``: ``(*, N, 3, 3), (*, N, 3) -> (*, N)``."""
    return ((P * e[..., None, :]).sum(-1) * e).sum(-1)


def _cost(
    src: torch.Tensor, dst: torch.Tensor, P: torch.Tensor, w: torch.Tensor, T: SimilarityTransform
) -> torch.Tensor:
    e, _ = _canonical_residual(src, dst, T)
    return (w * _quad(P, e)).sum(-1)


def _normal_equations(
    src: torch.Tensor, dst: torch.Tensor, P: torch.Tensor, w: torch.Tensor, T: SimilarityTransform
) -> tuple[torch.Tensor, torch.Tensor]:
    """``H = sum_i w_i J_i^T P_i J_i`` ``(*, 7, 7)`` and ``g = sum_i w_i J_i^T P_i e_i``."""
    e, q = _canonical_residual(src, dst, T)
    # d e_i / d(dr, dt, ds) = (1/s) R^T [-y_i^, I, y_i] with y_i = dst_i - t: the
    # canonical-frame form of the paper's Jacobian [-x^  I] (derivation after
    # Eq. (alignerror3)), plus the scale column. Since R^T y^ = (R^T y)^ R^T it factors
    # as M_i G with M_i = [-q_i^, I / s, q_i] and G = diag(R^T, R^T, 1) per problem.
    # The blocks of sum M^T P M are written with cross products (q^ X = q x columns of
    # X, X q^ = rows of X x q), so the per-point work is elementwise on (*, N, 3, 3).
    inv_s = (1 / T.s)[..., None, None]
    wP = w[..., None, None] * P
    Pq = (wP * q[..., None, :]).sum(-1)  # (*, N, 3)
    Pe = (wP * e[..., None, :]).sum(-1)
    qc = q[..., :, None].expand(wP.shape)  # q along the column index
    qP = torch.linalg.cross(qc, wP, dim=-2)  # q^ P
    qPq = torch.linalg.cross(qP, q[..., None, :].expand(wP.shape), dim=-1)  # q^ P q^
    Hm = torch.zeros(*T.s.shape, 7, 7, dtype=src.dtype, device=src.device)
    Hm[..., :3, :3] = -qPq.sum(-3)  # (-q^)^T P (-q^) = -q^ P q^
    Hm[..., :3, 3:6] = qP.sum(-3) * inv_s  # (-q^)^T P / s = q^ P / s
    Hm[..., :3, 6] = torch.linalg.cross(q, Pq, dim=-1).sum(-2)  # q^ P q
    Hm[..., 3:6, 3:6] = wP.sum(-3) * inv_s**2
    Hm[..., 3:6, 6] = Pq.sum(-2) * inv_s[..., 0]
    Hm[..., 6, 6] = (q * Pq).sum((-2, -1))
    Hm = torch.triu(Hm) + torch.triu(Hm, diagonal=1).transpose(-1, -2)
    gm = torch.cat(
        [
            torch.linalg.cross(q, Pe, dim=-1).sum(-2),
            Pe.sum(-2) * inv_s[..., 0],
            (q * Pe).sum((-2, -1))[..., None],
        ],
        dim=-1,
    )
    G = torch.zeros_like(Hm)
    Rt = T.R.transpose(-1, -2)
    G[..., :3, :3] = Rt
    G[..., 3:6, 3:6] = Rt
    G[..., 6, 6] = 1
    H = G.transpose(-1, -2) @ Hm @ G
    g = (G.transpose(-1, -2) @ gm[..., None])[..., 0]
    return 0.5 * (H + H.transpose(-1, -2)), g


def _retract(T: SimilarityTransform, delta: torch.Tensor) -> SimilarityTransform:
    R = axis_angle_to_matrix(delta[..., :3]) @ T.R
    return SimilarityTransform(R, T.t + delta[..., 3:6], T.s * torch.exp(delta[..., 6]))


def _clip_step(
    delta: torch.Tensor, max_angle: float = 0.5, max_log_scale: float = 0.5
) -> torch.Tensor:
    """Shrink a step so that it turns by <= ``max_angle`` rad and scales by <= e^0.5.

    Far from the optimum the cost falls monotonically towards ``s -> inf`` (every
    canonical residual tends to ``src_i`` minus its mean), and an undamped Gauss-Newton
    step can jump there in one go; the bound keeps each step local.
    """
    ang = delta[..., :3].norm(dim=-1)
    ls = delta[..., 6].abs()
    big = torch.finfo(delta.dtype).max
    f = torch.minimum(max_angle / ang.clamp_min(1 / big), max_log_scale / ls.clamp_min(1 / big))
    return delta * f.clamp(max=1.0)[..., None]


def _select(
    mask: torch.Tensor, a: SimilarityTransform, b: SimilarityTransform
) -> SimilarityTransform:
    return SimilarityTransform(
        torch.where(mask[..., None, None], a.R, b.R),
        torch.where(mask[..., None], a.t, b.t),
        torch.where(mask, a.s, b.s),
    )


def _check_init(init: object, batch: tuple[int, ...]) -> SimilarityTransform:
    if not isinstance(init, SimilarityTransform):
        raise InputError(f"init must be a SimilarityTransform, got {type(init).__name__}")
    for name, x, shape in (
        ("R", init.R, (*batch, 3, 3)),
        ("t", init.t, (*batch, 3)),
        ("s", init.s, batch),
    ):
        _as_tensor(x, f"init.{name}")
        if tuple(x.shape) != shape:
            raise InputError(f"init.{name} must have shape {shape}, got {tuple(x.shape)}")
    if bool((init.s <= 0).any()):
        raise InputError(f"init.s must be > 0, got min {init.s.min().item():.3g}")
    return init


def anisotropic_refine(
    src: torch.Tensor,
    dst: torch.Tensor,
    cov: torch.Tensor,
    init: SimilarityTransform,
    iters: int = 5,
    weights: torch.Tensor | None = None,
    with_scale: bool = True,
    eps: float | None = None,
) -> AnisotropicFit:
    """Refine a similarity under per-point anisotropic uncertainty of ``src``.

    Minimises ``sum_i w_i r_i^T (s^2 R Sigma_i R^T)^{-1} r_i`` with
    ``r_i = dst_i - (s R src_i + t)``, i.e. the Mahalanobis norm of the canonical-frame
    error ``R^T r_i / s`` under ``Sigma_i``: the negative log-likelihood when the
    canonical coordinates ``src`` carry Gaussian noise ``N(0, Sigma_i)`` (the implicit
    field's uncertainty head, Eq. (adv2)). Levenberg-Marquardt-damped Gauss-Newton on
    ``(dr, dt, ds)`` (order in :class:`AnisotropicFit`); a step is taken only if the
    cost does not increase, so the result is never worse than ``init``, and each step
    turns by at most 0.5 rad and scales by at most ``e^0.5``. The cost is only
    meaningful near the optimum (far away it decreases towards ``s -> inf``): start
    from a reasonable ``init`` (:func:`umeyama` or RANSAC).

    Args:
        src: ``(*, N, 3)`` canonical coordinates.
        dst: ``(*, N, 3)`` camera-frame points.
        cov: ``(*, N, 3, 3)`` covariance of each ``src_i`` (canonical frame), symmetric
            positive semi-definite. Regularised as ``Sigma_i + eps * max(v_i, mean v) I``
            with ``v_i = tr(Sigma_i) / 3`` (mean over positively weighted points): no point gets more than ``1 / eps`` times the
            weight of an average one, and singular ``Sigma_i`` are safe.
        init: starting transform, batch shape ``*`` (e.g. from :func:`umeyama`).
        iters: Gauss-Newton iterations (each backtracks up to 10 damping levels).
        weights: ``(*, N)`` ``>= 0`` multipliers of each point's term (``0`` drops a
            point); not normalised, so 0/1 masks keep the covariance calibrated.
        with_scale: refine ``s``; otherwise ``s`` stays at ``init.s`` and the scale row
            and column of ``covariance`` are zero.
        eps: relative regulariser of ``cov`` (see above); ``None``: ``1e-6`` in
            float64, ``1e-3`` in lower precision (where a condition number of ``1e6``
            would leave no correct digit in the inverse).
    Returns:
        :class:`AnisotropicFit`.

    >>> src = torch.randn(20, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    >>> cov = torch.eye(3, dtype=torch.float64).expand(20, 3, 3) * 1e-4
    >>> fit = anisotropic_refine(src, 2 * src + 1, cov, umeyama(src, 2 * src + 1))
    >>> fit.covariance.shape, bool(fit.cost <= fit.cost_init)
    (torch.Size([7, 7]), True)
    """
    src, dst, w = _check_pairs(src, dst, weights)
    cov = _as_tensor(cov, "cov")
    if tuple(cov.shape) != (*src.shape, 3):
        raise InputError(f"cov must have shape {(*src.shape, 3)}, got {tuple(cov.shape)}")
    if cov.device != src.device:
        raise InputError(f"cov must be on src's device {src.device}, got {cov.device}")
    if iters < 0:
        raise InputError(f"iters must be >= 0, got {iters}")
    if eps is None:
        eps = 1e-6 if src.dtype == torch.float64 else 1e-3
    if not eps > 0:
        raise InputError(f"eps must be > 0, got {eps}")
    T = _check_init(init, tuple(src.shape[:-2]))
    if w is None:
        w = torch.ones(src.shape[:-1], dtype=src.dtype, device=src.device)
    P = _information(cov.to(src.dtype), w, eps)
    cost = _cost(src, dst, P, w, T)
    cost_init = cost
    lam = torch.full_like(cost, 1e-3)
    tol = degeneracy_tolerance(src.dtype)
    keep = torch.ones(7, dtype=src.dtype, device=src.device)
    if not with_scale:
        keep[6] = 0
    # Freezing a parameter: zero its row/column and put 1 on the diagonal, so the solve
    # returns 0 for it and leaves the others as if it did not exist.
    frozen = torch.diag(1 - keep)
    for _ in range(iters):
        H, g = _normal_equations(src, dst, P, w, T)
        H = H * keep[:, None] * keep[None, :] + frozen
        g = g * keep
        pending = torch.ones_like(cost, dtype=torch.bool)
        for _ in range(10):
            damp = torch.diag_embed(H.diagonal(dim1=-2, dim2=-1) * lam[..., None])
            sol, info = torch.linalg.solve_ex(H + damp, -g[..., None])
            delta = sol[..., 0]
            # Converged: the quadratic model promises less than 100 eps of the cost, which
            # round-off can no longer confirm; stop retrying those problems.
            model_gain = -(g * delta).sum(-1) - 0.5 * (delta * (H @ sol)[..., 0]).sum(-1)
            pending = pending & ~((info == 0) & (model_gain <= tol * cost))
            cand = _retract(T, _clip_step(delta))
            c_new = _cost(src, dst, P, w, cand)
            # A failed solve or a NaN cost (compares False) is a rejected step.
            accept = pending & (info == 0) & (c_new <= cost)
            T = _select(accept, cand, T)
            cost = torch.where(accept, c_new, cost)
            lam = torch.where(
                accept, (lam * 0.1).clamp_min(1e-9), torch.where(pending, lam * 10, lam)
            )
            pending = pending & ~accept
            if not bool(pending.any()):
                break
    H, _ = _normal_equations(src, dst, P, w, T)
    Hk = H * keep[:, None] * keep[None, :] + frozen
    inv, info = torch.linalg.inv_ex(Hk)
    # Singular to working precision, judged on the unit-free (diagonally scaled) matrix
    # since radians, metres and log-scale are not commensurable.
    d = Hk.diagonal(dim1=-2, dim2=-1).clamp_min(torch.finfo(Hk.dtype).tiny).rsqrt()
    eig = torch.linalg.eigvalsh(Hk * d[..., :, None] * d[..., None, :])
    bad = (info != 0) | ~torch.isfinite(inv).flatten(-2).all(-1)
    bad |= eig[..., 0] <= degeneracy_tolerance(Hk.dtype) * eig[..., -1]
    if bool(bad.any()):
        idx = tuple(torch.nonzero(bad)[0].tolist())
        raise DegenerateInputError(
            f"anisotropic_refine: the normal matrix is singular at the solution of problem "
            f"{idx} (s = {float(T.s[idx]):.3g}, init.s = {float(init.s[idx]):.3g}); the pose "
            "is not determined, usually because init was far from the optimum"
        )
    covariance = inv * keep[:, None] * keep[None, :]
    covariance = 0.5 * (covariance + covariance.transpose(-1, -2))
    return AnisotropicFit(T, H, covariance, cost, cost_init)
