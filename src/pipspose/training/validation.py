"""Validation of a field during training: canonical-coordinate error and a quick pose
at the observed points of held-out objects (the learning curves of the results page).

The pose here is the plain path (RANSAC similarity on the predicted coordinates at the
observed points, no uncertainty weighting), so a curve is cheap to draw; the reported
results use the full estimator (``pipspose eval synth``).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from pipspose.data.queries import canonical_coordinates
from pipspose.errors import PipsposeError
from pipspose.evaluation.pose_errors import pose_errors
from pipspose.geometry.ransac import ransac_similarity
from pipspose.geometry.rotations import geodesic_angle
from pipspose.geometry.symmetry import NOCS_CLASS_IDS
from pipspose.losses.field import symmetric_target
from pipspose.training.data import TrainingSet

__all__ = ["validation_metrics"]


def validation_metrics(
    model: torch.nn.Module,
    data: TrainingSet,
    device: torch.device | str = "cpu",
    chunk: int = 16,
    pose: bool = True,
    inlier_threshold: float = 0.1,
    seed: int = 0,
) -> dict[str, float]:
    """``coord_rms`` (canonical units, symmetry aware, over every observed point of
    every object) and, with ``pose``, ``deg_median``, ``cm_median``, ``5deg5cm``.

    Args:
        model: a field, ``(B, N, 3), (B, Q, 3) -> FieldOutput``, in eval mode.
        data: the validation objects, ``points (S, N, 3)`` with their poses.
        inlier_threshold: RANSAC inlier bound as a fraction of each object's ``s``.

    Rotation errors follow the NOCS protocol for NOCS categories (bottle, bowl, can
    about y; a mug is scored as if its handle were visible), otherwise the smallest
    angle over the objects' symmetry rotations.
    """
    class_id = NOCS_CLASS_IDS.get(data.category)
    total, count = 0.0, 0
    degs: list[float] = []
    cms: list[float] = []
    g = torch.Generator().manual_seed(seed)
    for lo in range(0, len(data), chunk):
        d = data.index(torch.arange(lo, min(lo + chunk, len(data))))
        pts = d.points.to(device)
        coords = model(pts, pts).coords.detach().cpu().to(torch.float32)
        target = canonical_coordinates(d.points, d.R, d.t, d.s)
        tgt = symmetric_target(coords, target, d.sym_rotations)
        total += float(((coords - tgt) ** 2).sum(-1).sum())
        count += int(tgt.shape[0] * tgt.shape[1])
        if not pose:
            continue
        for i in range(len(d)):
            try:
                fit = ransac_similarity(
                    coords[i].double(),
                    d.points[i].double(),
                    g,
                    iters=128,
                    inlier_threshold=inlier_threshold * float(d.s[i]),
                )
            except PipsposeError:
                degs.append(180.0)
                cms.append(math.inf)
                continue
            T = fit.transform
            R_gt = d.R[i].double()
            if class_id is not None:  # the NOCS protocol's symmetry rule (handle visible)
                M_p, M_g = np.eye(4), np.eye(4)
                M_p[:3, :3], M_p[:3, 3] = (T.s * T.R).numpy(), T.t.numpy()
                M_g[:3, :3], M_g[:3, 3] = (d.s[i] * R_gt).numpy(), d.t[i].double().numpy()
                err = pose_errors(M_p[None], M_g[None], np.array([class_id]))
                degs.append(float(err.deg[0]))
                cms.append(float(err.cm[0]))
                continue
            sym = d.sym_rotations[0 if d.sym_rotations.shape[0] == 1 else i].double()
            ang = geodesic_angle(T.R[None].expand(sym.shape[0], 3, 3), R_gt @ sym)
            degs.append(float(ang.min()) * 180.0 / math.pi)
            cms.append(float((T.t - d.t[i].double()).norm()) * 100.0)
    out = {"coord_rms": (total / max(count, 1)) ** 0.5}
    if pose and degs:
        deg, cm = torch.tensor(degs), torch.tensor(cms)
        out["deg_median"] = float(deg.median())
        out["cm_median"] = float(cm.median())
        out["5deg5cm"] = float(((deg <= 5) & (cm <= 5)).float().mean())
    return out
