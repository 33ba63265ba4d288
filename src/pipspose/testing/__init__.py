"""Helpers that tests import (and users may, to check their own layers).

* :mod:`pipspose.testing.equivariance`: :func:`assert_equivariant`,
  :func:`equivariance_error`, :func:`equivariance_report` (rotate in float64, compare
  ``f(g x)`` with ``g f(x)`` for points, vector-neuron features and invariant scalars).
* :mod:`pipspose.testing.mini_run`: tiny synthetic datasets and run folders built in
  seconds: :func:`mini_preset`, :func:`make_mini_data`, :func:`make_random_run`
  (random-weight checkpoints), :func:`make_trained_run` (a 2-step ``train``).
* :func:`torch_threads`: torch's thread count for a block (test fixtures train on one).
"""

from pipspose.testing.equivariance import (
    EquivarianceReport,
    assert_equivariant,
    equivariance_error,
    equivariance_report,
)
from pipspose.testing.mini_run import (
    MINI_EVAL,
    N_POINTS,
    MiniRun,
    make_mini_data,
    make_random_run,
    make_trained_run,
    mini_preset,
)
from pipspose.testing.threads import torch_threads

__all__ = [
    "MINI_EVAL",
    "N_POINTS",
    "EquivarianceReport",
    "MiniRun",
    "assert_equivariant",
    "equivariance_error",
    "equivariance_report",
    "make_mini_data",
    "make_random_run",
    "make_trained_run",
    "mini_preset",
    "torch_threads",
]
