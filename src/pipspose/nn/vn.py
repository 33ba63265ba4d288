"""Vector-neuron (VN) layers (Deng et al. 2021), exactly SO(3)-equivariant.

A VN feature holds ``C`` 3-D vectors per point, laid out ``(B, C, 3, N)`` (or
``(B, C, 3)`` after pooling; every layer here accepts ``(B, C, 3, *)``). Rotating the
input, ``x -> R x`` along dim 2, rotates the output of every layer the same way
(:class:`VNInvariant` is invariant instead): the layers only mix channels with real
weights, and every nonlinearity depends on the vectors through inner products.

Functional cores take their weights explicitly; the modules hold the parameters and
call them.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from pipspose.errors import InputError

__all__ = [
    "EPS",
    "VNBatchNorm",
    "VNInvariant",
    "VNLeakyReLU",
    "VNLinear",
    "VNLinearLeakyReLU",
    "VNMaxPool",
    "vn_invariant",
    "vn_leaky_relu",
    "vn_linear",
    "vn_max_pool",
    "vn_mean_pool",
]

#: Guards divisions by a vector norm. It scales with nothing, so it keeps the layers
#: rotation-equivariant (only exact scale-equivariance is given up near zero vectors).
EPS = 1e-6


def _check_vn(x: torch.Tensor, name: str, channels: int | None = None) -> None:
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() < 3 or x.shape[2] != 3:
        raise InputError(
            f"{name} must be a vector-neuron feature of shape (B, C, 3, *), got {tuple(x.shape)}"
        )
    if channels is not None and x.shape[1] != channels:
        raise InputError(f"{name} must have C={channels} channels (dim 1), got {x.shape[1]}")


def _init_linear(c_out: int, c_in: int) -> nn.Parameter:
    # Same law as nn.Linear's default (uniform in +-1/sqrt(c_in)), so VN layers train
    # with the step sizes people are used to.
    bound = 1.0 / math.sqrt(c_in)
    return nn.Parameter(torch.empty(c_out, c_in).uniform_(-bound, bound))


def vn_linear(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Channel mixing of vector neurons, ``y_o = sum_c W_oc x_c``.

    Args:
        x: ``(B, C, 3, *)``.
        weight: ``(C', C)``.
    Returns:
        ``(B, C', 3, *)``.

    >>> vn_linear(torch.ones(2, 4, 3, 5), torch.ones(6, 4)).shape
    torch.Size([2, 6, 3, 5])
    """
    _check_vn(x, "x")
    if weight.dim() != 2 or weight.shape[1] != x.shape[1]:
        raise InputError(
            f"weight must have shape (C', {x.shape[1]}) to match x, got {tuple(weight.shape)}"
        )
    # A matmul on the channel axis; einsum with '...' keeps any trailing layout.
    return torch.einsum("oc,bc...->bo...", weight, x)


def vn_leaky_relu(x: torch.Tensor, direction: torch.Tensor, negative_slope: float) -> torch.Tensor:
    """VN leaky-ReLU: each vector keeps its part on the positive side of a learned
    direction and loses (a ``1 - negative_slope`` share of) its component against it.

    ``y = a x + (1 - a) [x if <x, d> >= 0 else x - <x, d> d / |d|^2]``

    Args:
        x: ``(B, C, 3, *)``.
        direction: ``(B, C, 3, *)`` or ``(B, 1, 3, *)`` (one shared direction).
        negative_slope: ``a``, in ``[0, 1)``.
    Returns:
        ``(B, C, 3, *)``.

    >>> x = torch.tensor([[[[1.0], [1.0], [0.0]]]])
    >>> d = torch.tensor([[[[-1.0], [0.0], [0.0]]]])
    >>> vn_leaky_relu(x, d, 0.0).flatten().round(decimals=4).tolist()
    [0.0, 1.0, 0.0]
    """
    _check_vn(x, "x")
    _check_vn(direction, "direction")
    if direction.shape[1] not in (1, x.shape[1]) or direction.shape[2:] != x.shape[2:]:
        raise InputError(
            f"direction must have shape (B, 1 or {x.shape[1]}, 3, *) matching x "
            f"{tuple(x.shape)}, got {tuple(direction.shape)}"
        )
    dot = (x * direction).sum(2, keepdim=True)
    d_sq = (direction * direction).sum(2, keepdim=True)
    # a x + (1 - a) relu(x) = x - (1 - a) min(<x, d>, 0) / |d|^2 d: the same numbers with
    # one full-size product instead of four (the edge convolutions' hot loop)
    coef = dot.clamp_max(0.0) * ((1.0 - negative_slope) / (d_sq + EPS))
    return x - coef * direction


