"""The chunked kernel behind :func:`pipspose.nn.so3_conv.so3_graph_conv`.

It computes the support term of Eq. (A) for every point n, group element q and output
channel o,

    A_{q,o}(n) = sum_u max_{m in N(n)} T_{q,u,o}(m) * relu(<d_mn, R_q k_uo>),

with ``T_{q,u,o}(m) = <F_m, R_q W_uo> = <R_q, M_uo(m)>`` (``M_uo(m) = sum_c f_mc w_uoc^T``,
a 3x3 per point, so the feature term costs per point and not per pair; Eq. (sim)). The
number of per-neighbour terms, ``E = B N K G U O``, is 2e9 at the paper's size, so the
full tensor is never built: blocks of a few rows (points) x all neighbours x the whole
group, sized to stay in cache, are reduced over the neighbours at once, and only the
index of the winning neighbour (one byte each) is kept. The backward pass recomputes
the selected terms block by block from those indices, so memory stays
``O(B N G U O)`` bytes plus one block, for the forward and the backward alike. The maths is the naive form's; the
outputs and gradients agree with it to rounding (``tests/nn/test_so3_conv.py``).
"""

from __future__ import annotations

from typing import Any

import torch
from torch.autograd.function import once_differentiable

from pipspose.errors import InputError

__all__ = ["DEFAULT_BLOCK_ELEMENTS", "T_SLICE_ELEMENTS", "max_aggregate"]

#: Per-neighbour terms in one forward block (rows x K x U O x the whole group): ~4 MB
#: of float32, fits a 2-core box's cache (memory traffic, not FLOPs, bounds this layer
#: on CPU; 2**19-2**22 measured within 20 % at the paper's size).
DEFAULT_BLOCK_ELEMENTS = 1 << 20

#: Elements of the per-point feature terms T kept at once in the backward pass (a
#: slice of the group).
T_SLICE_ELEMENTS = 1 << 25


def _group_terms_t(MT: torch.Tensor, R9: torch.Tensor) -> torch.Tensor:
    # T_{q,x}(m) = <R_q, M_x(m)> for a slice of the group from MT = (9, X, R), laid out
    # (Gs, X, R): per (q, x) a contiguous row over the points, so the backward's
    # gathers and scatter-adds along it are ~2x faster than along (R, X) columns.
    _, x, rows = MT.shape
    return (R9 @ MT.reshape(9, x * rows)).view(R9.shape[0], x, rows)


def _first_max_index(c: torch.Tensor, val: torch.Tensor, dim: int) -> torch.Tensor:
    # Index of the first neighbour reaching the max along ``dim`` (size K): max(dim)
    # with indices is ~10x slower on CPU than amax plus this byte-sized search.
    k = c.shape[dim]
    shape = [1] * c.dim()
    shape[dim] = k
    rank = torch.arange(k, 0, -1, dtype=torch.uint8, device=c.device).view(shape)
    return k - (c == val.unsqueeze(dim)).to(torch.uint8).mul_(rank).amax(dim)


