"""In-memory training data of one category (or one BOP object) for the training stages.

Every stage (teacher, pseudo ground truth, sampler, student) trains on the same small
set of observed objects, so the set is read from disk once, subsampled to ``N`` points
per object and kept as tensors: a training step then costs no file I/O and a batch is a
pure function of the step's generator (:meth:`TrainingSet.pick`), which is what makes a
resumed run reproduce an uninterrupted one.

The sampling grid of an object (the teacher's query cube, PIPS' ``h^3`` voxel grid) is
centred at the mean of its observed points and has side ``2 x`` a diagonal (DESIGN.md,
"Training"). Which diagonal is a decision:

* **category level** (NOCS layout): the *category mean* box diagonal of the training
  split, the same for every object, because at test time the object's own scale is
  unknown; a test split is loaded with ``diagonal=`` the training set's value.
* **instance level** (BOP layout): the known model's own diagonal ``s``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pipspose.data.bop import BopDataset
from pipspose.data.nocs import NocsDataset
from pipspose.data.types import Sample
from pipspose.errors import DataFormatError, InputError
from pipspose.geometry.symmetry import NOCS_CLASS_IDS
from pipspose.nn.colour import rgb_input_dim, sample_colour_features
from pipspose.nn.pointops import farthest_point_sampling

__all__ = [
    "DEFAULT_SYM_STEPS",
    "TrainingSet",
    "pick_indices",
    "load_training_set",
    "training_set_from_samples",
    "nocs_split_folder",
]

log = logging.getLogger(__name__)

#: Steps a continuous symmetry axis is cut into for the symmetry-aware losses
#: (every 30 degrees; the coordinate error of the best of them is at most
#: ``sin(15 deg) ~ 0.26`` of the radius off the continuous minimum, and the loss only
#: needs the right basin).
DEFAULT_SYM_STEPS = 12


@dataclass
class TrainingSet:
    """The objects of one category (or BOP object) of one split, as tensors.

    Attributes:
        points: ``(S, N, 3)`` float32 observed points, camera frame, metres.
        R: ``(S, 3, 3)`` ground-truth rotations, object to camera.
        t: ``(S, 3)`` translations, metres.
        s: ``(S,)`` box diagonals (NOCS scale), metres.
        size: ``(S, 3)`` box extents, metres.
        sym_rotations: ``(S or 1, M, 3, 3)`` symmetry rotations of the canonical frame,
            identity first (continuous axes discretised; rows of non-symmetric objects
            in a mixed set are padded with the identity, which changes no minimum).
        grid_centre: ``(S, 3)`` mean of each object's observed points.
        grid_side: ``(S,)`` side of the sampling cube, ``2 x diagonal``.
        sources: ``S`` provenance strings (file and instance).
        category: the category name (NOCS) or ``"obj_<id>"`` (BOP).
        diagonal: the diagonal the grids use: the category mean (category level) or
            ``nan`` when every object uses its own (instance level).
        point_feats: ``(S, N, C)`` float32 per-point RGB features the field fuses
            (``RunConfig.rgb = "colour"``: :func:`pipspose.nn.colour.colour_features`
            of each point's pixel), or ``None`` (geometry only).
        pool: ``(S, P, 3)`` a larger set of each object's observed points (``P >= N``)
            that the field stages redraw ``N`` points from every step
            (:mod:`pipspose.training.augment`), or ``None`` (the fixed ``points``).
    """

    points: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    s: torch.Tensor
    size: torch.Tensor
    sym_rotations: torch.Tensor
    grid_centre: torch.Tensor
    grid_side: torch.Tensor
    sources: list[str] = field(default_factory=list)
    category: str = ""
    diagonal: float = float("nan")
    point_feats: torch.Tensor | None = None
    pool: torch.Tensor | None = None

    def __post_init__(self) -> None:
        S = self.points.shape[0]
        want = {
            "points": (S, None, 3),
            "R": (S, 3, 3),
            "t": (S, 3),
            "s": (S,),
            "size": (S, 3),
            "grid_centre": (S, 3),
            "grid_side": (S,),
        }
        for name, shape in want.items():
            x = getattr(self, name)
            if (
                not isinstance(x, torch.Tensor)
                or x.dim() != len(shape)
                or any(w is not None and w != d for w, d in zip(shape, x.shape))
            ):
                got = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
                raise InputError(f"TrainingSet.{name} must have shape {shape}, got {got}")
        sym = self.sym_rotations
        if sym.dim() != 4 or sym.shape[0] not in (1, S) or sym.shape[2:] != (3, 3):
            raise InputError(
                f"TrainingSet.sym_rotations must be ({S} or 1, M, 3, 3), got {tuple(sym.shape)}"
            )
        pf = self.point_feats
        if pf is not None and (
            not isinstance(pf, torch.Tensor)
            or pf.dim() != 3
            or pf.shape[:2] != self.points.shape[:2]
        ):
            got = tuple(pf.shape) if isinstance(pf, torch.Tensor) else type(pf).__name__
            raise InputError(
                f"TrainingSet.point_feats must have shape ({S}, {self.num_points}, C), got {got}"
            )
        pool = self.pool
        if pool is not None and (
            not isinstance(pool, torch.Tensor)
            or pool.dim() != 3
            or pool.shape[0] != S
            or pool.shape[2] != 3
        ):
            got = tuple(pool.shape) if isinstance(pool, torch.Tensor) else type(pool).__name__
            raise InputError(f"TrainingSet.pool must have shape ({S}, P, 3), got {got}")
        if len(self.sources) != S:
            raise InputError(f"TrainingSet.sources must have {S} entries, got {len(self.sources)}")

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def num_points(self) -> int:
        """``N``, points per object."""
        return int(self.points.shape[1])

    def index(self, idx: torch.Tensor) -> TrainingSet:
        """The objects ``idx`` (``(B,)`` int64) as a new set (``sym_rotations`` with a
        leading 1 stays shared)."""
        idx = torch.as_tensor(idx, dtype=torch.int64)
        sym = self.sym_rotations if self.sym_rotations.shape[0] == 1 else self.sym_rotations[idx]
        rows = {
            f.name: getattr(self, f.name)[idx]
            for f in fields(self)
            if f.name not in ("sym_rotations", "sources", "category", "diagonal")
            and getattr(self, f.name) is not None
        }
        return TrainingSet(
            **rows,
            sym_rotations=sym,
            sources=[self.sources[int(i)] for i in idx],
            category=self.category,
            diagonal=self.diagonal,
        )

    def to(self, device: torch.device | str) -> TrainingSet:
        """A copy with every tensor on ``device``."""
        tensors = {
            f.name: getattr(self, f.name).to(device)
            for f in fields(self)
            if isinstance(getattr(self, f.name), torch.Tensor)
        }
        return TrainingSet(
            **tensors, sources=list(self.sources), category=self.category, diagonal=self.diagonal
        )

    def pick(self, batch_size: int, generator: torch.Generator) -> torch.Tensor:
        """``(B,)`` indices of a batch: see :func:`pick_indices`."""
        return pick_indices(len(self), batch_size, generator)


def pick_indices(num: int, batch_size: int, generator: torch.Generator) -> torch.Tensor:
    """``(B,)`` int64 indices of a training batch, a pure function of the generator.

    Distinct objects when ``B <= num`` (a random permutation's first ``B``), otherwise
    every object once per full pass plus a random remainder, so no object is missed.

    >>> g = torch.Generator().manual_seed(0)
    >>> a = pick_indices(10, 4, g); g.manual_seed(0)  # doctest: +ELLIPSIS
    <torch._C.Generator object at ...>
    >>> torch.equal(a, pick_indices(10, 4, g)), len(set(a.tolist()))
    (True, 4)
    """
    if isinstance(num, bool) or not isinstance(num, int) or num < 1:
        raise InputError(f"num (objects in the set) must be a positive int, got {num!r}")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise InputError(f"batch_size must be a positive int, got {batch_size!r}")
    full, rest = divmod(batch_size, num)
    parts = [torch.randperm(num, generator=generator) for _ in range(full)]
    parts.append(torch.randperm(num, generator=generator)[:rest])
    return torch.cat(parts).to(torch.int64)


def _sym_tensor(samples: list[Sample], steps: int) -> torch.Tensor:
    mats = [np.asarray(smp.symmetry.discretised(steps), dtype=np.float64) for smp in samples]
    if all(m.shape == mats[0].shape and np.array_equal(m, mats[0]) for m in mats):
        return torch.as_tensor(mats[0][None], dtype=torch.float32)
    M = max(m.shape[0] for m in mats)
    padded = [np.concatenate([m, np.repeat(np.eye(3)[None], M - m.shape[0], 0)]) for m in mats]
    return torch.as_tensor(np.stack(padded), dtype=torch.float32)


def training_set_from_samples(
    samples: list[Sample],
    category: str,
    diagonal: float | None,
    sym_steps: int = DEFAULT_SYM_STEPS,
    side_factor: float = 2.0,
    rgb: str = "none",
    n_points: int | None = None,
) -> TrainingSet:
    """Stack loader samples of one category into a :class:`TrainingSet`.

    Args:
        samples: ``S >= 1`` samples with the same ``N``.
        diagonal: the grid diagonal in metres for every object (category level), or
            ``None`` for each object's own ``s`` (instance level).
        sym_steps: steps of a continuous symmetry axis.
        side_factor: grid side as a multiple of the diagonal (DESIGN.md: 2).
        rgb: ``"none"`` or ``"colour"`` (:attr:`TrainingSet.point_feats` from each
            sample's ``colors``; a sample without them is an error naming it).
        n_points: ``N`` when the samples hold a larger pool: ``points`` are then the
            pool's ``N`` farthest-point samples and :attr:`TrainingSet.pool` the pool
            (``None``: the samples' points, no pool).
    """
    if not samples:
        raise InputError(f"no samples of category {category!r} to build a training set from")
    ns = {smp.points.shape[0] for smp in samples}
    if len(ns) != 1:
        raise InputError(f"samples must all have the same number of points N, got {sorted(ns)}")
    f32 = torch.float32

    def stack(get: object) -> torch.Tensor:
        return torch.as_tensor(np.stack([get(smp) for smp in samples]), dtype=f32)  # type: ignore[operator]

    points = stack(lambda smp: smp.points)
    pool = None
    if n_points is not None and n_points < points.shape[1]:
        if rgb_input_dim(rgb) > 0:
            raise InputError("a point pool (pool_points > n_points) needs rgb='none'")
        pool = points
        idx = farthest_point_sampling(pool, n_points)
        points = torch.gather(pool, 1, idx[..., None].expand(-1, -1, 3))
    s = torch.tensor([float(smp.scale) for smp in samples], dtype=f32)
    if diagonal is not None and not (np.isfinite(diagonal) and diagonal > 0):
        raise InputError(f"diagonal must be a positive number of metres, got {diagonal!r}")
    diag = s if diagonal is None else torch.full_like(s, float(diagonal))
    feats = sample_colour_features(samples) if rgb_input_dim(rgb) > 0 else None
    return TrainingSet(
        points=points,
        R=stack(lambda smp: smp.R),
        t=stack(lambda smp: smp.t),
        s=s,
        size=stack(lambda smp: smp.size),
        sym_rotations=_sym_tensor(samples, sym_steps),
        grid_centre=points.mean(dim=1),
        grid_side=side_factor * diag,
        sources=[smp.source for smp in samples],
        category=category,
        diagonal=float("nan") if diagonal is None else float(diagonal),
        point_feats=feats,
        pool=pool,
    )


def nocs_split_folder(data_dir: Path, split: str) -> tuple[Path, str]:
    """The folder and kind of a split of a NOCS-layout dataset: ``CAMERA/<split>``
    (the synthetic benchmark, CAMERA25) or ``Real/<split>`` (REAL275)."""
    for sub, kind in (("CAMERA", "camera"), ("Real", "real")):
        if (data_dir / sub / split).is_dir():
            return data_dir / sub / split, kind
    have = sorted(
        f"{p.parent.name}/{p.name}"
        for sub in ("CAMERA", "Real")
        for p in (data_dir / sub).glob("*")
        if p.is_dir()
    )
    raise DataFormatError(
        data_dir, f"no split {split!r} (expected CAMERA/{split} or Real/{split}; found {have})"
    )


def _frame_classes(meta: Path) -> dict[int, int]:
    out = {}
    for line in meta.read_text().splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].isdigit() and parts[1].isdigit():
            out[int(parts[0])] = int(parts[1])
    return out


def _nocs_samples(
    data_dir: Path, split: str, category: str, n_points: int, seed: int, progress: bool
) -> tuple[list[Sample], Path]:

    if category not in NOCS_CLASS_IDS or category == "BG":
        names = [c for c in NOCS_CLASS_IDS if c != "BG"]
        raise InputError(f"unknown NOCS category {category!r}; expected one of {names}")
    folder, kind = nocs_split_folder(data_dir, split)
    ds = NocsDataset(folder, kind=kind, n_points=n_points, sampling="fps", seed=seed)
    cid = NOCS_CLASS_IDS[category]
    classes = {}
    keep = []
    for i, (f, inst) in enumerate(ds.items):
        if f not in classes:
            ref = ds.frames[f]
            classes[f] = _frame_classes(ref.folder / f"{ref.index:04d}_meta.txt")
        if classes[f].get(inst) == cid:
            keep.append(i)
    if not keep:
        found = sorted({c for cl in classes.values() for c in cl.values()})
        raise DataFormatError(
            folder,
            f"no instance of category {category!r} (class id {cid}); class ids present: {found}",
        )
    desc = f"load {split}/{category}"
    return [ds[i] for i in tqdm(keep, desc=desc, disable=not progress, leave=False)], folder


def _bop_samples(
    data_dir: Path, split: str, category: str, n_points: int, seed: int, progress: bool
) -> tuple[list[Sample], Path]:

    try:
        obj_id = int(category.removeprefix("obj_"))
    except ValueError:
        raise InputError(f"a BOP category must be 'obj_<id>' or '<id>', got {category!r}") from None
    ds = BopDataset(data_dir, split=split, n_points=n_points, sampling="fps", seed=seed)
    keep = [i for i, item in enumerate(ds.items) if item.obj_id == obj_id]
    if not keep:
        found = sorted({item.obj_id for item in ds.items})
        raise DataFormatError(data_dir / split, f"no instance of object {obj_id}; ids: {found}")
    desc = f"load {split}/obj_{obj_id}"
    return [ds[i] for i in tqdm(keep, desc=desc, disable=not progress, leave=False)], data_dir


def load_training_set(
    data_dir: Path | str,
    split: str,
    category: str,
    n_points: int,
    generator: torch.Generator,
    fmt: str = "nocs",
    diagonal: float | None = None,
    sym_steps: int = DEFAULT_SYM_STEPS,
    progress: bool = False,
    rgb: str = "none",
    pool_points: int = 0,
) -> TrainingSet:
    """Every instance of one category (NOCS) or object (BOP) of a split, in memory.

    Args:
        data_dir: the dataset root (what ``pipspose data synth --out`` wrote).
        split: ``"train"``, ``"test_holdout_pose"``, ... (NOCS: ``CAMERA/<split>`` or
            ``Real/<split>``; BOP: ``<split>/``).
        category: NOCS category name, or BOP ``"obj_<id>"``.
        n_points: ``N`` (farthest-point subsampling, seeded per item).
        generator: draws the loader's seed, so the same generator state gives the
            same points.
        fmt: ``"nocs"`` (category level) or ``"bop"`` (instance level).
        diagonal: grid diagonal in metres; ``None``: the split's category mean
            (``nocs``) or each object's own (``bop``). Pass the training set's
            :attr:`TrainingSet.diagonal` when loading a test split.
        rgb: the run's RGB input (``"none"`` | ``"colour"``, :mod:`pipspose.nn.colour`).
        pool_points: ``P > N`` also keeps a pool of ``P`` points per object
            (:attr:`TrainingSet.pool`); 0: none.
    Returns:
        :class:`TrainingSet` with ``points (S, N, 3)``.
    """
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise DataFormatError(data_dir, "dataset folder not found (run `pipspose data synth`?)")
    if isinstance(n_points, bool) or not isinstance(n_points, int) or n_points < 1:
        raise InputError(f"n_points must be a positive int, got {n_points!r}")
    seed = int(torch.randint(0, 2**31 - 1, (1,), generator=generator))
    n_load = max(n_points, pool_points)
    if fmt == "nocs":
        samples, where = _nocs_samples(data_dir, split, category, n_load, seed, progress)
        if diagonal is None:
            diagonal = float(np.mean([smp.scale for smp in samples]))
    elif fmt == "bop":
        samples, where = _bop_samples(data_dir, split, category, n_load, seed, progress)
        category = f"obj_{int(category.removeprefix('obj_')):06d}"
    else:
        raise InputError(f"fmt must be 'nocs' or 'bop', got {fmt!r}")
    log.info("%s: %d objects of %s, N=%d", where, len(samples), category, n_points)
    return training_set_from_samples(
        samples, category, diagonal, sym_steps, rgb=rgb, n_points=n_points
    )
