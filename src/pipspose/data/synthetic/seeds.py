"""Stable per-frame random streams of the synthetic benchmark: a frame's generator
depends only on ``(seed, split, index, ...)``, so frames render identically in any
order, in any process."""

from __future__ import annotations

import hashlib

import torch

__all__ = ["frame_generator"]


def frame_generator(seed: int, *key: object) -> torch.Generator:
    """A generator seeded by a stable hash of ``(seed, *key)`` (no Python ``hash``, which
    is salted per process).

    >>> a = torch.rand(2, generator=frame_generator(0, "frame", "train", 3))
    >>> torch.equal(a, torch.rand(2, generator=frame_generator(0, "frame", "train", 3)))
    True
    """
    text = "/".join(str(k) for k in (seed, *key)).encode()
    return torch.Generator().manual_seed(
        int.from_bytes(hashlib.sha256(text).digest()[:8], "little") >> 1
    )