def _slices(groups: int, rows: int, x: int, has_t: bool) -> list[tuple[int, int]]:
    step = max(1, T_SLICE_ELEMENTS // max(1, rows * x)) if has_t else groups
    return [(g0, min(groups, g0 + step)) for g0 in range(0, groups, step)]


class _MaxAggregate(torch.autograd.Function):
    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any,
        M: torch.Tensor | None,
        R9: torch.Tensor,
        dK: torch.Tensor,
        kr: torch.Tensor,
        nbrK: torch.Tensor,
        num_support: int,
        budget: int,
        keep_index: bool,
    ) -> torch.Tensor:
        # One block = a few rows (points) x all K neighbours x the whole group, laid out
        # (G, K, P, X): the max over neighbours reduces a middle dim of contiguous
        # (P, X) planes. The rows' M (9 numbers per neighbour and channel) are gathered
        # once per block and turned into every group element's T by one GEMM; gathering
        # T itself per group element read 60x the rows (measured 2x slower overall).
        k, rows, _ = dK.shape
        groups, x, _ = kr.shape
        out_ch = x // num_support
        rb = min(rows, max(1, budget // (k * x * groups)))
        sel = torch.empty(rows, groups, x, dtype=torch.uint8, device=dK.device)
        out = dK.new_empty(rows, groups, out_ch)
        krT = kr.transpose(1, 2).contiguous()  # (G, 3, X)
        Mc = M.permute(2, 0, 1).contiguous() if M is not None else None  # (9, R, X)
        for r0 in range(0, rows, rb):
            p = min(rows, r0 + rb) - r0
            # Eq. (sim): cosine of each unit direction with every rotated support.
            d = dK[:, r0 : r0 + p].reshape(1, k * p, 3)
            c = torch.matmul(d, krT).view(groups, k, p, x)
            c.clamp_(min=0)
            if Mc is not None:
                Mb = Mc.index_select(1, nbrK[:, r0 : r0 + p].reshape(-1)).view(9, -1)
                c.mul_((R9 @ Mb).view(groups, k, p, x))
            val = c.amax(1)  # (G, P, X)
            out[r0 : r0 + p] = val.view(groups, p, num_support, out_ch).sum(2).transpose(0, 1)
            if keep_index:
                sel[r0 : r0 + p] = _first_max_index(c, val, 1).transpose(0, 1)
        ctx.save_for_backward(M, R9, dK, kr, nbrK, sel)
        ctx.num_support = num_support
        ctx.rows_per_block = max(1, budget // (k * x))
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_out: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        M, R9, dK, kr, nbrK, sel = ctx.saved_tensors
        U = ctx.num_support
        k, rows, _ = dK.shape
        groups, x, _ = kr.shape
        out_ch = x // U
        # Only the selected neighbour of each (row, q, x) is touched, in (X, P) blocks.
        rb = min(rows, ctx.rows_per_block)
        need_m = M is not None and ctx.needs_input_grad[0]
        need_d = ctx.needs_input_grad[2]
        MT = M.permute(2, 1, 0).contiguous() if M is not None else None  # (9, X, R)
        g_mt = torch.zeros_like(MT) if need_m and MT is not None else None
        g_d = torch.zeros(k * rows, 3, dtype=dK.dtype, device=dK.device) if need_d else None
        g_kr = torch.zeros_like(kr)
        grad_out = grad_out.contiguous()
        d_flat, nbr_flat = dK.reshape(k * rows, 3), nbrK.reshape(-1)
        row_ids = torch.arange(rows, device=dK.device)
        for g0, g1 in _slices(groups, rows, x, M is not None):
            t_slice = _group_terms_t(MT, R9[g0:g1]) if MT is not None else None
            g_t = torch.zeros_like(t_slice) if g_mt is not None and t_slice is not None else None
            for g in range(g0, g1):
                krg = kr[g]  # (X, 3)
                for r0 in range(0, rows, rb):
                    p = min(rows, r0 + rb) - r0
                    # flat row (k* R + n) of the selected neighbour, laid out (X, P)
                    flat = (
                        sel[r0 : r0 + p, g]
                        .T.contiguous()
                        .long()
                        .mul_(rows)
                        .add_(row_ids[r0 : r0 + p])
                    )
                    ds = d_flat.index_select(0, flat.view(-1)).view(x, p, 3)
                    # Three products written out: einsum here is ~50x slower on CPU.
                    c = (
                        ds[..., 0] * krg[:, 0, None]
                        + ds[..., 1] * krg[:, 1, None]
                        + ds[..., 2] * krg[:, 2, None]
                    )
                    go = grad_out[r0 : r0 + p, g].T.unsqueeze(0).expand(U, out_ch, p)
                    go = go.reshape(x, p)
                    active = (c > 0).to(c.dtype)
                    if t_slice is not None:
                        j = nbr_flat.index_select(0, flat.view(-1)).view(x, p)
                        if g_t is not None:
                            g_t[g - g0].scatter_add_(1, j, go * c.clamp(min=0))
                        gcos = go * torch.gather(t_slice[g - g0], 1, j) * active
                    else:
                        gcos = go * active
                    g_kr[g] += (gcos.unsqueeze(-1) * ds).sum(1)
                    if g_d is not None:
                        g_d.index_add_(
                            0, flat.view(-1), (gcos.unsqueeze(-1) * krg[:, None]).view(-1, 3)
                        )
            if g_mt is not None and g_t is not None:
                # d<R_q, M>/dM = R_q, summed over the slice of the group.
                g_mt.view(9, -1).addmm_(R9[g0:g1].T, g_t.view(g1 - g0, -1))
        g_m = g_mt.permute(2, 1, 0).contiguous() if g_mt is not None else None
        g_dK = g_d.view(k, rows, 3) if g_d is not None else None
        return g_m, None, g_dK, g_kr, None, None, None, None


def max_aggregate(
    M: torch.Tensor | None,
    rotations: torch.Tensor,
    directions: torch.Tensor,
    rotated_supports: torch.Tensor,
    neighbors: torch.Tensor,
    num_support: int,
    block_elements: int = DEFAULT_BLOCK_ELEMENTS,
) -> torch.Tensor:
    """Support term of Eq. (A), summed over the supports, without the per-neighbour
    tensor. Rows are flattened points (``R = B N``); ``X = U O``, support-major.

    Args:
        M: ``(R, X, 9)`` per-point products ``sum_c f_c w_xc^T`` (row-major 3x3), or
            ``None`` for the surface form (feature term identically 1).
        rotations: ``(G, 3, 3)``.
        directions: ``(R, K, 3)`` unit vectors from each point to its neighbours.
        rotated_supports: ``(G, X, 3)``, ``R_q k_x``.
        neighbors: ``(R, K)`` long, row indices (batch offsets included).
        num_support: ``U``.
        block_elements: per-neighbour terms per block.
    Returns:
        ``(R, G, O)``.

    >>> R = torch.eye(3)[None]
    >>> d = torch.tensor([[[1.0, 0, 0], [0, 1.0, 0]]])
    >>> kr = torch.tensor([[[0.6, 0.8, 0]]])
    >>> max_aggregate(None, R, d, kr, torch.tensor([[0, 0]]), 1).flatten().tolist()
    [0.800000011920929]
    """
    if directions.shape[1] > 255:
        raise InputError(f"at most K=255 neighbours are supported, got {directions.shape[1]}")
    needs_grad = torch.is_grad_enabled() and any(
        t is not None and t.requires_grad for t in (M, directions, rotated_supports)
    )
    return _MaxAggregate.apply(
        M,
        rotations.reshape(-1, 9),
        directions.transpose(0, 1).contiguous(),
        rotated_supports.contiguous(),
        neighbors.transpose(0, 1).contiguous(),
        num_support,
        block_elements,
        needs_grad,
    )
