"""Helpers that tests import (and users may, to check their own layers).

* :mod:`pipspose.testing.equivariance`: :func:`assert_equivariant`,
  :func:`equivariance_error`, :func:`equivariance_report` (rotate in float64, compare
  ``f(g x)`` with ``g f(x)`` for points, vector-neuron features and invariant scalars).
* :func:`torch_threads`: torch's thread count for a block (test fixtures train on one).
"""

from pipspose.testing.equivariance import (
    EquivarianceReport,
    assert_equivariant,
    equivariance_error,
    equivariance_report,
)
from pipspose.testing.threads import torch_threads

__all__ = [
    "EquivarianceReport",
    "assert_equivariant",
    "equivariance_error",
    "equivariance_report",
    "torch_threads",
]
