"""Equivariance checks that tests (and users) import.

``f`` is run on the inputs and on rotated inputs; its outputs on the rotated inputs are
compared with the rotated outputs, ``f(g x) == g f(x)``. Three kinds of tensor are
understood:

* ``"points"``: ``(B, N, 3)`` positions, ``p -> p R^T (+ t)``;
* ``"vectors"``: vector-neuron features ``(B, C, 3, *)``, rotated along dim 2 and never
  translated;
* ``"scalars"``: invariant tensors, left alone (also the kind for weights and indices
  passed to a functional core).

Transforms are always applied in float64, so the measured error is the function's and
not the check's; ``f`` itself runs in ``dtype`` (float64 by default). An ``nn.Module`` is
deep-copied and cast, so the caller's module keeps its dtype and its buffers (batch-norm
running statistics) are not touched.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import torch
from torch import nn

from pipspose.errors import InputError
from pipspose.geometry.rotations import random_rotations

__all__ = ["EquivarianceReport", "assert_equivariant", "equivariance_error", "equivariance_report"]

KINDS = ("points", "vectors", "scalars")
Inputs = Mapping[str, tuple[torch.Tensor, str]]


class EquivarianceReport(NamedTuple):
    """Errors of ``f(g x)`` against ``g f(x)``, per rotation and output.

    ``max_abs``: ``(G, O)`` largest absolute difference. ``rel_mean`` and ``rel_max``:
    ``(G, O)`` mean and largest per-entry error (per vector for ``"vectors"`` and
    ``"points"``) divided by the root-mean-square size of the reference output.
    """

    max_abs: torch.Tensor
    rel_mean: torch.Tensor
    rel_max: torch.Tensor


def _check_kind(x: torch.Tensor, kind: str, name: str) -> None:
    if kind not in KINDS:
        raise InputError(f"{name}: unknown kind {kind!r}; expected one of {KINDS}")
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if kind == "points" and (x.dim() < 2 or x.shape[-1] != 3):
        raise InputError(f"{name} (points) must have shape (B, N, 3), got {tuple(x.shape)}")
    if kind == "vectors" and (x.dim() < 3 or x.shape[2] != 3):
        raise InputError(f"{name} (vectors) must have shape (B, C, 3, *), got {tuple(x.shape)}")


def _transform(x: torch.Tensor, kind: str, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    if kind == "points":
        return x @ R.T + t
    if kind == "vectors":
        return torch.einsum("ij,bcj...->bci...", R, x)
    return x


def _as_tuple(out: Any) -> tuple[torch.Tensor, ...]:
    if isinstance(out, torch.Tensor):
        return (out,)
    if isinstance(out, tuple | list) and all(isinstance(o, torch.Tensor) for o in out):
        return tuple(out)
    raise InputError(f"f must return a tensor or a tuple of tensors, got {type(out).__name__}")


def _rotations(
    rotations: torch.Tensor | str, num_random: int, generator: torch.Generator | None
) -> torch.Tensor:
    if isinstance(rotations, str):
        if rotations != "random":
            raise InputError(f"rotations must be a (G, 3, 3) tensor or 'random', got {rotations!r}")
        return random_rotations(num_random, generator, dtype=torch.float64)
    if (
        not isinstance(rotations, torch.Tensor)
        or rotations.dim() != 3
        or rotations.shape[1:]
        != (
            3,
            3,
        )
    ):
        raise InputError(
            f"rotations must have shape (G, 3, 3), got {getattr(rotations, 'shape', rotations)}"
        )
    return rotations.to(torch.float64)


def _entry_errors(diff: torch.Tensor, ref: torch.Tensor, kind: str) -> tuple[float, float, float]:
    if kind == "vectors":
        e, size = diff.norm(dim=2), ref.norm(dim=2)
    elif kind == "points":
        e, size = diff.norm(dim=-1), ref.norm(dim=-1)
    else:
        e, size = diff.abs(), ref.abs()
    scale = size.square().mean().sqrt().clamp_min(torch.finfo(torch.float64).tiny)
    rel = e / scale
    return float(diff.abs().max()), float(rel.mean()), float(rel.max())


def equivariance_report(
    f: Callable[..., Any],
    inputs: Inputs,
    output_types: str | Sequence[str],
    rotations: torch.Tensor | str = "random",
    translation: bool = False,
    dtype: torch.dtype = torch.float64,
    num_random: int = 8,
    generator: torch.Generator | None = None,
    input_dtype: torch.dtype | None = None,
) -> EquivarianceReport:
    """Per-rotation, per-output equivariance errors of ``f``.

    Args:
        f: called as ``f(**{name: tensor})``; returns a tensor or a tuple (NamedTuple)
            of tensors. An ``nn.Module`` is copied and cast to ``dtype``.
        inputs: ``name -> (tensor, kind)``, kind in ``"points"``, ``"vectors"``,
            ``"scalars"``. Floating tensors are cast to ``dtype``; others pass as is.
        output_types: the kind of each output (one string for a single output).
        rotations: ``(G, 3, 3)`` rotations to test, or ``"random"`` for ``num_random``
            Haar-random ones drawn from ``generator``.
        translation: also translate ``"points"`` (inputs and outputs) by a random
            offset per rotation; vectors and scalars must then be unchanged.
        input_dtype: dtype the floating inputs are passed in (default ``dtype``), e.g.
            float64 clouds into a float32 model, as :class:`~pipspose.models.field.
            ImplicitField` accepts.
    Returns:
        :class:`EquivarianceReport` with ``(G, O)`` tensors.

    >>> x = torch.randn(2, 4, 3, 5, dtype=torch.float64)
    >>> rep = equivariance_report(lambda x: x.sum(1, keepdim=True), {"x": (x, "vectors")},
    ...                           "vectors", generator=torch.Generator().manual_seed(0))
    >>> bool(rep.max_abs.max() < 1e-12)
    True
    """
    kinds = (output_types,) if isinstance(output_types, str) else tuple(output_types)
    for k in kinds:
        if k not in KINDS:
            raise InputError(f"output_types: unknown kind {k!r}; expected one of {KINDS}")
    for name, (x, kind) in inputs.items():
        _check_kind(x, kind, f"inputs[{name!r}]")
    Rs = _rotations(rotations, num_random, generator)
    fn = copy.deepcopy(f).to(dtype) if isinstance(f, nn.Module) else f
    in_dtype = dtype if input_dtype is None else input_dtype

    def run(args: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        cast = {n: (x.to(in_dtype) if x.is_floating_point() else x) for n, x in args.items()}
        outs = _as_tuple(fn(**cast))
        if len(outs) != len(kinds):
            raise InputError(f"f returned {len(outs)} outputs but output_types names {len(kinds)}")
        for i, (o, k) in enumerate(zip(outs, kinds)):
            _check_kind(o, k, f"output {i}")
        return tuple(o.detach().to(torch.float64) for o in outs)

    base = {
        n: (x.to(torch.float64) if x.is_floating_point() else x) for n, (x, _) in inputs.items()
    }
    ref = run(base)
    shape = (Rs.shape[0], len(kinds))
    max_abs, rel_mean, rel_max = torch.zeros(shape), torch.zeros(shape), torch.zeros(shape)
    zero = torch.zeros(3, dtype=torch.float64)
    for gi, R in enumerate(Rs):
        t = torch.randn(3, generator=generator, dtype=torch.float64) if translation else zero
        moved = {n: _transform(base[n], kind, R, t) for n, (_, kind) in inputs.items()}
        outs = run(moved)
        for oi, (o, r, k) in enumerate(zip(outs, ref, kinds)):
            expected = _transform(r, k, R, t)
            a, m, mx = _entry_errors(o - expected, expected, k)
            max_abs[gi, oi], rel_mean[gi, oi], rel_max[gi, oi] = a, m, mx
    return EquivarianceReport(max_abs, rel_mean, rel_max)


def equivariance_error(
    f: Callable[..., Any],
    inputs: Inputs,
    output_types: str | Sequence[str],
    rotations: torch.Tensor | str = "random",
    translation: bool = False,
    dtype: torch.dtype = torch.float64,
    num_random: int = 8,
    generator: torch.Generator | None = None,
) -> float:
    """Largest absolute difference between ``f(g x)`` and ``g f(x)`` over all rotations
    and outputs; arguments as in :func:`equivariance_report`.

    >>> x = torch.randn(2, 5, 3, dtype=torch.float64)
    >>> err = equivariance_error(lambda p: p.norm(dim=-1), {"p": (x, "points")}, "scalars",
    ...                          generator=torch.Generator().manual_seed(0))
    >>> err < 1e-12
    True
    """
    rep = equivariance_report(
        f, inputs, output_types, rotations, translation, dtype, num_random, generator
    )
    return float(rep.max_abs.max())


def assert_equivariant(
    f: Callable[..., Any],
    inputs: Inputs,
    output_types: str | Sequence[str],
    rotations: torch.Tensor | str = "random",
    atol: float = 1e-9,
    translation: bool = False,
    dtype: torch.dtype = torch.float64,
    num_random: int = 8,
    generator: torch.Generator | None = None,
) -> None:
    """Raise ``AssertionError`` naming the worst rotation and output when
    ``|f(g x) - g f(x)| > atol`` anywhere; arguments as in :func:`equivariance_report`.

    >>> x = torch.randn(2, 4, 3, 5, dtype=torch.float64)
    >>> assert_equivariant(lambda x: 2 * x, {"x": (x, "vectors")}, "vectors",
    ...                    generator=torch.Generator().manual_seed(0))
    """
    rep = equivariance_report(
        f, inputs, output_types, rotations, translation, dtype, num_random, generator
    )
    worst = float(rep.max_abs.max())
    if not worst <= atol:
        gi, oi = divmod(int(rep.max_abs.argmax()), rep.max_abs.shape[1])
        raise AssertionError(
            f"not equivariant: max |f(g x) - g f(x)| = {worst:.3e} > atol {atol:.1e} "
            f"(rotation {gi}, output {oi}; relative max {float(rep.rel_max[gi, oi]):.3e})"
        )
