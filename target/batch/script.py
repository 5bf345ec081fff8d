"""A piecewise-linear operator script, shared by the batch and the sequential simulator.

:class:`PiecewiseScript` has exactly the semantics of the simulator's ``csv``
script (:mod:`hapticbox.target.device.operator`): θ_i is interpolated
linearly between breakpoints, ω_i is the segment's slope, the grasp flag is
the one of the segment's first row, and the last row is held (ω_i = 0).

Like the simulator's, it is a table, never a path: at most
:data:`~hapticbox.common.params.MAX_OPERATOR_ROWS` finite rows.
:meth:`PiecewiseScript.settings` gives it as ``sim.operator.*`` overrides
(``script = "csv"`` and the rows), so a sequential
:class:`~hapticbox.target.loop.loop.Loop` on a
:class:`~hapticbox.target.device.sim.SimDevice` follows the same intended
angle as the batch; :meth:`PiecewiseScript.from_rows` builds one from a set's
``sim.operator.rows``. :meth:`PiecewiseScript.write_csv` still writes a CSV
file for a user's own set (read beside the set file by
:meth:`~hapticbox.common.params.ParameterSet.load`).

:class:`ScriptSet` gives each point of a batch its own script (the Z-width
excitations of :mod:`hapticbox.host.zwidth.cases`), sharing one grasp schedule.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from hapticbox.common.params import MAX_OPERATOR_ROWS, OperatorRows


class PiecewiseScript:
    """θ_i(t) [rad], ω_i(t) [rad/s] and the grasp, from rows ``(t, θ, grasped)``."""

    def __init__(self, rows: Sequence[tuple[float, float, bool]]) -> None:
        if not rows:
            raise ValueError("a script needs at least one row")
        if len(rows) > MAX_OPERATOR_ROWS:
            raise ValueError(f"a script has at most {MAX_OPERATOR_ROWS} rows, not {len(rows)}")
        self.t = [float(r[0]) for r in rows]
        self.theta = [float(r[1]) for r in rows]
        self.grasped = [bool(r[2]) for r in rows]
        if not all(math.isfinite(x) for x in self.t + self.theta):
            raise ValueError("script times and angles must be finite")
        if any(b <= a for a, b in zip(self.t, self.t[1:], strict=False)):
            raise ValueError("script times must increase")

    @classmethod
    def from_rows(cls, rows: OperatorRows) -> PiecewiseScript:
        """The script of a set's ``sim.operator.rows`` (no grasp column: always grasped)."""
        grasped = rows.grasped if rows.grasped else (True,) * len(rows.t)
        if len(rows.theta) != len(rows.t) or len(grasped) != len(rows.t):
            raise ValueError("t, theta and grasped need one value per row")
        return cls(list(zip(rows.t, rows.theta, grasped, strict=True)))

    def rows(self) -> OperatorRows:
        """The script as a set's ``sim.operator.rows``."""
        return OperatorRows(tuple(self.t), tuple(self.theta), tuple(self.grasped))

    def settings(self) -> dict[str, Any]:
        """``sim.operator.*`` overrides that run this script on the simulator
        (``ParameterSet.with_values``)."""
        return {
            "sim.operator.script": "csv",
            "sim.operator.rows": {
                "t": list(self.t),
                "theta": list(self.theta),
                "grasped": list(self.grasped),
            },
        }

    def __call__(self, t: float) -> tuple[float, float, bool]:
        i = bisect.bisect_right(self.t, t) - 1
        if i < 0:
            return self.theta[0], 0.0, self.grasped[0]
        if i >= len(self.t) - 1:
            return self.theta[-1], 0.0, self.grasped[-1]
        slope = (self.theta[i + 1] - self.theta[i]) / (self.t[i + 1] - self.t[i])
        return self.theta[i] + slope * (t - self.t[i]), slope, self.grasped[i]

    def write_csv(self, path: str | Path) -> Path:
        """The script as a CSV file (columns t, theta, grasped) for a user's set file."""
        p = Path(path)
        lines = ["t,theta,grasped"]
        lines += [f"{t!r},{th!r},{int(g)}" for t, th, g in zip(self.t, self.theta, self.grasped, strict=True)]
        p.write_text("\n".join(lines) + "\n")
        return p


class ScriptSet:
    """One script per point: ``scripts[index[p]]`` drives point p of a batch.

    ``__call__(t)`` gives ``(θ_i, ω_i, grasped)`` with θ_i, ω_i arrays of shape (G,)
    (rad, rad/s) and one grasp flag: the scripts must share their grasp schedule (the
    batch plant runs one), which is checked on the union of their breakpoints. While no
    script's value changes, the same tuple object is returned again (the plant compares
    intents by identity first).
    """

    def __init__(
        self, scripts: Sequence[PiecewiseScript], index: Sequence[int] | npt.NDArray[np.intp]
    ) -> None:
        if not scripts:
            raise ValueError("a script set needs at least one script")
        self.scripts = list(scripts)
        self.index = np.asarray(index, dtype=np.intp)
        if self.index.size and (self.index.min() < 0 or self.index.max() >= len(self.scripts)):
            raise ValueError(f"script indices must be in 0..{len(self.scripts) - 1}")
        times = sorted({t for s in self.scripts for t in s.t})
        probes = times + [0.5 * (a + b) for a, b in itertools.pairwise(times)] + [times[-1] + 1.0]
        for t in probes:
            flags = {s(t)[2] for s in self.scripts}
            if len(flags) > 1:
                raise ValueError(
                    f"the scripts of a set must share their grasp schedule (they differ at t = {t:g} s)"
                )
        self._key: tuple[tuple[float, float], ...] | None = None
        self._last: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], bool] | None = None

    def __call__(self, t: float) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], bool]:
        vals = [s(t) for s in self.scripts]
        key = tuple((v[0], v[1]) for v in vals)
        grasped = vals[0][2]
        last = self._last
        if last is not None and key == self._key and last[2] == grasped:
            return last
        th = np.array([v[0] for v in vals])[self.index]
        om = np.array([v[1] for v in vals])[self.index]
        out = (th, om, grasped)
        self._key = key
        self._last = out
        return out
