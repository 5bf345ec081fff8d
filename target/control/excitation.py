"""The excitation mode: open-loop knob torque from a table, for commissioning and identification.

``controller.mode = "excitation"`` plays the set's ``[controller.excitation]`` table
(t_i s, τ_i N·m at the knob, i = 0 … n − 1) as the knob torque, on the loop's own time
base t = k·T (k ticks since the last START, T = 1/``loop.rate``):

    τ(t) = τ_i + (τ_{i+1} − τ_i)·(t − t_i)/(t_{i+1} − t_i)   for t_i ≤ t ≤ t_{i+1}
    τ(t) = 0                                                 for t < t_0 or t > t_{n−1}

(an empty table is τ ≡ 0). The time base restarts at every START: the loop resets the
controller on IDLE → RUNNING, so a table always plays from its first row.

**Velocity guard.** Once |θ̂̇| > ω_g (``controller.excitation.velocity_guard``, rad/s) the
output is zero and stays zero until the next START, whatever the table says: a free knob
driven open-loop must never run away (the safety layer's velocity limit, which faults,
still sits above it). A NaN velocity does not trip it.

The output goes through the safety layer like every mode's (torque limit, velocity limit,
soft start, watchdog). ``tau_ref`` carries −τ(t), what a transducer on a held knob
would read (the open-loop impedance convention, τ_knob = −τ_ref). Nothing is allocated
per update; the table's cursor only moves forward, so an update costs O(1) amortised.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping, Sequence

from hapticbox.common.params import ControllerParams
from hapticbox.common.settings import SettingValue
from hapticbox.target.control.environment import Environment
from hapticbox.target.control.modes import Controller
from hapticbox.target.estimation.base import Estimate


class Excitation(Controller):
    """Open-loop τ(t) from ``[controller.excitation]`` (module docstring), guarded by |θ̂̇| ≤ ω_g."""

    name = "excitation"
    description = (
        "open-loop knob torque τ(t) from [controller.excitation] (t from START, piecewise linear, "
        "zero outside the table); zero until the next START once |θ̂̇| > velocity_guard"
    )
    code = 3
    gains = ("excitation",)
    batch = False
    uses_acceleration = False

    @classmethod
    def from_params(
        cls, p: ControllerParams, settings: Mapping[str, SettingValue], env: Environment, period: float
    ) -> Controller:
        x = p.excitation
        return cls(env, period, x.t, x.torque, x.velocity_guard)

    def __init__(
        self,
        env: Environment,
        period: float,
        t: Sequence[float],
        torque: Sequence[float],
        velocity_guard: float,
    ) -> None:
        super().__init__(env, period)
        self.times = tuple(float(v) for v in t)  # s, increasing (the set checked it)
        self.torques = tuple(float(v) for v in torque)  # N·m at the knob
        self.n_rows = min(len(self.times), len(self.torques))
        self.velocity_guard = float(velocity_guard)  # ω_g, rad/s
        self.t_end = self.times[self.n_rows - 1] if self.n_rows else 0.0
        self.reset()

    def reset(self) -> None:
        """A START: the table plays again from t = 0, the guard re-armed."""
        super().reset()
        self.ticks = 0  # k, ticks since the last START
        self.row = 0  # the segment cursor i (t_i ≤ t)
        self.guarded = False  # the velocity guard has tripped since the last START
        self.torque = 0.0  # τ(t) of the last update (before the guard), N·m

    def carry_over(self, previous: Controller) -> None:
        """A live deploy (``hbox set``) while a table plays: its clock runs on and a tripped
        velocity guard stays tripped until the next START (a new set must not replay the table
        on a knob the guard stopped). The segment cursor is found again in the new table."""
        if isinstance(previous, Excitation):
            self.ticks = previous.ticks
            self.guarded = previous.guarded
            t = self.ticks * self.period
            self.row = max(0, bisect.bisect_right(self.times, t) - 1) if self.n_rows else 0

    def update(self, est: Estimate, tau_meas: float) -> float:
        t = self.ticks * self.period
        self.ticks += 1
        n = self.n_rows
        ts = self.times
        tau = 0.0
        if n and ts[0] <= t <= self.t_end:
            i = self.row
            while i + 2 <= n and ts[i + 1] <= t:
                i += 1
            self.row = i
            if i + 1 < n:
                t0 = ts[i]
                tau0 = self.torques[i]
                tau = tau0 + (self.torques[i + 1] - tau0) * (t - t0) / (ts[i + 1] - t0)
            else:
                tau = self.torques[i]
        self.torque = tau
        if abs(est.velocity) > self.velocity_guard:
            self.guarded = True
        if self.guarded:
            tau = 0.0
        self.tau_ref = -tau
        return tau

    def internals(self) -> dict[str, float]:
        return {
            "tau_ref": self.tau_ref,
            "theta_ref": self.theta_ref,
            "table_torque": self.torque,
            "guarded": float(self.guarded),
        }