def vn_max_pool(x: torch.Tensor, direction: torch.Tensor) -> torch.Tensor:
    """Per channel, the vector (over the last dim) with the largest projection on its
    direction; a rotation moves vectors and directions together, so the winner stays.

    Args:
        x: ``(B, C, 3, N)``.
        direction: ``(B, C, 3, N)``.
    Returns:
        ``(B, C, 3)``.

    >>> x = torch.tensor([[[[1.0, -2.0], [0.0, 0.0], [0.0, 0.0]]]])
    >>> vn_max_pool(x, x).flatten().tolist()
    [-2.0, 0.0, 0.0]
    """
    _check_vn(x, "x")
    if x.dim() != 4 or direction.shape != x.shape:
        raise InputError(
            f"x and direction must both be (B, C, 3, N), got {tuple(x.shape)} and "
            f"{tuple(direction.shape)}"
        )
    # max(...).indices, not argmax: the latter is ~12x slower on CPU (EQCONV.md).
    idx = (x * direction).sum(2).max(-1).indices
    return torch.gather(x, 3, idx[:, :, None, None].expand(-1, -1, 3, 1)).squeeze(3)


def vn_mean_pool(x: torch.Tensor) -> torch.Tensor:
    """Mean of the vectors over the points (the last dim).

    Args:
        x: ``(B, C, 3, N)``.
    Returns:
        ``(B, C, 3)``.

    >>> vn_mean_pool(torch.ones(2, 4, 3, 5)).shape
    torch.Size([2, 4, 3])
    """
    _check_vn(x, "x")
    if x.dim() != 4 or x.shape[3] == 0:
        raise InputError(f"x must be (B, C, 3, N) with N >= 1, got {tuple(x.shape)}")
    return x.mean(-1)


