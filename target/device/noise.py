"""Counter-based noise: the same ``(seed, tick, stream)`` always gives the same number.

The simulator's step is a pure function, so its noise cannot come from a
hidden generator: each draw is a hash (SplitMix64) of the seed, the tick
index and a stream id, turned into a standard normal by Box–Muller. Runs are
bit-identical for a seed and replayable from any tick.
"""

from __future__ import annotations

import math

_MASK = (1 << 64) - 1


def _splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK
    return x ^ (x >> 31)


def uniform(seed: int, tick: int, stream: int) -> float:
    """A uniform number in (0, 1)."""
    h = _splitmix64(seed ^ _splitmix64((tick << 8) ^ stream))
    return ((h >> 11) + 0.5) * (1.0 / (1 << 53))


def gauss(seed: int, tick: int, stream: int) -> float:
    """A standard normal number (mean 0, variance 1)."""
    u1 = uniform(seed, tick, 2 * stream)
    u2 = uniform(seed, tick, 2 * stream + 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)
