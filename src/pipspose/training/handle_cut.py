"""A mug's symmetry after an occlusion cut-out: the NOCS rule applied to the cut view.

The NOCS protocol scores a mug as symmetric about its canonical y axis when its handle
is hidden (``gt_handle_visibility == 0``), because nothing in the view then fixes its
yaw. The training targets follow the frame's flag; but a cut-out
(:mod:`pipspose.training.augment`) often removes the handle from a view whose flag says
"visible", and the plain loss then asks the field for one yaw among many that look the
same. The least-squares answer to that is the *mean* over the possible yaws, coordinates
pulled towards the axis (docs/results/field.md, "Why mug occlusion fails": the paired run
with this option gains in rotation and occlusion `coord_rms`, not in the hidden-handle
views' translation).

Here, per training view: which pool points lie on the handle (outside the body's
cylinder, in canonical coordinates), and whether enough of them survive the cut. A view
whose handle did not survive gets the hidden-handle symmetry rotations.

The handle test needs no mesh: the canonical box of a mug with its handle along the x
axis is ``2 r + handle`` wide in x and ``2 r`` deep in z (r: the body's largest radius),
so the axis sits ``r`` in from the box side opposite the handle, and a point is on the
handle when it lies farther than ``(1 + margin) r`` from that axis. The side comes from
the body's widest points in z, which lie on the axis (``+x`` when the view shows none).
Shapes: ``(B, P, 3)`` canonical points, ``(B, 3)`` extents over the diagonal.
"""

from __future__ import annotations

import torch

from pipspose.data.queries import canonical_coordinates
from pipspose.errors import InputError

__all__ = [
    "HANDLE_MARGIN",
    "HANDLE_MIN_KEPT",
    "cut_view_symmetry",
    "handle_mask",
    "handle_survives",
]

#: A point is on the handle beyond ``(1 + HANDLE_MARGIN) r`` from the body's axis.
HANDLE_MARGIN = 0.04
#: A cut view keeps its handle when at least this fraction of the pool's handle points
#: (and at least 2 of them) survive: the synthetic data's own rule is 5 % of the handle's
#: pixels (``scenes.HANDLE_VISIBLE_FRACTION``).
HANDLE_MIN_KEPT = 0.05


def handle_mask(canon: torch.Tensor, extents: torch.Tensor) -> torch.Tensor:
    """Which canonical points of a mug lie on its handle.

    Args:
        canon: ``(B, P, 3)`` canonical coordinates (the box centred at 0, y up).
        extents: ``(B, 3)`` the canonical box extents (metric extents over the diagonal).
    Returns:
        ``(B, P)`` bool; all ``False`` for a box no wider in x than in z (no handle
        sticking out along x).

    >>> body = torch.tensor([[[-0.4, 0.0, 0.0], [0.1, 0.0, 0.0], [-0.15, 0.0, 0.3]]])
    >>> handle = torch.tensor([[[0.4, 0.0, 0.0]]])  # x in [-0.45, 0.45]; axis -0.15, r 0.3
    >>> handle_mask(torch.cat([body, handle], 1), torch.tensor([[0.9, 0.5, 0.6]])).tolist()
    [[False, False, False, True]]
    """
    if canon.dim() != 3 or canon.shape[-1] != 3 or extents.shape != (canon.shape[0], 3):
        raise InputError(
            f"canon must be (B, P, 3) and extents (B, 3), got {tuple(canon.shape)} and "
            f"{tuple(extents.shape)}"
        )
    x, z = canon[..., 0], canon[..., 2]
    wx, wz = extents[:, 0:1], extents[:, 2:3]
    r = wz / 2
    lim = ((1 + HANDLE_MARGIN) * r) ** 2
    off = wx / 2 - r  # the axis's distance from the box centre, towards -handle
    # The body's widest points in z (|z| near r) sit at the axis's x; the handle, a thin
    # loop in the x-y plane, has none there. Their mean x picks the side (+x if none).
    wide = z.abs() > 0.9 * r
    n_wide = wide.sum(1, keepdim=True)
    est = torch.where(wide, x, torch.zeros_like(x)).sum(1, keepdim=True) / n_wide.clamp_min(1)
    plus = (n_wide < 3) | (est <= 0)
    axis_x = torch.where(plus, -off, off)
    mask = (x - axis_x) ** 2 + z**2 > lim
    return mask & (wx > wz * (1 + HANDLE_MARGIN))


def handle_survives(pool_handle: torch.Tensor, kept: torch.Tensor) -> torch.Tensor:
    """Whether a cut view still shows its handle.

    Args:
        pool_handle: ``(B, P)`` bool, :func:`handle_mask` of each object's pool.
        kept: ``(B, N)`` int64 pool indices of the view's points (with repeats).
    Returns:
        ``(B,)`` bool: at least ``max(2, HANDLE_MIN_KEPT x handle points)`` distinct
        handle points kept; ``True`` where the pool has no handle points (nothing to
        lose: the frame's own flag stands).

    >>> h = torch.tensor([[True, True, True, False], [False, False, False, False]])
    >>> handle_survives(h, torch.tensor([[0, 1, 3], [0, 1, 2]])).tolist()
    [True, True]
    >>> handle_survives(h, torch.tensor([[0, 3, 3], [0, 1, 2]])).tolist()
    [False, True]
    """
    if pool_handle.dim() != 2 or kept.dim() != 2 or kept.shape[0] != pool_handle.shape[0]:
        raise InputError(
            f"pool_handle must be (B, P) and kept (B, N), got {tuple(pool_handle.shape)} "
            f"and {tuple(kept.shape)}"
        )
    seen = torch.zeros_like(pool_handle)
    seen.scatter_(1, kept, True)
    n_kept = (seen & pool_handle).sum(1)
    n_all = pool_handle.sum(1)
    need = torch.clamp(torch.ceil(HANDLE_MIN_KEPT * n_all.to(torch.float64)), min=2)
    return (n_all == 0) | (n_kept.to(torch.float64) >= need)


def cut_view_symmetry(
    pool: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    s: torch.Tensor,
    size: torch.Tensor,
    sym_rotations: torch.Tensor,
    kept: torch.Tensor,
    hidden: torch.Tensor,
) -> torch.Tensor:
    """The symmetry rotations of each cut view of a mug.

    Args:
        pool: ``(B, P, 3)`` camera-frame pool points; ``R (B, 3, 3)``, ``t (B, 3)``,
            ``s (B,)``, ``size (B, 3)``: the objects' poses, diagonals and extents.
        sym_rotations: ``(B or 1, M, 3, 3)`` the frames' own symmetry rotations.
        kept: ``(B, N)`` pool indices of each view's points.
        hidden: ``(K, 3, 3)`` the hidden-handle symmetry rotations (identity first).
    Returns:
        ``(B, max(M, K), 3, 3)``: the frame's rows, padded with the identity, except
        where the cut removed the handle, whose rows are ``hidden``.
    """
    canon = canonical_coordinates(pool, R, t, s)
    lost = ~handle_survives(handle_mask(canon, size / s[:, None]), kept)
    B = pool.shape[0]
    base = sym_rotations.expand(B, -1, -1, -1)
    M = max(base.shape[1], hidden.shape[0])
    eye = torch.eye(3, dtype=base.dtype).expand(B, M, 3, 3).clone()
    eye[:, : base.shape[1]] = base
    hid = torch.eye(3, dtype=base.dtype).expand(M, 3, 3).clone()
    hid[: hidden.shape[0]] = hidden.to(base.dtype)
    return torch.where(lost[:, None, None, None], hid.expand(B, M, 3, 3), eye)
