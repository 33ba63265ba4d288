"""Checked torch device names: a bad ``--device`` is refused before any work is done.

``torch.device("gpu0")`` raises a bare ``RuntimeError`` from deep inside a command, and
``"cuda"`` on a machine without CUDA used to be found only when training started (after
the data of an experiment had been rendered). :func:`check_device` says what is wrong up
front; :func:`device_arg` is the same check as an ``argparse`` ``type``.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from pipspose.errors import InputError

if TYPE_CHECKING:
    import torch

__all__ = ["check_device", "device_arg"]


def check_device(name: str | torch.device, what: str = "device") -> torch.device:
    """The torch device ``name``, checked.

    Args:
        name: ``"cpu"``, ``"cuda"``, ``"cuda:N"`` (or a ``torch.device``).
        what: how the error names the value (``"--device"``).
    Returns:
        ``torch.device``.
    Raises:
        InputError: an unparsable name, a CUDA device where torch sees no CUDA, or an
            index past the visible CUDA devices.

    >>> check_device("cpu")
    device(type='cpu')
    """
    import torch  # here, not at module level: the CLI parsers import this module

    if isinstance(name, torch.device):
        dev = name
    else:
        try:
            dev = torch.device(str(name))
        except (RuntimeError, TypeError):
            raise InputError(
                f"{what} {name!r} is not a torch device; expected cpu, cuda or cuda:N"
            ) from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise InputError(
                f"{what} {str(name)!r}: torch sees no CUDA device on this machine (torch "
                f"{torch.__version__}); use cpu, or a CUDA build of torch on a GPU machine"
            )
        n = torch.cuda.device_count()
        if dev.index is not None and dev.index >= n:
            raise InputError(f"{what} {str(name)!r}: only {n} CUDA device(s) (0..{n - 1})")
    elif dev.type != "cpu":
        raise InputError(f"{what} {str(name)!r}: only cpu and cuda devices are supported")
    return dev


def device_arg(value: str) -> str:
    """``argparse`` ``type`` for ``--device``: the value itself when
    :func:`check_device` accepts it, else an ``ArgumentTypeError`` with its reason
    (``"cpu"`` is accepted without importing torch, so ``--help`` stays fast)."""
    if value == "cpu":
        return value
    try:
        check_device(value, "device")
    except InputError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return value
