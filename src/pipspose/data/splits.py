"""The test splits of the synthetic benchmark (ShapeNet-C's four challenging subsets,
:mod:`pipspose.data.synthetic.scenes`), named once."""

from __future__ import annotations

__all__ = ["TEST_SPLITS"]

TEST_SPLITS = ("test_holdout_pose", "test_novel_shape", "test_occlusion", "test_noise")
