"""The ``--grid`` spec of ``hbox zwidth``: which environment parameters are swept, and over what.

Syntax: comma-separated items ``NAME=START:STOP:COUNT`` (COUNT values from
START to STOP inclusive, evenly spaced) or ``NAME=VALUE`` (held fixed), with
NAME one of ``k`` (stiffness, N·m/rad), ``b`` (damping, N·m·s/rad) and ``I``
(inertia, N·m·s²/rad)::

    --grid b=0:3:100,I=0:0.01:100        # a 100 × 100 map of (b, I), k = 0
    --grid k=0:50:40,b=0:2:40,I=0.001    # (k, b) with I held at 0.001

One or two names may be swept (COUNT > 1); names not given are 0. The first
swept name is the map's x axis, the second its y axis. Values must be finite
and ≥ 0, STOP ≥ START, 1 ≤ COUNT ≤ 1000, each name at most once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import ParameterError

AXES = {"k": "stiffness", "b": "damping", "I": "inertia"}
UNITS = {"k": "N·m/rad", "b": "N·m·s/rad", "I": "N·m·s²/rad"}
MAX_COUNT = 1000


@dataclass(frozen=True)
class Axis:
    name: str
    values: tuple[float, ...]

    @property
    def swept(self) -> bool:
        return len(self.values) > 1


@dataclass(frozen=True)
class Grid:
    """Axes in the order given; :meth:`cells` lists every combination (x fastest)."""

    axes: tuple[Axis, ...]

    @property
    def swept(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.swept)

    def value(self, name: str) -> tuple[float, ...]:
        for a in self.axes:
            if a.name == name:
                return a.values
        return (0.0,)

    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.swept) or (1,)

    def cells(self) -> dict[str, npt.NDArray[np.float64]]:
        """Arrays k, b, I of length n_cells; the first swept axis varies fastest."""
        sw = self.swept
        fixed = {n: self.value(n)[0] for n in AXES}
        if not sw:
            return {n: np.array([v]) for n, v in fixed.items()}
        grids = np.meshgrid(*[np.array(a.values) for a in sw], indexing="xy" if len(sw) == 2 else "ij")
        out = {n: np.full(grids[0].size, v) for n, v in fixed.items()}
        for a, g in zip(sw, grids, strict=True):
            out[a.name] = g.ravel().astype(float)
        return out

    def size(self) -> int:
        return int(np.prod(self.shape()))


def _num(text: str, item: str, flag: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ParameterError([(flag, f"{item!r}: {text!r} is not a number")]) from None
    if not math.isfinite(v):
        raise ParameterError([(flag, f"{item!r}: {text!r} is not finite")])
    if v < 0:
        raise ParameterError([(flag, f"{item!r}: {text!r} is negative: values must be ≥ 0")])
    return v


def parse(spec: str, flag: str = "--grid") -> Grid:
    """Parse a grid spec (module doc); errors are :class:`ParameterError` naming ``flag``."""
    if not spec.strip():
        raise ParameterError([(flag, "empty: expected NAME=START:STOP:COUNT[,...] with NAME in k, b, I")])
    axes: list[Axis] = []
    seen: set[str] = set()
    for item in spec.split(","):
        item = item.strip()
        name, sep, rng = item.partition("=")
        name = name.strip()
        if not sep:
            raise ParameterError([(flag, f"{item!r} is not NAME=START:STOP:COUNT or NAME=VALUE")])
        if name not in AXES:
            raise ParameterError([(flag, f"{item!r}: unknown name {name!r}: must be one of k, b, I")])
        if name in seen:
            raise ParameterError([(flag, f"{item!r}: {name!r} is given twice")])
        seen.add(name)
        parts = rng.split(":")
        if len(parts) == 1:
            axes.append(Axis(name, (_num(parts[0], item, flag),)))
            continue
        if len(parts) != 3:
            raise ParameterError([(flag, f"{item!r}: expected START:STOP:COUNT")])
        start, stop = _num(parts[0], item, flag), _num(parts[1], item, flag)
        try:
            count = int(parts[2])
        except ValueError:
            raise ParameterError([(flag, f"{item!r}: COUNT {parts[2]!r} is not an integer")]) from None
        if not 1 <= count <= MAX_COUNT:
            raise ParameterError(
                [(flag, f"{item!r}: COUNT {count} is out of range: must be 1 to {MAX_COUNT}")]
            )
        if stop < start:
            raise ParameterError([(flag, f"{item!r}: STOP {stop:g} is below START {start:g}")])
        if count > 1 and stop == start:
            raise ParameterError([(flag, f"{item!r}: STOP equals START with COUNT {count}")])
        vals = tuple(float(v) for v in np.linspace(start, stop, count))
        axes.append(Axis(name, vals))
    g = Grid(tuple(axes))
    if len(g.swept) > 2:
        raise ParameterError(
            [(flag, f"{spec!r} sweeps {len(g.swept)} names: at most two (a map) may have COUNT > 1")]
        )
    return g
