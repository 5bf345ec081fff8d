"""A piecewise-linear operator script, shared by the batch and the sequential simulator.

:class:`PiecewiseScript` has exactly the semantics of the simulator's ``csv``
script (:mod:`hapticbox.target.device.operator`): θ_i is interpolated
linearly between breakpoints, ω_i is the segment's slope, the grasp flag is
the one of the segment's first row, and the last row is held (ω_i = 0).
:meth:`PiecewiseScript.write_csv` writes it as such a file, so a sequential
:class:`~hapticbox.target.loop.loop.Loop` on a
:class:`~hapticbox.target.device.sim.SimDevice` (``sim.operator.script =
"csv"``) follows the same intended angle as the batch.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from pathlib import Path


class PiecewiseScript:
    """θ_i(t) [rad], ω_i(t) [rad/s] and the grasp, from rows ``(t, θ, grasped)``."""

    def __init__(self, rows: Sequence[tuple[float, float, bool]]) -> None:
        if not rows:
            raise ValueError("a script needs at least one row")
        self.t = [float(r[0]) for r in rows]
        self.theta = [float(r[1]) for r in rows]
        self.grasped = [bool(r[2]) for r in rows]
        if any(b <= a for a, b in zip(self.t, self.t[1:], strict=False)):
            raise ValueError("script times must increase")

    def __call__(self, t: float) -> tuple[float, float, bool]:
        i = bisect.bisect_right(self.t, t) - 1
        if i < 0:
            return self.theta[0], 0.0, self.grasped[0]
        if i >= len(self.t) - 1:
            return self.theta[-1], 0.0, self.grasped[-1]
        slope = (self.theta[i + 1] - self.theta[i]) / (self.t[i + 1] - self.t[i])
        return self.theta[i] + slope * (t - self.t[i]), slope, self.grasped[i]

    def write_csv(self, path: str | Path) -> Path:
        """The script as a ``csv`` operator file (columns t, theta, grasped)."""
        p = Path(path)
        lines = ["t,theta,grasped"]
        lines += [f"{t!r},{th!r},{int(g)}" for t, th, g in zip(self.t, self.theta, self.grasped, strict=True)]
        p.write_text("\n".join(lines) + "\n")
        return p
