"""The experiments of ``pipspose experiment NAME``: name -> ``module:function``.

Every experiment is a function ``run(ctx: ExperimentContext) -> ExperimentResult``
(see :mod:`pipspose.experiments.common`) in its own module, imported only when it is
run. The table is explicit (no decorator registry), so ``--help`` lists every name
without importing torch-heavy modules.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

from pipspose.errors import InputError

__all__ = ["EXPERIMENTS", "ExperimentSpec", "get_experiment", "experiment_names"]


@dataclass(frozen=True)
class ExperimentSpec:
    """One experiment: where its ``run`` function lives and what it reproduces."""

    name: str
    module: str
    """Dotted module path, e.g. ``pipspose.experiments.main``."""
    function: str
    """Name of ``run(ctx) -> ExperimentResult`` in that module."""
    help: str
    """One line for ``--help``: the paper table or figure it regenerates."""


_SPECS = (
    ExperimentSpec("main", "pipspose.experiments.main", "run",
                   "main comparison, category level (paper: ShapeNet-C table)"),
    ExperimentSpec("nocs_map", "pipspose.experiments.main", "run_nocs_map",
                   "NOCS mAP of the full method on the NOCS-format synthetic set (both IoUs)"),
    ExperimentSpec("instance", "pipspose.experiments.instance", "run",
                   "instance level on the BOP-format synthetic set (paper: LM-O table)"),
    ExperimentSpec("ablation", "pipspose.experiments.ablation", "run",
                   "ablation (paper: ablation table)"),
    ExperimentSpec("params_h", "pipspose.experiments.params", "run_h",
                   "voxel resolution h in {4, 8, 16, 32} (paper: voxel size table)"),
    ExperimentSpec("params_rho", "pipspose.experiments.params", "run_rho",
                   "target sparsity rho in {0.3, 0.2, 0.1, 0.05} (paper: sparsity table)"),
    ExperimentSpec("params_omega", "pipspose.experiments.params", "run_omega",
                   "pseudo-GT threshold omega at four values (paper: threshold table)"),
    ExperimentSpec("robustness", "pipspose.experiments.robustness", "run",
                   "the four test subsets, full method vs strongest baseline (robustness figure)"),
    ExperimentSpec("perturbation", "pipspose.experiments.robustness", "run_perturbation",
                   "Gaussian noise / dropout on the PIPS-S points at training and test"),
    ExperimentSpec("efficiency", "pipspose.experiments.efficiency", "run",
                   "query points, training time, accuracy: random vs PIPS-C vs PIPS-S "
                   "(statistics figure)"),
    ExperimentSpec("crosstask", "pipspose.experiments.crosstask", "run",
                   "SDF from depth with random vs PIPS-C points; sampler reused at instance level"),
    ExperimentSpec("queries", "pipspose.experiments.queries", "run",
                   "cross-evaluation: every main field queried at P_S, dense and observed "
                   "points (training points vs test-time points; not a table of the paper)"),
)  # fmt: skip

#: Every experiment by name, in the order of the paper.
EXPERIMENTS: dict[str, ExperimentSpec] = {s.name: s for s in _SPECS}


def experiment_names() -> list[str]:
    """The experiment names in paper order."""
    return list(EXPERIMENTS)


def get_experiment(name: str) -> Callable:
    """The ``run(ctx)`` function of experiment ``name``.

    Raises:
        InputError: unknown name, or its module is not installed (not written yet or a
            missing optional dependency).
    """
    spec = EXPERIMENTS.get(name)
    if spec is None:
        raise InputError(f"unknown experiment {name!r}; expected one of {experiment_names()}")
    try:
        mod = importlib.import_module(spec.module)
    except ModuleNotFoundError as err:
        raise InputError(
            f"experiment {name!r} is not available: its module {spec.module} could not be "
            f"imported ({err})"
        ) from None
    fn = getattr(mod, spec.function, None)
    if not callable(fn):
        raise InputError(f"experiment {name!r}: {spec.module} has no function {spec.function}")
    return fn
