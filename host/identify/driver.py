"""Play an excitation on a device and give back the record: the interface the fit consumes.

:class:`~.record.Player` is the whole contract: ``play(excitation) -> Record``. :class:`SimPlayer`
implements it on the simulated Haptic Box directly through the pure plant step
(:func:`hapticbox.target.device.plant.step`), seeded, in-process: the offline path of
``hbox identify --sim`` and of the tests. :class:`~.remote.TargetPlayer` implements the same
call on a running target over Zenoh (the target's excitation mode plays the signal as tables,
its velocity guard in place of :class:`~.signals.Guard`, and the telemetry becomes the
:class:`Record`), and :mod:`.fit` does not know the difference.

Timing convention (as the real loop): sample k is read at t_k = k·T, then the command
τ_k (N·m at the knob) is written and held until t_{k+1}. The reference sent is
u_k = τ_k / K_τ,declared (V), with K_τ,declared the torque per volt the device *declares*
(the nominal figure), not the plant's true one: the identification measures that.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from hapticbox.common.errors import IdentificationError
from hapticbox.common.params import ParameterSet, SimParams
from hapticbox.host.identify.record import FloatArray, IntArray, Player, Progress, Record
from hapticbox.host.identify.signals import Excitation, Guard
from hapticbox.target.device.plant import PlantModel, SimCommand, step

__all__ = ["FloatArray", "IntArray", "Player", "Progress", "Record", "SimPlayer", "nominal_torque_per_volt"]


def nominal_torque_per_volt() -> float:
    """The torque per volt the Haptic Box declares (the default set's plant), N·m/V."""
    return PlantModel(ParameterSet.default().sim).torque_per_volt()


class SimPlayer:
    """The simulated Haptic Box of ``sim`` (plant, hand, seed), stepped at ``rate`` Hz.

    Free plays run with the operator script ``release`` (nobody touches the knob), held plays
    with ``hold`` (the set's hand grasps at θ_i = 0). ``transducer=False`` plays a device
    without a transducer (the record has none). ``declared_torque_per_volt`` defaults to the
    nominal Haptic Box's.
    """

    def __init__(
        self,
        sim: SimParams,
        *,
        rate: float = 1000.0,
        transducer: bool = True,
        declared_torque_per_volt: float | None = None,
    ) -> None:
        if not (math.isfinite(rate) and rate > 0.0):
            raise IdentificationError(f"rate: {rate!r} must be a finite number of Hz > 0")
        self.sim = sim
        self.rate = rate
        self.transducer = transducer
        k = nominal_torque_per_volt() if declared_torque_per_volt is None else declared_torque_per_volt
        if not (math.isfinite(k) and k != 0.0):
            raise IdentificationError(f"declared_torque_per_volt: {k!r} must be finite and non-zero")
        self.k_declared = k

    def model(self, held: bool) -> PlantModel:
        op = replace(self.sim.operator, script="hold" if held else "release")
        return PlantModel(replace(self.sim, operator=op, faults=()))

    def play(self, excitation: Excitation, progress: Progress | None = None) -> Record:
        m = self.model(excitation.held)
        dt = 1.0 / self.rate
        n = round(excitation.duration * self.rate)
        t = np.arange(n, dtype=np.float64) * dt
        tau_sig = excitation.torque(t)
        guard = Guard(excitation, counts_per_rev=m.counts_per_rev, period=dt)
        tau = np.zeros(n)
        count = np.zeros(n, dtype=np.int64)
        edge = np.full(n, np.nan)
        trans = np.zeros(n)
        omega = np.zeros(n)
        state = m.initial_state()
        every = max(1, int(5.0 * self.rate))
        what = "held" if excitation.held else "free"
        try:
            for k in range(n):
                count[k] = state.count
                if state.edge_ticks >= 0:
                    edge[k] = state.edge_ticks / m.timebase
                trans[k] = state.transducer_v * m.K_t
                omega[k] = state.omega[2]
                tau[k] = guard.apply(float(t[k]), float(tau_sig[k]), state.count)
                state = step(state, SimCommand(tau[k] / self.k_declared, True), m, dt)
                if progress is not None and k % every == every - 1:
                    progress(f"identify: {what} play {t[k] + dt:.0f} s of {excitation.duration:.0f} s")
        except KeyboardInterrupt:
            step(state, SimCommand(0.0, False), m, dt)  # zero torque, amplifier disabled
            raise IdentificationError(
                f"interrupted at t = {state.t:.3f} s: excitation stopped at zero torque"
            ) from None
        return Record(
            t=t,
            tau_cmd=tau,
            u=tau / self.k_declared,
            count=count,
            edge_time=edge,
            transducer=trans if self.transducer else None,
            period=dt,
            counts_per_rev=m.counts_per_rev,
            torque_per_volt_declared=self.k_declared,
            excitation=excitation,
            tripped_at=guard.tripped_at,
            omega_true=omega,
        )
