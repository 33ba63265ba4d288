"""The configuration of a whole PIPS training run (teacher, pseudo ground truth and
sampler, student, per category) and its named presets.

One :class:`RunConfig` names everything ``pipspose train`` does: which data and
categories, the field and sampler configs, query counts, the three stages' trainer
settings and the PIPS hyper-parameters. The pseudo-GT threshold ``omega``, the grid
size ``h`` and the target sparsity ``rho`` live in :attr:`RunConfig.sampler` (a
:class:`~pipspose.models.sampler.SamplerConfig`) so there is one source for each; the
properties :attr:`RunConfig.omega`, :attr:`RunConfig.h`, :attr:`RunConfig.rho` read them.
The resolved config is written to ``RUN/run_config.json``; :meth:`RunConfig.from_dict`
reads it back.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from dataclasses import field as dc_field
from typing import Any

from pipspose.configs.augment_config import CloudAugment
from pipspose.configs.field_presets import FieldConfig, field_preset
from pipspose.configs.rgb_inputs import rgb_input_dim
from pipspose.configs.sampler_presets import SamplerConfig, sampler_preset
from pipspose.configs.serial import ConfigMixin
from pipspose.configs.trainer_config import TrainerConfig
from pipspose.errors import InputError

__all__ = ["LEGACY_DEFAULTS", "RUN_PRESETS", "SYNTH_PRESET", "RunConfig", "run_preset"]

#: RunConfig keys added after run folders were first written, with the value every
#: older run had: a ``run_config.json`` without the key is read as having this value
#: (so adding a setting does not make finished runs look like another config).
LEGACY_DEFAULTS: dict[str, Any] = {
    "rgb": "none",
    "pool_points": 0,
    "occlusion_prob": 0.0,
    "min_visible": 0.1,
    "depth_noise": 0.0,
    "handle_symmetry": False,
    "query_mix": [0.0, 0.0],
    "dense_near_sigma": 0.05,
    "coord_weight": 0.0,
    "input_scale": "rms",
    "val_data": "",
}

#: Query strategies of a student field (the ablation's switch) and those that need the
#: PIPS sampler.
STRATEGIES = ("dense", "near_surface", "observed", "pips_c", "pips_s", "pips_s_no_c")
PIPS_STRATEGIES = ("pips_c", "pips_s", "pips_s_no_c")
#: What ``pipspose train`` can run: one stage, or all three in order.
TRAIN_WHAT = ("teacher", "sampler", "student", "all")
_UNCERTAINTIES = ("anisotropic", "scalar", "none")


@dataclass(frozen=True)
class RunConfig(ConfigMixin):
    """Everything a ``pipspose train`` run needs (paper Sec. "Implementation")."""

    preset: str = "tiny"
    """Name of the preset this config was resolved from."""
    data: str = ""
    """Dataset root (``pipspose data synth --out``); set by ``--data``."""
    fmt: str = "nocs"
    """``"nocs"`` (category level, one network per category) or ``"bop"`` (instance
    level, one network per object, categories are ``obj_<id>``)."""
    categories: tuple[str, ...] = ("laptop",)
    """Categories (or BOP objects) to train, each separately as in the paper."""
    train_split: str = "train"
    """Split the training objects come from."""
    n_points: int = 256
    """N, observed points per object (farthest-point subsampled)."""
    field: FieldConfig = dc_field(default_factory=lambda: field_preset("tiny"))
    """Teacher field config (anisotropic uncertainty, the paper's backbone)."""
    sampler: SamplerConfig = dc_field(default_factory=lambda: sampler_preset("tiny"))
    """PIPS-C/PIPS-S and pseudo-GT config; holds ``omega``, ``h`` and ``rho``."""
    teacher_queries: int = 4096
    """Dense random queries per object and step of the teacher (paper: 4096)."""
    student_queries: int = 1024
    """Queries per object and step of the student (drawn from its strategy's set)."""
    batch_size: int = 4
    """Objects per step of the teacher and the student."""
    sampler_batch: int = 8
    """Objects per step of the sampler."""
    sampler_warmup: int = 0
    """PIPS-C-only steps before the PIPS-S losses switch on."""
    prior_std: float = 0.02
    """Prior std of Eq. (adv2) in canonical units (1 = the printed equation, which
    forces Sigma >= I; see :data:`pipspose.training.stages.DEFAULT_PRIOR_STD`)."""
    noise: float = 0.01
    """Std of the noise added to PIPS points in student training, as a fraction of the
    grid diagonal (1 cm on a 1 m object; the paper: "small", < 1 cm is harmless)."""
    pips_dropout: float = 0.0
    """Fraction of each object's PIPS points dropped at random per student step (the
    robustness study's training-time perturbation; 0 in every preset)."""
    near_surface_sigma: float = 0.01
    """Std of the near-surface baseline's offsets, fraction of the diagonal."""
    student_strategy: str = "pips_s"
    """Query strategy of the student (the ablation's switch)."""
    student_uncertainty: str = "anisotropic"
    """Uncertainty head and loss of the student: anisotropic (Eq. adv2), scalar
    (Eq. adv) or none (coordinate MSE)."""
    student_backbone: str = "so3"
    """Student encoder: so3 (the paper) or gcn3d (trained with random rotations)."""
    rotation_augment: bool = False
    """Rotate every object's camera frame by a random rotation at every teacher and
    student step (the canonical targets do not change). The so3 field is exactly
    equivariant only for its finite group, so on small training sets this is what lets
    it generalise to unseen views; the gcn3d ablation always uses it."""
    rgb: str = "none"
    """RGB input of the teacher and student fields: ``"none"`` (geometry only, every
    preset) or ``"colour"`` (each observed point's pixel colour, 3 channels,
    :mod:`pipspose.nn.colour`; the stand-in for the paper's DINOv2 features, whose
    weights are not shipped). Needs ``field.rgb_dim`` to match: use :meth:`with_rgb`.
    The sampler stays geometry-only."""
    pool_points: int = 0
    """P > N keeps P observed points per training object and redraws the N the fields
    read every step (:mod:`pipspose.training.augment`); 0: the N fixed points."""
    occlusion_prob: float = 0.0
    """With a pool: probability of an occlusion cut-out per object and step."""
    min_visible: float = 0.1
    """With a pool: smallest fraction of the pool an occlusion cut-out keeps."""
    depth_noise: float = 0.0
    """With a pool: largest depth-noise std added along the rays, metres."""
    handle_symmetry: bool = False
    """With a pool, mugs: a view whose cut-out removed the handle is trained as symmetric
    about y (the NOCS hidden-handle rule applied to the cut view); ``False``: the
    frame's own handle flag."""
    query_mix: tuple[float, float] = (0.0, 0.0)
    """``(near, inside)`` fractions of the teacher's dense queries drawn near the
    observed surface and inside the object's box (the rest uniform in the cube);
    ``(0, 0)`` is the paper's uniform cube."""
    dense_near_sigma: float = 0.05
    """Std of the near-surface dense queries, fraction of the diagonal."""
    coord_weight: float = 0.0
    """Weight of a coordinate MSE added to the uncertainty losses (0: Eq. adv2 alone)."""
    input_scale: str = "rms"
    """How the fields normalise their input: ``"rms"`` (the cloud's RMS radius; changes
    under occlusion) or ``"diagonal"`` (half the training set's diagonal, fixed)."""
    val_data: str = ""
    """A dataset root whose test splits validate the fields during training
    (``coord_rms`` curves in each stage's log); never the data a run is tested on.
    Empty: no validation."""
    sym_steps: int = 12
    """Steps a continuous symmetry axis is cut into for the symmetry-aware losses."""
    seed: int = 0
    """Seed of data loading and of every stage."""
    teacher: TrainerConfig = dc_field(default_factory=TrainerConfig)
    """Trainer settings of the teacher stage."""
    sampler_train: TrainerConfig = dc_field(default_factory=TrainerConfig)
    """Trainer settings of the sampler stage."""
    student: TrainerConfig = dc_field(default_factory=TrainerConfig)
    """Trainer settings of the student stage."""

    def __post_init__(self) -> None:
        if self.fmt not in ("nocs", "bop"):
            raise InputError(f"fmt must be 'nocs' or 'bop', got {self.fmt!r}")
        if not self.categories or not all(isinstance(c, str) and c for c in self.categories):
            raise InputError(f"categories must be non-empty names, got {self.categories!r}")
        if self.student_strategy not in STRATEGIES:
            raise InputError(
                f"student_strategy must be one of {list(STRATEGIES)}, got {self.student_strategy!r}"
            )
        if self.student_uncertainty not in _UNCERTAINTIES:
            raise InputError(
                f"student_uncertainty must be one of {list(_UNCERTAINTIES)}, "
                f"got {self.student_uncertainty!r}"
            )
        if self.student_backbone not in ("so3", "gcn3d", "vn"):
            raise InputError(
                f"student_backbone must be so3|gcn3d|vn, got {self.student_backbone!r}"
            )
        dim = rgb_input_dim(self.rgb)
        if self.field.rgb_dim != dim:
            raise InputError(
                f"rgb={self.rgb!r} needs field.rgb_dim={dim}, got {self.field.rgb_dim} "
                "(use RunConfig.with_rgb)"
            )
        if self.sampler.rgb_dim != 0:
            raise InputError(
                f"sampler.rgb_dim must be 0 (the sampler is trained on geometry only), "
                f"got {self.sampler.rgb_dim}"
            )
        if self.field.uncertainty != "anisotropic":
            raise InputError("field (the teacher's config) must have uncertainty='anisotropic'")
        for name in ("n_points", "teacher_queries", "student_queries", "batch_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InputError(f"{name} must be a positive int, got {v!r}")
        need = max(self.field.min_points(), self.sampler.min_points())
        if self.n_points < need:
            raise InputError(f"n_points={self.n_points} is below the networks' minimum {need}")
        if not 0 <= self.pips_dropout < 1:
            raise InputError(f"pips_dropout must be in [0, 1), got {self.pips_dropout}")
        if self.input_scale not in ("rms", "diagonal"):
            raise InputError(f"input_scale must be 'rms' or 'diagonal', got {self.input_scale!r}")
        if self.pool_points and self.pool_points < self.n_points:
            raise InputError(
                f"pool_points={self.pool_points} must be 0 or >= n_points={self.n_points}"
            )
        if not (0 <= self.occlusion_prob <= 1 and 0 < self.min_visible <= 1):
            raise InputError("occlusion_prob must be in [0, 1] and min_visible in (0, 1]")
        near, inside = self.query_mix
        if near < 0 or inside < 0 or near + inside > 1:
            raise InputError(
                f"query_mix must be 2 fractions >= 0 with sum <= 1, got {self.query_mix}"
            )
        if self.depth_noise < 0 or self.coord_weight < 0 or self.dense_near_sigma < 0:
            raise InputError("depth_noise, coord_weight and dense_near_sigma must be >= 0")
        if not (self.prior_std > 0 and self.noise >= 0 and self.near_surface_sigma >= 0):
            raise InputError("prior_std must be > 0, noise and near_surface_sigma >= 0")

    @property
    def omega(self) -> float:
        """Pseudo-GT threshold (see :attr:`SamplerConfig.omega_mode`)."""
        return self.sampler.omega

    @property
    def h(self) -> int:
        """Voxels per grid side."""
        return self.sampler.h

    @property
    def rho(self) -> float:
        """Target sparsity ``#P_S / #P_C``."""
        return self.sampler.rho

    def student_field(self) -> FieldConfig:
        """The student's field config: the teacher's sizes with the student's head
        and backbone."""
        changes: dict[str, Any] = dict(
            uncertainty=self.student_uncertainty, backbone=self.student_backbone
        )
        if self.student_backbone != self.field.backbone and "vn" in (
            self.student_backbone,
            self.field.backbone,
        ):
            # vn widths are not the five conv layers of so3 / gcn3d: the other
            # backbone gets its own default widths
            changes["channels"] = field_preset("medium").channels
        return self.field.replace(**changes)

    def augment(self) -> CloudAugment | None:
        """The per-step cloud augmentation of the field stages (``None`` without a
        point pool)."""
        if self.pool_points <= self.n_points:
            return None
        return CloudAugment(
            self.occlusion_prob, self.min_visible, self.depth_noise, self.handle_symmetry
        )

    def with_rgb(self, mode: str) -> RunConfig:
        """A copy with the RGB input ``mode`` and the field's ``rgb_dim`` set to match.

        >>> run_preset("tiny").with_rgb("colour").field.rgb_dim
        3
        """
        return self.replace(rgb=mode, field=self.field.replace(rgb_dim=rgb_input_dim(mode)))

    def with_max_steps(self, steps: int) -> RunConfig:
        """Every stage capped at ``steps`` steps (the ``--max-steps`` override).

        >>> run_preset("paper").with_max_steps(2).teacher.max_steps
        2
        """
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise InputError(f"max steps must be a positive int, got {steps!r}")

        def cap(t: TrainerConfig) -> TrainerConfig:
            return dataclasses.replace(
                t,
                max_steps=steps,
                log_every=min(t.log_every, steps),
                ckpt_every=min(t.ckpt_every, steps),
            )

        return self.replace(
            teacher=cap(self.teacher),
            sampler_train=cap(self.sampler_train),
            student=cap(self.student),
            sampler_warmup=min(self.sampler_warmup, steps // 2),
        )


def _trainer(steps: int, log_every: int, ckpt_every: int, lr: float = 1e-3) -> TrainerConfig:
    # also every 60 s of wall clock: an interrupted demo loses at most a minute of work
    # (checkpoints do not touch the RNG streams, so the numbers do not change)
    return TrainerConfig(
        max_steps=steps, lr=lr, log_every=log_every, ckpt_every=ckpt_every, ckpt_every_s=60.0
    )


_TINY = RunConfig(
    preset="tiny",
    categories=("laptop",),
    n_points=256,
    field=field_preset("tiny"),
    # h = 16: at h = 8 the tiny teacher's certain shell held ~7 voxels per object,
    # too few for a sparse P_S (measured, docs/decisions.md)
    sampler=sampler_preset("tiny", h=16, pgt_queries=16384),
    teacher_queries=512,
    student_queries=256,
    batch_size=4,
    sampler_batch=8,
    sampler_warmup=75,
    rotation_augment=True,
    teacher=_trainer(400, 20, 100),
    sampler_train=_trainer(300, 20, 100),
    # a snapshot every 100 student steps: the main page's equal-accuracy table
    student=dataclasses.replace(_trainer(400, 20, 100), snapshot_every=100),
)

_SMALL = _TINY.replace(
    preset="small",
    field=field_preset("tiny", group="I"),
    sampler=_TINY.sampler.replace(omega=0.8),
    teacher=_trainer(2000, 20, 500),
    student=_trainer(1000, 20, 250),
)


def _cosine(steps: int, val_every: int = 0, snapshot_every: int = 0) -> TrainerConfig:
    return TrainerConfig(
        max_steps=steps,
        snapshot_every=snapshot_every,
        lr=1e-3,
        lr_schedule="cosine",
        warmup_steps=50,
        log_every=20,
        ckpt_every=500,
        ckpt_every_s=60.0,
        val_every=val_every,
    )


# cpu: the best estimator this 2-core machine trains in its budget (docs/decisions.md,
# "The cpu preset"): the vn field (exactly equivariant, no group loop), 384 points redrawn
# every step from a pool of 768 with occlusion cut-outs and depth noise, three quarters
# of the teacher's queries near or inside the object, the input divided by half the
# category diagonal (not the occlusion-dependent RMS radius), a cosine schedule; data:
# the `cpu` synthetic preset (24 shapes, 480 views per category).
_CPU = RunConfig(
    preset="cpu",
    categories=("bottle", "laptop", "mug"),
    n_points=384,
    pool_points=768,
    occlusion_prob=0.6,
    min_visible=0.08,
    depth_noise=0.008,
    # mugs: a cut view that lost its handle trains as symmetric (session 15: validation
    # 5deg5cm 0.44 -> 0.54 for the mug, paired run; a no-op for other categories)
    handle_symmetry=True,
    query_mix=(0.5, 0.25),
    dense_near_sigma=0.05,
    input_scale="diagonal",
    field=field_preset("vn"),
    # 4096 pseudo-GT queries (tiny: 16384): the teacher labels 480 objects here, and at
    # 16384 that pass alone took ~20 CPU-min (2.5 s per object)
    sampler=sampler_preset("tiny", h=16, pgt_queries=4096),
    student_backbone="vn",
    teacher_queries=512,
    student_queries=256,
    batch_size=8,
    sampler_batch=8,
    sampler_warmup=75,
    # 8000 teacher steps (session 15): 5deg5cm on fresh data 0.47 -> 0.54 (laptop) and
    # 0.33 -> 0.44 (mug) over 4000, validation curves flat after 6000-7000 (docs/results/field.md)
    teacher=_cosine(8000, 500),
    sampler_train=_trainer(300, 20, 100),
    # snapshots every 500 student steps: the main comparison's accuracy at equal student
    # CPU time and the CPU each student needs to reach the dense one's accuracy
    student=_cosine(2000, 500, snapshot_every=500),
)

#: Synthetic data preset of each run preset (tiny data for the tiny runs, the full
#: ShapeNet-C-style benchmark otherwise).
SYNTH_PRESET = {
    "tiny": "tiny", "small": "tiny", "cpu": "cpu", "medium": "default", "paper": "default"
}  # fmt: skip


#: Named presets. ``tiny``: ``train all`` on the tiny synthetic data in <= 15 min on a
#: 2-core CPU (one category, measured in docs/performance.md); ``small``: the same data,
#: group I and more steps (about half an hour of ``train all`` here, and it learns pose);
#: ``cpu``: the CPU reference run and the shipped ``pretrained`` model (the ``vn`` field,
#: the augmented recipe above, 8000 teacher / 300 sampler / 2000 student steps on the
#: ``cpu`` synthetic data: about 2 CPU-hours of ``train all`` per category: teachers
#: 98-113 CPU-min measured beside other jobs, pseudo GT + sampler + student 16);
#: ``medium``: 3 categories at N = 512 with the ``cpu`` field preset (~20 CPU-hours of
#: ``train all``, measured; GPU or a long CPU run); ``paper``: the paper's sizes
#: (N = 1024, 4096 teacher queries, h = 8, rho = 0.1, omega = 0.5 on the
#: median-normalised trace, Adam lr 1e-3), GPU.
RUN_PRESETS: dict[str, RunConfig] = {
    "tiny": _TINY,
    # tiny with the conv group I (60 rotations) instead of T (12), and 5x / 2.5x the
    # teacher / student steps: the smallest preset measured to learn pose at all. With
    # rotation augmentation the T field could not fit its 120 training views (coordinate
    # MSE 0.65 after 2000 steps, 1.0 = trivial), the I field reached 0.006-0.026 and a
    # dense-query teacher pose of 22 deg median (docs/history.md). ~3x the CPU per step.
    # omega 0.8: this teacher's uncertainty is far more even (25 % quantile of the
    # trace at 0.79 x the median, vs 0.50 for tiny's), so omega 0.5 marked 2.6 % of the
    # voxels and PIPS-S fell back on all 120 objects; 0.8 gives tiny's ~25 %.
    "small": _SMALL,
    # Rebuilt in sessions 12-15 (issue 18; docs/decisions.md, "The field that estimates").
    # Until session 5 "cpu" held what is now "medium": measured at ~20 CPU-hours of
    # ``train all`` on this machine, not the "few hours" a CPU preset promises.
    "cpu": _CPU,
    "medium": RunConfig(
        preset="medium",
        categories=("bottle", "laptop", "mug"),
        n_points=512,
        field=field_preset("medium"),
        sampler=sampler_preset("cpu"),
        teacher_queries=2048,
        student_queries=512,
        batch_size=4,
        sampler_batch=8,
        sampler_warmup=200,
        teacher=_trainer(2000, 20, 200),
        sampler_train=_trainer(1000, 20, 200),
        student=_trainer(2000, 20, 200),
    ),
    "paper": RunConfig(
        preset="paper",
        categories=("bottle", "bowl", "camera", "can", "laptop", "mug"),
        n_points=1024,
        field=field_preset("paper"),
        sampler=sampler_preset("paper"),
        teacher_queries=4096,
        student_queries=1024,
        batch_size=16,
        sampler_batch=16,
        sampler_warmup=2000,
        teacher=_trainer(30000, 50, 1000),
        sampler_train=_trainer(10000, 50, 1000),
        student=_trainer(30000, 50, 1000),
    ),
}


def run_preset(name: str, **changes: Any) -> RunConfig:
    """The preset ``name`` of :data:`RUN_PRESETS`, optionally with fields changed.

    >>> run_preset("paper").n_points, run_preset("paper").rho, run_preset("paper").omega
    (1024, 0.1, 0.5)
    """
    if name not in RUN_PRESETS:
        raise InputError(f"unknown run preset {name!r}; expected one of {list(RUN_PRESETS)}")
    cfg = RUN_PRESETS[name]
    return cfg.replace(**changes) if changes else cfg
