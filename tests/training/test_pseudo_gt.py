"""Tests of the pseudo ground truth: labelling, voting, the teacher's Sigma at the voxel
centres, and the artifact's round trip and refusals."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from pipspose.configs import field_preset
from pipspose.errors import DataFormatError, InputError
from pipspose.geometry.rotations import random_rotations
from pipspose.models.heads import FieldOutput
from pipspose.models.sampler import SamplerConfig
from pipspose.models.voxel import point_to_voxel, voxel_centres
from pipspose.training.data import TrainingSet
from pipspose.training.pseudo_gt import (
    compute_pseudo_gt,
    label_queries,
    load_pseudo_gt,
    save_pseudo_gt,
    vote_voxels,
)

H = 4
SIDE = 0.4


def make_training_set(S: int = 3, N: int = 160, seed: int = 0) -> TrainingSet:
    """Random objects (points in a box of diagonal s), grid side 2 x 0.2 m."""
    g = torch.Generator().manual_seed(seed)
    R = random_rotations(S, generator=g)
    s = torch.full((S,), 0.2)
    t = torch.tensor([0.0, 0.0, 1.0]) + 0.05 * torch.randn(S, 3, generator=g)
    canon = (torch.rand(S, N, 3, generator=g) - 0.5) * 0.5
    pts = s[:, None, None] * canon @ R.transpose(1, 2) + t[:, None]
    return TrainingSet(
        points=pts,
        R=R,
        t=t,
        s=s,
        size=torch.full((S, 3), 0.1),
        sym_rotations=torch.eye(3)[None, None],
        grid_centre=pts.mean(1),
        grid_side=torch.full((S,), SIDE),
        sources=[f"obj{i}" for i in range(S)],
        category="box",
        diagonal=0.2,
    )


class CheckerTeacher(nn.Module):
    """A fake teacher whose uncertainty is a known function of position: small in the
    voxels of a checkerboard of the h^3 grid around the cloud mean, large elsewhere, with
    a fixed anisotropic shape ``A diag(a) A^T``."""

    def __init__(
        self, axes: torch.Tensor, small: float = 0.01, large: float = 1.0, corner: bool = False
    ) -> None:
        super().__init__()
        self.corner = corner  # True: only the i = 0 slab (a quarter of the voxels) is good
        self.cfg = field_preset("tiny")
        self.dummy = nn.Parameter(torch.zeros(()))
        self.register_buffer("axes", axes)
        self.small, self.large = small, large
        self.shape = torch.tensor([1.0, 0.5, 0.25])

    def forward(self, points: torch.Tensor, queries: torch.Tensor) -> FieldOutput:
        B, Q, _ = queries.shape
        centre = points.mean(1)
        vi = point_to_voxel(queries, centre, torch.full((B,), SIDE), H)
        i, j, k = vi.index // (H * H), (vi.index // H) % H, vi.index % H
        good = ((i == 0) if self.corner else ((i + j + k) % 2 == 0)) & vi.inside
        level = torch.where(good, self.small, self.large)  # (B, Q)
        base = (self.axes * self.shape) @ self.axes.T
        cov = level[..., None, None] * base
        return FieldOutput(queries * 0 + self.dummy, cov, None, None, None, None)


def _checker(corner: bool = False) -> torch.Tensor:
    ii, jj, kk = torch.meshgrid(*(torch.arange(H),) * 3, indexing="ij")
    return ((ii == 0) if corner else ((ii + jj + kk) % 2 == 0)).reshape(-1)


def test_label_queries_by_hand() -> None:
    tr = torch.tensor([[0.1, 0.2, 0.4, 0.8, 1.6]])
    assert label_queries(tr, 0.3, "raw").tolist() == [[True, True, False, False, False]]
    # median 0.4: ratios 0.25, 0.5, 1, 2, 4
    assert label_queries(tr, 0.6, "median").tolist() == [[True, True, False, False, False]]
    assert label_queries(tr * 1000, 0.6, "median").tolist() == [[True, True, False, False, False]]
    with pytest.raises(InputError, match="omega_mode"):
        label_queries(tr, 0.5, "mean")
    # quantile: the 2 of 5 smallest traces, whatever their scale
    assert label_queries(tr, 0.4, "quantile").tolist() == [[True, True, False, False, False]]
    assert label_queries(tr.flip(-1) * 1e6, 0.4, "quantile").tolist() == [
        [False, False, False, True, True]
    ]
    with pytest.raises(InputError, match="0 < omega < 1"):
        label_queries(tr, 1.5, "quantile")


def test_quantile_threshold_marks_the_same_fraction_for_any_teacher_calibration() -> None:
    g = torch.Generator().manual_seed(0)
    even = 1 + 0.1 * torch.rand(3, 1000, generator=g)  # a teacher with even uncertainty
    spread = torch.rand(3, 1000, generator=g) ** 4  # and one with a long tail
    for tr in (even, spread):
        assert label_queries(tr, 0.25, "quantile").sum(-1).tolist() == [250, 250, 250]
    # the median rule marks very different fractions for the two
    fr = [float(label_queries(tr, 0.5, "median").float().mean()) for tr in (even, spread)]
    assert fr[0] < 0.01 and fr[1] > 0.2
    with pytest.raises(InputError, match="0 < omega < 1"):
        SamplerConfig(h=8, omega=1.0, omega_mode="quantile")


def test_vote_majority_and_ties() -> None:
    idx = torch.tensor([[0, 0, 0, 1, 1, 2]])
    pos = torch.tensor([[1, 1, 0, 1, 0, 0]]).bool()
    r = vote_voxels(idx, pos, 2)  # V = 8: voxels 3..7 empty
    assert r.votes[0].tolist() == [3, 2, 1, 0, 0, 0, 0, 0]
    assert r.pos_votes[0].tolist() == [2, 1, 0, 0, 0, 0, 0, 0]
    assert r.labels[0].tolist() == [True, False, False] + [False] * 5  # tie -> negative
    with pytest.raises(InputError, match="voxel index"):
        vote_voxels(torch.tensor([[8]]), torch.tensor([[True]]), 2)


def test_pseudo_gt_on_known_teacher_reproduces_checkerboard() -> None:
    data = make_training_set()
    axes = random_rotations(1, generator=torch.Generator().manual_seed(5))[0]
    teacher = CheckerTeacher(axes)
    cfg = SamplerConfig(h=H, unet_channels=(8,), omega=0.5, omega_mode="raw", pgt_queries=2000)
    pgt = compute_pseudo_gt(teacher, data, cfg, torch.Generator().manual_seed(0), teacher_step=7)
    S, V = 3, H**3
    assert pgt.labels.shape == (S, V)
    assert torch.equal(pgt.labels, _checker().expand(S, V))
    assert (pgt.votes >= 1).all() and pgt.votes.sum() == S * (2000 + V)
    # Sigma at the centres: the known covariance, recovered from std and axes
    level = torch.where(_checker(), 0.01, 1.0)
    want = level[:, None, None] * ((axes * teacher.shape) @ axes.T)
    got = pgt.axes @ torch.diag_embed(pgt.std**2) @ pgt.axes.transpose(-1, -2)
    assert torch.allclose(got, want.expand(S, V, 3, 3), atol=1e-5)
    # the stability points are the voxel centres in the canonical frame of each object
    c = voxel_centres(data.grid_centre, data.grid_side, H)
    back = data.s[:, None, None] * pgt.stab_points @ data.R.transpose(1, 2) + data.t[:, None]
    assert torch.allclose(back, c, atol=1e-5)
    assert torch.equal(pgt.grid_centre, data.grid_centre)
    m = pgt.meta
    assert m["h"] == H and m["teacher_step"] == 7 and m["sources"] == data.sources
    assert m["voxel_positive_fraction"] == 0.5
    assert abs(m["query_positive_fraction"] - 0.5) < 0.03
    assert m["voxel_positives_per_object"] == [V // 2] * S


def test_median_mode_is_scale_free_and_raw_is_not() -> None:
    data = make_training_set(S=2)
    axes = torch.eye(3)
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    cfg = SamplerConfig(h=H, unet_channels=(8,), omega=0.5, omega_mode="median", pgt_queries=500)
    # a quarter of the cube is certain, so the median is the large level
    a = compute_pseudo_gt(CheckerTeacher(axes, corner=True), data, cfg, g())
    b = compute_pseudo_gt(CheckerTeacher(axes, 10.0, 1000.0, corner=True), data, cfg, g())
    assert torch.equal(a.labels, b.labels) and torch.equal(a.labels, _checker(True).expand(2, -1))
    big = CheckerTeacher(axes, 10.0, 1000.0, corner=True)
    raw = compute_pseudo_gt(big, data, cfg.replace(omega_mode="raw"), g())
    assert not raw.labels.any()


def test_teacher_without_uncertainty_is_refused() -> None:
    teacher = CheckerTeacher(torch.eye(3))
    teacher.cfg = field_preset("tiny", uncertainty="none")
    with pytest.raises(InputError, match="uncertainty"):
        compute_pseudo_gt(
            teacher,
            make_training_set(S=1),
            SamplerConfig(h=H, unet_channels=(8,)),
            torch.Generator(),
        )


@pytest.fixture
def pgt_file(tmp_path):
    data = make_training_set(S=2)
    cfg = SamplerConfig(h=H, unet_channels=(8,), pgt_queries=200)
    pgt = compute_pseudo_gt(
        CheckerTeacher(torch.eye(3)), data, cfg, torch.Generator().manual_seed(0), 11
    )
    path = tmp_path / "box" / "pseudo_gt.pt"
    save_pseudo_gt(path, pgt)
    return path, pgt


def test_artifact_round_trip(pgt_file) -> None:
    path, pgt = pgt_file
    assert [p.name for p in path.parent.iterdir()] == ["pseudo_gt.pt"]  # no temp left over
    torch.load(path, weights_only=True)  # plain tensors and primitives only
    back = load_pseudo_gt(path, expected={"h": H, "teacher_step": 11, "sources": ["obj0", "obj1"]})
    for k in (
        "labels",
        "pos_votes",
        "votes",
        "std",
        "axes",
        "stab_points",
        "grid_centre",
        "grid_side",
    ):
        assert torch.equal(getattr(back, k), getattr(pgt, k)), k
    assert back.meta == pgt.meta
    idx = back.index(torch.tensor([1]))
    assert idx["labels"].shape == (1, H**3)


def test_artifact_refusals(pgt_file, tmp_path) -> None:
    path, _ = pgt_file
    with pytest.raises(DataFormatError, match="not found.*pipspose train sampler"):
        load_pseudo_gt(tmp_path / "nope.pt")
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(path.read_bytes()[:200])
    with pytest.raises(DataFormatError, match="corrupt or truncated.*pipspose train sampler") as e:
        load_pseudo_gt(bad)
    assert str(bad) in str(e.value)
    other = tmp_path / "other.pt"
    torch.save({"labels": torch.zeros(2)}, other)
    with pytest.raises(DataFormatError, match="not a pseudo ground-truth artifact"):
        load_pseudo_gt(other)
    with pytest.raises(DataFormatError, match="made with h=4, this run needs 8"):
        load_pseudo_gt(path, expected={"h": 8})
    with pytest.raises(DataFormatError, match="teacher_step=11"):
        load_pseudo_gt(path, expected={"teacher_step": 400})
    payload = torch.load(path, weights_only=True)
    payload["std"] = payload["std"][:, :5]
    torch.save(payload, other)
    with pytest.raises(DataFormatError, match="inconsistent.*std"):
        load_pseudo_gt(other)
    payload = torch.load(path, weights_only=True)
    del payload["axes"]
    torch.save(payload, other)
    with pytest.raises(DataFormatError, match="lacks tensors \\['axes'\\]"):
        load_pseudo_gt(other)