def vn_invariant(x: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:
    """Rotation-invariant features: the coordinates of every vector in a per-point
    frame of three vectors that rotates with the input.

    Args:
        x: ``(B, C, 3, *)``.
        frame: ``(B, 3, 3, *)``, three (equivariant) frame vectors per point.
    Returns:
        ``(B, 3 C, *)``; entry ``3 c + k`` is ``<x_c, frame_k>``.

    >>> vn_invariant(torch.ones(2, 4, 3, 5), torch.ones(2, 3, 3, 5)).shape
    torch.Size([2, 12, 5])
    """
    _check_vn(x, "x")
    _check_vn(frame, "frame", channels=3)
    if frame.shape[0] != x.shape[0] or frame.shape[3:] != x.shape[3:]:
        raise InputError(
            f"frame must have shape (B, 3, 3, *) matching x {tuple(x.shape)}, "
            f"got {tuple(frame.shape)}"
        )
    # <R x, R z> = <x, z>: invariance needs nothing more than equivariant frame vectors.
    coords = torch.einsum("bid...,bkd...->bik...", x, frame)
    return coords.reshape(x.shape[0], 3 * x.shape[1], *x.shape[3:])


def _gram_schmidt(frame: torch.Tensor) -> torch.Tensor:
    # Orthonormal right-handed frame from the first two vectors; the cross product is
    # equivariant under proper rotations, which is all SO(3) needs.
    v1, v2 = frame[:, 0], frame[:, 1]
    e1 = v1 / (v1.norm(dim=1, keepdim=True) + EPS)
    v2 = v2 - (v2 * e1).sum(1, keepdim=True) * e1
    e2 = v2 / (v2.norm(dim=1, keepdim=True) + EPS)
    e3 = torch.cross(e1, e2, dim=1)
    return torch.stack([e1, e2, e3], dim=1)


class VNLinear(nn.Module):
    """Vector-neuron linear layer: ``(B, C_in, 3, *) -> (B, C_out, 3, *)``."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.weight = _init_linear(c_out, c_in)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: ``(B, C_in, 3, *)`` -> ``(B, C_out, 3, *)``.

        >>> VNLinear(4, 6)(torch.randn(2, 4, 3, 5)).shape
        torch.Size([2, 6, 3, 5])
        """
        return vn_linear(x, self.weight)


class VNLeakyReLU(nn.Module):
    """VN leaky-ReLU with a direction learned from the input (one per channel, or one
    shared by all channels when ``share_direction``): ``(B, C, 3, *) -> (B, C, 3, *)``."""

    def __init__(self, c: int, negative_slope: float = 0.2, share_direction: bool = False) -> None:
        super().__init__()
        if not 0.0 <= negative_slope < 1.0:
            raise InputError(f"negative_slope must be in [0, 1), got {negative_slope}")
        self.negative_slope = negative_slope
        self.map_to_dir = VNLinear(c, 1 if share_direction else c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: ``(B, C, 3, *)`` -> ``(B, C, 3, *)``.

        >>> VNLeakyReLU(4)(torch.randn(2, 4, 3, 5)).shape
        torch.Size([2, 4, 3, 5])
        """
        return vn_leaky_relu(x, self.map_to_dir(x), self.negative_slope)


class VNBatchNorm(nn.Module):
    """Norm batch norm: batch-normalises the length of every vector and keeps its
    direction, ``(B, C, 3, *) -> (B, C, 3, *)``. The norms are invariant, so this is
    equivariant in training and in eval mode alike."""

    def __init__(self, c: int, momentum: float = 0.1) -> None:
        super().__init__()
        self.bn = nn.BatchNorm1d(c, momentum=momentum)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: ``(B, C, 3, *)`` -> ``(B, C, 3, *)``.

        >>> VNBatchNorm(4)(torch.randn(2, 4, 3, 5)).shape
        torch.Size([2, 4, 3, 5])
        """
        _check_vn(x, "x", channels=self.bn.num_features)
        flat = x.reshape(x.shape[0], x.shape[1], 3, -1)
        norm = flat.norm(dim=2) + EPS
        scaled = self.bn(norm)
        return (flat * (scaled / norm).unsqueeze(2)).reshape(x.shape)


class VNLinearLeakyReLU(nn.Module):
    """VN linear, optional norm batch norm, then VN leaky-ReLU whose direction is a
    second linear map of the *input* (as in Deng et al.):
    ``(B, C_in, 3, *) -> (B, C_out, 3, *)``."""

    def __init__(
        self,
        c_in: int,
        c_out: int,
        negative_slope: float = 0.2,
        share_direction: bool = False,
        batch_norm: bool = True,
    ) -> None:
        super().__init__()
        if not 0.0 <= negative_slope < 1.0:
            raise InputError(f"negative_slope must be in [0, 1), got {negative_slope}")
        self.negative_slope = negative_slope
        self.map_to_feat = VNLinear(c_in, c_out)
        self.map_to_dir = VNLinear(c_in, 1 if share_direction else c_out)
        self.bn: nn.Module = VNBatchNorm(c_out) if batch_norm else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: ``(B, C_in, 3, *)`` -> ``(B, C_out, 3, *)``.

        >>> VNLinearLeakyReLU(4, 6)(torch.randn(2, 4, 3, 5)).shape
        torch.Size([2, 6, 3, 5])
        """
        p = self.bn(self.map_to_feat(x))
        return vn_leaky_relu(p, self.map_to_dir(x), self.negative_slope)


class VNMaxPool(nn.Module):
    """Max pool over the points by a learned projection: ``(B, C, 3, N) -> (B, C, 3)``."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.map_to_dir = VNLinear(c, c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: ``(B, C, 3, N)`` -> ``(B, C, 3)``.

        >>> VNMaxPool(4)(torch.randn(2, 4, 3, 5)).shape
        torch.Size([2, 4, 3])
        """
        return vn_max_pool(x, self.map_to_dir(x))


class VNInvariant(nn.Module):
    """Invariant features from a learned per-point frame (Deng et al.'s standard
    feature): two VN layers predict three frame vectors per point, and every input
    vector is expressed in that frame: ``(B, C, 3, *) -> (B, 3 C, *)``.

    Args:
        c: input channels (at least 4, the frame network halves them twice).
        normalize_frame: orthonormalise the frame (Gram-Schmidt + cross product), so
            the output no longer grows with the scale of the frame vectors.
        batch_norm: norm batch norm in the two frame-network layers.
    """

    def __init__(
        self,
        c: int,
        negative_slope: float = 0.2,
        normalize_frame: bool = False,
        batch_norm: bool = True,
    ) -> None:
        super().__init__()
        if c < 4:
            raise InputError(f"VNInvariant needs c >= 4 channels, got {c}")
        self.out_channels = 3 * c
        self.normalize_frame = normalize_frame
        bn = batch_norm
        self.vn1 = VNLinearLeakyReLU(c, c // 2, negative_slope=negative_slope, batch_norm=bn)
        self.vn2 = VNLinearLeakyReLU(c // 2, c // 4, negative_slope=negative_slope, batch_norm=bn)
        self.to_frame = VNLinear(c // 4, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: ``(B, C, 3, *)`` -> ``(B, 3 C, *)``.

        >>> VNInvariant(8)(torch.randn(2, 8, 3, 5)).shape
        torch.Size([2, 24, 5])
        """
        frame = self.to_frame(self.vn2(self.vn1(x)))
        if not self.normalize_frame:
            return vn_invariant(x, frame)
        # Normalise and project in float64: in float32 the Gram-Schmidt of nearly
        # parallel frame vectors loses the digits that make the output invariant
        # (measured 2e-4 at the cpu preset, over the 1e-4 bound); the cost is small.
        out = vn_invariant(x.double(), _gram_schmidt(frame.double()))
        return out.to(x.dtype)
