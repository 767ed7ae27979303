"""Stable sub-seeds: one 32-bit seed from ints and strings (the same across processes and runs)."""

from __future__ import annotations

import zlib

import numpy as np


def sub_seed(*parts) -> int:
    """A 32-bit seed from ints and strings (stable across processes and Python runs)."""
    ints = [p if isinstance(p, int) else zlib.crc32(str(p).encode()) for p in parts]
    return int(np.random.SeedSequence([int(i) & 0xFFFFFFFF for i in ints]).generate_state(1)[0])
