"""A mug's symmetry after a cut-out: the handle test against the generator's part ids,
the survival rule, the symmetry rows, and the stage batch with the option on and off."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pipspose.configs import field_preset
from pipspose.configs.run_presets import RunConfig, run_preset
from pipspose.data.synthetic.shapes import PART_HANDLE, make_shape, sample_params
from pipspose.geometry.rotations import random_rotations
from pipspose.geometry.symmetry import NOCS_MUG_ID, Symmetry
from pipspose.training.augment import CloudAugment, augment_clouds, augment_clouds_indexed
from pipspose.training.data import load_training_set
from pipspose.training.handle_cut import cut_view_symmetry, handle_mask, handle_survives
from pipspose.training.stages import TeacherStage
from pipspose.training.trainer import step_generator


def _mug_faces(seed: int, split: str = "train") -> tuple[torch.Tensor, np.ndarray, torch.Tensor]:
    """Face centres of a procedural mug (canonical), their handle labels, its extents."""
    mesh = make_shape("mug", sample_params("mug", split, torch.Generator().manual_seed(seed)))
    pts = torch.tensor(np.array(mesh.triangles_center), dtype=torch.float64)
    is_handle = np.asarray(mesh.metadata["part_ids"]) == PART_HANDLE
    return pts, is_handle, torch.tensor(np.array(mesh.extents), dtype=torch.float64)


@pytest.mark.parametrize(("seed", "split"), [(0, "train"), (1, "train"), (2, "novel")])
def test_handle_mask_matches_the_generators_part_ids(seed: int, split: str) -> None:
    pts, is_handle, ext = _mug_faces(seed, split)
    mask = handle_mask(pts[None], ext[None])[0].numpy()
    assert not (mask & ~is_handle).any()  # no body point is called handle
    assert (mask & is_handle).sum() >= 0.7 * is_handle.sum()  # most of the handle found


def test_handle_mask_finds_a_handle_turned_to_minus_x() -> None:
    pts, is_handle, ext = _mug_faces(0)
    turned = pts * torch.tensor([-1.0, 1.0, -1.0], dtype=torch.float64)  # half turn about y
    mask = handle_mask(turned[None], ext[None])[0].numpy()
    assert not (mask & ~is_handle).any() and (mask & is_handle).sum() >= 0.7 * is_handle.sum()


def test_handle_mask_is_empty_for_a_round_body() -> None:
    pts, _, ext = _mug_faces(0)
    square = ext.clone()
    square[0] = square[2]  # a box as wide as it is deep: no handle along x
    assert not handle_mask(pts[None], square[None]).any()


def test_handle_survives_counts_distinct_points_and_the_5_percent_rule() -> None:
    h = torch.zeros(1, 100, dtype=torch.bool)
    h[0, :60] = True  # 60 handle points: 3 must survive
    two = torch.tensor([[0, 0, 1, 1, 70, 71]])
    three = torch.tensor([[0, 1, 2, 70, 71, 72]])
    assert handle_survives(h, two).tolist() == [False]
    assert handle_survives(h, three).tolist() == [True]


def test_cut_view_symmetry_replaces_only_lost_rows() -> None:
    pts, is_handle, ext = _mug_faces(0)
    R = random_rotations(2, torch.Generator().manual_seed(0), dtype=torch.float64)
    t = torch.tensor([[0.0, 0.0, 1.5], [0.1, 0.0, 1.6]], dtype=torch.float64)
    s = torch.tensor([1.0, 0.5], dtype=torch.float64)
    pool = s[:, None, None] * pts[None] @ R.transpose(1, 2) + t[:, None]
    handle_idx, body_idx = np.flatnonzero(is_handle), np.flatnonzero(~is_handle)
    assert len(handle_idx) >= 50
    kept = torch.as_tensor(np.stack([handle_idx[:50], body_idx[:50]]))  # 1 keeps no handle
    hidden = torch.as_tensor(Symmetry.from_nocs_class(NOCS_MUG_ID, 0).discretised(12))
    frame = torch.eye(3, dtype=torch.float64)[None, None]
    out = cut_view_symmetry(pool, R, t, s, ext[None] * s[:, None], frame, kept, hidden)
    assert out.shape == (2, 12, 3, 3)
    assert torch.equal(out[0], torch.eye(3, dtype=torch.float64).expand(12, 3, 3))
    assert torch.allclose(out[1], hidden)


def test_indexed_augment_draws_the_same_cloud() -> None:
    pool = torch.randn(3, 200, 3) * 0.1 + torch.tensor([0.0, 0.0, 1.5])
    cfg = CloudAugment(occlusion_prob=0.7, min_visible=0.1, depth_noise=0.005)
    a = augment_clouds(pool, 64, torch.Generator().manual_seed(3), cfg)
    b, idx = augment_clouds_indexed(pool, 64, torch.Generator().manual_seed(3), cfg)
    assert torch.equal(a, b) and idx.shape == (3, 64)


def test_run_config_switch_reaches_the_augment_and_is_off_by_default() -> None:
    cfg = run_preset("cpu")
    assert not RunConfig().handle_symmetry and not run_preset("tiny").handle_symmetry
    for flag in (False, True):
        aug = cfg.replace(handle_symmetry=flag).augment()
        assert aug is not None and aug.handle_symmetry is flag


def test_stage_batch_gives_cut_mugs_the_hidden_handle_rows(mini_data: Path) -> None:
    vn = field_preset("tiny", backbone="vn", channels=(8, 8, 16), neighbors=6,
                      prop_channels=(16,), head_hidden=(32,))  # fmt: skip
    mugs = load_training_set(
        mini_data, "train", "mug", 96, torch.Generator().manual_seed(0), pool_points=192
    )
    hidden = torch.as_tensor(Symmetry.from_nocs_class(NOCS_MUG_ID, 0).discretised(12))
    cut = CloudAugment(occlusion_prob=1.0, min_visible=0.05)
    on = TeacherStage(mugs, vn, batch_size=4, num_queries=16,
                      augment=CloudAugment(1.0, 0.05, 0.0, handle_symmetry=True))  # fmt: skip
    off = TeacherStage(mugs, vn, batch_size=4, num_queries=16, augment=cut)
    seen_lost = seen_kept = changed = False
    for step in range(12):
        b_on, b_off = (st.batch(step, step_generator(0, step), 0, 1) for st in (on, off))
        assert torch.equal(b_on["points"], b_off["points"])  # the option changes no draw
        assert torch.equal(b_on["target"], b_off["target"])
        rows = b_on["sym"]
        frame = b_off["sym"].expand(4, -1, -1, -1)
        changed |= rows.shape[1] != frame.shape[1] or not torch.equal(rows, frame)
        assert rows.shape[0] == 4 and rows.shape[1] >= 12
        for r in rows:
            lost = torch.allclose(r[:12], hidden.to(r.dtype))
            seen_lost |= lost
            seen_kept |= not lost
    assert seen_lost and seen_kept and changed  # some cuts remove the handle, not all
    assert "handle_symmetry" in on.config_dict()["augment"]
    assert "handle_symmetry" not in off.config_dict()["augment"]  # old runs still resume


def test_handle_symmetry_leaves_other_categories_config_unchanged(mini_data: Path) -> None:
    """The option is a no-op for a laptop, so its stage config (what a resume checks)
    is the one of a run without it: laptop teachers made before it was on still resume."""
    vn = field_preset("tiny", backbone="vn", channels=(8, 8, 16), neighbors=6,
                      prop_channels=(16,), head_hidden=(32,))  # fmt: skip
    laptops = load_training_set(
        mini_data, "train", "laptop", 96, torch.Generator().manual_seed(0), pool_points=192
    )
    on = TeacherStage(laptops, vn, batch_size=4, num_queries=16,
                      augment=CloudAugment(1.0, 0.05, 0.0, handle_symmetry=True))  # fmt: skip
    off = TeacherStage(laptops, vn, batch_size=4, num_queries=16,
                       augment=CloudAugment(1.0, 0.05, 0.0))  # fmt: skip
    assert on.config_dict() == off.config_dict()
    assert on._hidden_handle is None
