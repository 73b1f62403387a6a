"""Seeded random streams (numpy only): every random draw of the project comes from
a Generator keyed by the scene seed and stable names, so a run is reproducible
and one draw's key never shifts another's."""

from __future__ import annotations

import zlib

import numpy as np

__all__ = ["stable_rng"]


def stable_rng(*keys: int | str) -> np.random.Generator:
    """A numpy Generator seeded from ints and strings (strings by zlib.CRC32: stable
    across runs and independent of PYTHONHASHSEED)."""
    ints = [k if isinstance(k, int) else zlib.crc32(k.encode()) for k in keys]
    return np.random.default_rng(ints)
