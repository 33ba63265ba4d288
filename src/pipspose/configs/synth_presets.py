"""Sizes of the synthetic benchmark (:class:`SynthPreset`), its formats, splits and
pools (the generator is :mod:`pipspose.data.synthetic.generate`); no torch or trimesh
here, so the CLI parsers can read them."""

from __future__ import annotations

from dataclasses import dataclass, replace

from pipspose.errors import InputError

__all__ = [
    "FORMATS",
    "POOL_OF",
    "PRESETS",
    "SPLITS",
    "SYNTH_CATEGORIES",
    "TEST_SPLITS",
    "SynthPreset",
]

#: The test splits of the synthetic benchmark (ShapeNet-C's four challenging subsets,
#: :mod:`pipspose.data.synthetic.scenes`), named once.
TEST_SPLITS = ("test_holdout_pose", "test_novel_shape", "test_occlusion", "test_noise")

#: The procedural categories, in class-id order (the NOCS six, then the ShapeNet-C
#: extras); :data:`pipspose.data.synthetic.shapes.MAKERS` builds one mesh of each.
SYNTH_CATEGORIES = (
    "bottle", "bowl", "camera", "can", "laptop", "mug", "chair", "sofa", "airplane",
)  # fmt: skip
FORMATS = ("nocs", "bop")
SPLITS = ("train", *TEST_SPLITS)
#: Which instance pool each split draws from: unseen test instances with training
#: parameters, except the novel-shape subset.
POOL_OF = {s: "train" if s == "train" else "test" for s in SPLITS} | {"test_novel_shape": "novel"}


@dataclass(frozen=True)
class SynthPreset:
    """Size of a generated benchmark."""

    name: str
    categories: tuple[str, ...]
    """Categories of :mod:`pipspose.data.synthetic.shapes`."""
    frames: tuple[tuple[str, int], ...]
    """``(split, number of frames)`` for every split."""
    width: int = 160
    height: int = 120
    instances: int = 4
    """Shape instances per category in the training pool."""
    test_instances: int = 2
    """Instances per category in each of the test and novel pools."""
    scale: str = "shapenet_c"
    """``shapenet_c`` (one 1 m object) or ``tabletop`` (NOCS-style, several 0.1-0.3 m)."""
    objects_per_frame: tuple[int, int] = (1, 1)
    """Inclusive range of objects per tabletop frame."""
    chamfer_points: int = 2000
    """Surface samples per mesh for the Chamfer distance to the mean shape."""

    def with_test_frames(self, n: int) -> SynthPreset:
        """The same preset with ``n`` frames in every test split (train unchanged).

        Frames are seeded by ``(seed, split, index)``, so the training split and the
        first test frames stay byte-identical: a larger test set for runs already
        trained on the preset's data.

        >>> dict(PRESETS["tiny"].with_test_frames(60).frames)["test_noise"]
        60
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise InputError(f"test frames must be an int >= 1, got {n!r}")
        return replace(self, frames=tuple((s, k if s == "train" else n) for s, k in self.frames))

    def test_frames(self) -> dict[str, int]:
        """``{test split: frames}``."""
        return {s: k for s, k in self.frames if s != "train"}


def _frames(train: int, test: int) -> tuple[tuple[str, int], ...]:
    return tuple((s, train if s == "train" else test) for s in SPLITS)


PRESETS: dict[str, SynthPreset] = {
    # tiny: 160x120 keeps a frame at ~10-30 ms; 3 categories x 120 train frames of 6
    # shapes each (40 views of 4 shapes let the field memorise them), 15 per test.
    "tiny": SynthPreset("tiny", ("bottle", "laptop", "mug"), _frames(360, 15), instances=6),
    # cpu: the data of the ``cpu`` run preset: tiny's categories and image size with 4x
    # the training shapes and 4x the views (learning curves: with 6 shapes the field's
    # novel-shape error stayed far above its holdout error), 60 frames per test split.
    "cpu": SynthPreset("cpu", ("bottle", "laptop", "mug"), _frames(1440, 60), instances=24),
    "default": SynthPreset(
        "default",
        SYNTH_CATEGORIES,
        _frames(9000, 900),
        320,
        240,
        instances=100,
        test_instances=20,
    ),
    "tabletop": SynthPreset(
        "tabletop",
        SYNTH_CATEGORIES[:6],
        _frames(1200, 120),
        320,
        240,
        instances=10,
        test_instances=4,
        scale="tabletop",
        objects_per_frame=(2, 3),
    ),
}
