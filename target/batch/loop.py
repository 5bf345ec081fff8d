"""The loop's tick over G grid points: read → estimate → control → passivity → safety → write.

:class:`BatchLoop` is :class:`~hapticbox.target.loop.loop.Loop` on a
:class:`~hapticbox.target.device.sim.SimDevice` with a virtual clock, started
on its first tick and never stopped, for G points at once:

* **read**: :class:`~hapticbox.target.batch.plant.BatchPlant` advances one
  period under the command written on the previous tick (zero-order hold,
  the one-sample delay of a DAQ loop); the first tick runs under 0 V, enabled,
  as after ``SafetyLayer.start``;
* **estimate**: :mod:`hapticbox.target.batch.estimators` (the motion
  estimator and the transducer's Kalman filter on K_t·V);
* **control**: the set's mode, by its registry entry
  (:mod:`hapticbox.target.control.registry`), through the same law functions
  the sequential modes call (:mod:`hapticbox.target.control.laws`), on arrays —
  open-loop impedance ``−τ_ref``, force feedback ``−(τ_ref + K_p(τ_ref −
  τ_meas))``, admittance (exact ZOH discretisation of I·θ̈_r + b·θ̇_r +
  k·θ_r = τ_meas per point, its order chosen per point, then PD) — rendering a
  disk (``rack`` is mapped to its disk, I = m·r², b = c·r², k = K·r²; the
  one-sided wall is refused). A mode without a batch version (:data:`BATCH_LAWS`,
  and the mode's declared ``batch``) is refused by name: never another mode's law;
* **passivity**: :class:`~hapticbox.target.control.passivity.PassivityController`
  itself, with arrays in place of floats, if the set enables it (either port: the
  count increment and the raw transducer torque, the motor port with the torque
  written on the previous tick; ``passivity.energy_bound`` too);
* **lag compensation**: :class:`~hapticbox.target.control.lag.LagCompensator` itself,
  on arrays, when ``controller.lag_compensation`` > 0 (told the torque written);
* **safety → write**: :mod:`hapticbox.target.safety.limits`, the functions
  :class:`~hapticbox.target.safety.layer.SafetyLayer` calls in RUNNING: a velocity
  estimate above the limit (or NaN) or a non-finite torque trips the point
  (latched: zero torque from that tick, enable off), and so does the layer's
  limit-cycle (or sustained-saturation) check on the torque about to be written
  (:class:`~hapticbox.target.safety.limits.LimitCycle`, one per point; the code in
  ``fault``); otherwise the torque is
  saturated at min(torque limit, device maximum) and written as ``τ/(N·m per V)``,
  clipped to the reference range; during the first ``controller.switch_ramp`` the
  torque moves at most at the soft start's rate, and an admittance reference starts
  at the knob, as after a START. The host watchdog, stops, deploys and e-stops do
  not exist in a batch.

The grid's arrays (``inertia``, ``damping``, ``stiffness`` and the hand's
``hand_inertia``, ``grasp_damping``, ``grasp_stiffness``) override the set's
scalars per point. ``record`` names channels kept for every tick (for tests
and experiments; a 100×100 sweep records none and summarises through
``on_tick``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import Fault
from hapticbox.target.batch import estimators as best
from hapticbox.target.batch.plant import Array, BatchPlant, Script
from hapticbox.target.control import environment as envmod
from hapticbox.target.control import laws, modes, registry
from hapticbox.target.control.lag import LagCompensator
from hapticbox.target.control.passivity import PassivityController
from hapticbox.target.estimation.base import EncoderSpec
from hapticbox.target.safety import limits

#: channels :class:`BatchLoop` can record per tick
CHANNELS = (
    "t",
    "count",
    "position",
    "velocity",
    "acceleration",
    "tau_ref",
    "tau_cmd",
    "tau_out",
    "tau_meas",
    "theta_ref",
    "tripped",
    "theta_true",
    "omega_true",
    "tau_motor",
    "tau_transducer",
    "tau_hand",
    "pc_energy",
    "pc_damping",
)

Number = float | npt.NDArray[np.float64]


def _arr(v: Number | None, default: float, n: int) -> Array:
    if v is None:
        return np.full(n, float(default))
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"expected a scalar or shape ({n},), got {a.shape}")
    return a.astype(float, copy=True)


class _Admittance:
    """:class:`~hapticbox.target.control.modes.Admittance` per point, its order chosen per point.

    The coefficients come from :func:`~hapticbox.target.control.laws.discretise_admittance`
    and each step from the same law functions as the sequential mode's; every order's
    step is computed for every point and the point's own is selected (``np.where``)."""

    def __init__(
        self, I: Array, b: Array, k: Array, rest: float, T: float, kp: float, kd: float, deadband: float = 0.0
    ) -> None:
        n = I.shape[0]
        self.deadband = deadband  # N·m (0: none)
        self.zoh = zoh = laws.discretise_admittance(I, b, k, T)
        self.valid = zoh.order >= 0  # False: I = b = k = 0, nothing to render
        self.o2 = zoh.order == 2
        self.o1 = zoh.order == 1
        self.k, self.rest, self.kp, self.kd = k, rest, kp, kd
        self._b_safe = np.where(self.o1, b, 1.0)  # b where order 1 divides by it
        self.x = np.zeros(n)
        self.v = np.zeros(n)
        self.theta_ref = np.full(n, rest)
        self._fresh = True

    def update(self, pos: Array, vel: Array, tau_meas: Array) -> Array:
        if self._fresh:  # bumpless start, as the sequential controller: θ_r(0) = θ̂
            self._fresh = False
            self.x = laws.where(pos == pos, pos - self.rest, self.x)
        tau = laws.nan_to_zero(tau_meas)
        if self.deadband > 0.0:  # as the sequential mode: noise within the band is no torque
            tau = laws.deadband(tau, self.deadband)
        z = self.zoh
        x, v = self.x, self.v
        x2 = laws.zoh2_position(x, v, tau, z.p00, z.p01, z.g0)
        v2 = laws.zoh2_velocity(x, v, tau, z.p10, z.p11, z.g1)
        x1 = laws.zoh1_position(x, tau, z.p00, z.g0)
        v1 = laws.first_order_velocity(x1, tau, self.k, self._b_safe)
        x0 = laws.static_position(tau, z.g0)
        x = np.where(self.o2, x2, np.where(self.o1, x1, x0))
        v = np.where(self.o2, v2, np.where(self.o1, v1, 0.0))
        x = np.where(self.valid, x, 0.0)
        v = np.where(self.valid, v, 0.0)
        self.x, self.v = x, v
        self.theta_ref = self.rest + x
        out = laws.pd(self.kp, self.kd, self.theta_ref, pos, v, vel)
        return np.where(self.valid, out, 0.0)


#: the modes the batch runs, by their class, and the :class:`BatchLoop` method of each
#: (its law on arrays); a mode also declares ``batch`` (:mod:`hapticbox.target.control.registry`)
BATCH_LAWS: dict[type[modes.Controller], str] = {
    modes.OpenLoopImpedance: "_impedance",
    modes.ForceFeedbackImpedance: "_force_feedback",
    modes.Admittance: "_admittance",
}


def batch_law(mode: str) -> str:
    """The :class:`BatchLoop` method of ``mode``'s law; ParameterError naming ``controller.mode``
    for an unknown mode or one the batch has no version of (never another mode's law)."""
    cls = registry.get(mode)  # unknown: refused here, the known modes listed
    law = BATCH_LAWS.get(cls) if cls.batch else None
    if law is None:
        runs = [name for name, c in registry.modes_by_name().items() if c.batch and c in BATCH_LAWS]
        raise ParameterError(
            [
                (
                    "controller.mode",
                    f"{mode!r} has no batch-loop version (the batch loop runs {', '.join(runs)})",
                )
            ]
        )
    return law


class BatchLoop:
    """G copies of the loop on the simulated device (module doc). Drive it with :meth:`run`."""

    def __init__(
        self,
        pset: ParameterSet,
        n: int,
        *,
        inertia: Number | None = None,
        damping: Number | None = None,
        stiffness: Number | None = None,
        hand_inertia: Number | None = None,
        grasp_damping: Number | None = None,
        grasp_stiffness: Number | None = None,
        script: Script | None = None,
        record: Sequence[str] = (),
    ) -> None:
        self.pset = pset
        self.n = n
        self.mode = pset.controller.mode
        law = batch_law(self.mode)  # first: a mode the batch cannot run is refused by name
        self._law: Callable[[Array, Array, Array, Array], Array] = getattr(self, law)
        uses_acceleration = registry.get(self.mode).uses_acceleration
        period = 1.0 / pset.loop.rate
        self.period = period
        env = envmod.from_params(pset.environment)  # the rack as its disk: I = m·r², b = c·r², k = K·r²
        if not env.linear:
            raise ParameterError(
                [("environment.kind", "'wall' is refused: the batch renders linear environments")]
            )
        self.I = _arr(inertia, env.I, n)
        self.b = _arr(damping, env.b, n)
        self.k = _arr(stiffness, env.k, n)
        self.rest = rest = env.rest
        if (self.I < 0).any() or (self.b < 0).any() or (self.k < 0).any():
            raise ParameterError(
                [("environment", "inertia, damping and stiffness must be ≥ 0 in every cell of the grid")]
            )
        self.plant = BatchPlant(
            pset.sim,
            n,
            period,
            script=script,
            hand_inertia=None if hand_inertia is None else _arr(hand_inertia, 0.0, n),
            grasp_damping=None if grasp_damping is None else _arr(grasp_damping, 0.0, n),
            grasp_stiffness=None if grasp_stiffness is None else _arr(grasp_stiffness, 0.0, n),
            edges=best.needs_edges(pset.estimator.name),  # kf_edge, edge_fit read edge time stamps
        )
        m = self.plant.model
        spec = EncoderSpec(counts_per_rev=m.counts_per_rev, timebase_hz=m.timebase, period=period)
        self.estimator = best.make(pset.estimator.name, spec, n, pset.estimator.settings, source=self.plant)
        if uses_acceleration and (self.I > 0).any() and not self.estimator.gives_acceleration:
            raise ParameterError(
                [
                    (
                        "estimator.name",
                        f"{pset.estimator.name!r} gives no acceleration, "
                        "but environment inertia > 0 needs it",
                    )
                ]
            )
        self.tfilter = best.BatchTransducerFilter(n)
        self.kp_force = pset.controller.kp_force
        self.admittance = (
            _Admittance(
                self.I,
                self.b,
                self.k,
                rest,
                period,
                pset.controller.position_kp,
                pset.controller.position_kd,
                pset.controller.admittance_deadband,
            )
            if law == "_admittance"
            else None
        )
        self.passivity = pset.passivity.enabled
        self.pc_max = pset.passivity.max_damping
        self.pc_motor = pset.passivity.port == "motor"
        self.step = spec.step
        # the sequential PassivityController, its floats arrays here (None: the set has none)
        self.pc = (
            PassivityController(
                period, self.pc_max, spec.step, pset.passivity.port, pset.passivity.energy_bound
            )
            if self.passivity
            else None
        )
        lag_c = pset.controller.lag_compensation  # the sequential LagCompensator, on arrays (None: off)
        self.lag = LagCompensator(period, lag_c) if lag_c > 0.0 else None
        self.energy = np.zeros(n)  # the observer's E, J (the PC's, after each tick)
        self.pc_damping = np.zeros(n)  # the PC's α, N·m·s/rad
        self._pc_count: Array | None = None  # c(n−1) for a replaced _passivity (host/zwidth/energy_bound.py)
        tpv = m.torque_per_volt()
        self.torque_per_volt = tpv
        self.limit = limits.torque_limit(pset.safety.torque_limit, tpv, m.ref_limit)
        # the safety layer's soft start: while t < switch_ramp (the loop started at t = 0)
        # the torque moves at most limit·T/switch_ramp per tick
        ramp = pset.controller.switch_ramp
        self.switch_until = ramp if ramp > 0 else -1.0
        self.switch_rate = limits.switch_rate(self.limit, period, ramp)
        self.velocity_limit = pset.safety.velocity_limit
        sp = pset.safety
        self.cycle = limits.LimitCycle(
            self.limit,
            enabled=sp.limit_cycle,
            level=sp.limit_cycle_level,
            reversals=sp.limit_cycle_reversals,
            gap=sp.limit_cycle_gap,
            saturation_time=sp.saturation_time,
            like=np.zeros(n),
        )
        self.tripped = np.zeros(n, dtype=bool)
        self.trip_tick = np.full(n, -1)
        self.fault = np.zeros(n, dtype=np.int64)  # the Fault code a point latched (0: none)
        self.reference = np.zeros(n)
        self.enable = np.ones(n, dtype=bool)
        self.tau_ref: Array = np.zeros(n)
        self.tau_cmd: Array = np.zeros(n)
        self.tau_out: Array = np.zeros(n)
        self.tau_meas: Array = np.zeros(n)
        self.theta_ref: Array = np.full(n, math.nan)
        self.ticks = 0
        for c in record:
            if c not in CHANNELS:
                raise ValueError(f"unknown channel {c!r}: channels are {', '.join(CHANNELS)}")
        self.record = tuple(record)
        self.trace: dict[str, list[Array]] = {c: [] for c in self.record}

    # --- one tick ------------------------------------------------------------------
    def tick(self) -> None:
        pl = self.plant
        pl.step(self.reference, self.enable)  # read
        est = self.estimator
        est.update(pl.count, pl.t)  # estimate
        tau_meas_raw = pl.transducer_v * pl.model.K_t
        tfilter: Any = self.tfilter  # TransducerFilter with arrays in place of floats
        tau_meas: Array = tfilter.update(tau_meas_raw)
        self.tau_meas = tau_meas
        tau = self._law(est.position, est.velocity, est.acceleration, tau_meas)  # control
        if self.passivity:  # passivity observer and controller
            tau = self._passivity(tau, pl.count, tau_meas_raw)
        lag = self.lag
        if lag is not None:  # the current-lag compensator's lead (LagCompensator.apply on arrays)
            tau = lag.apply(tau)
        self.tau_cmd = tau
        # safety: trip on the velocity limit (NaN too) or a non-finite torque; saturate; write
        fast = limits.velocity_trips(est.velocity, self.velocity_limit)
        bad = fast | limits.torque_nonfinite(tau)
        new = bad & ~self.tripped
        if new.any():
            code = np.where(fast & (est.velocity == est.velocity), Fault.VELOCITY, Fault.NONFINITE)
            self._trip(new, code)
        lim = self.limit
        out = limits.saturate(tau, lim)
        if pl.t < self.switch_until:  # soft start (SafetyLayer.apply's rate limit)
            out = limits.rate_limited(out, self.tau_out, self.switch_rate, lim)
        cyc = self.cycle  # the layer's limit-cycle / saturation check on what is about to be written
        cyc.observe(pl.t, out)
        cycling = cyc.cycling()
        new = (cycling | cyc.held(pl.t)) & ~self.tripped
        if new.any():
            self._trip(new, np.where(cycling, Fault.LIMIT_CYCLE, Fault.SATURATION))
        out = np.where(self.tripped, 0.0, out)
        self.tau_out = out
        pc: Any = self.pc  # PassivityController with arrays in place of floats
        if pc is not None:
            pc.written(out)  # τ_out(n), held until the next tick: the motor port's
        if lag is not None:
            lag.written(out)  # what the amplifier's lag follows
        self.reference = limits.volts(out, self.torque_per_volt, pl.model.ref_limit)
        self.ticks += 1
        if self.record:
            self._record()

    def _trip(self, new: npt.NDArray[np.bool_], code: npt.NDArray[np.int64]) -> None:
        """Latch the points ``new`` with their fault codes: zero torque, enable off from this tick."""
        self.trip_tick[new] = self.ticks + 1
        self.fault[new] = code[new]
        self.tripped |= new
        self.enable = ~self.tripped

    # --- the laws of the modes (BATCH_LAWS): (θ̂, θ̂̇, θ̂̈, τ_meas) → τ_knob, N·m ----------------
    def _reference(self, pos: Array, vel: Array, acc: Array) -> Array:
        ref = laws.disk_reference(self.I, self.b, self.k, self.rest, pos, vel, acc)
        self.tau_ref = ref
        return ref

    def _impedance(self, pos: Array, vel: Array, acc: Array, tau_meas: Array) -> Array:
        return laws.impedance(self._reference(pos, vel, acc))

    def _force_feedback(self, pos: Array, vel: Array, acc: Array, tau_meas: Array) -> Array:
        return laws.force_feedback(self._reference(pos, vel, acc), tau_meas, self.kp_force)

    def _admittance(self, pos: Array, vel: Array, acc: Array, tau_meas: Array) -> Array:
        adm = cast("_Admittance", self.admittance)  # built for this law
        tau = adm.update(pos, vel, tau_meas)
        self.tau_ref = laws.nan_to_zero(tau_meas)
        self.theta_ref = adm.theta_ref
        return tau

    def _passivity(self, tau: Array, count: Array, tau_meas_raw: Array) -> Array:
        """:meth:`PassivityController.apply <hapticbox.target.control.passivity.PassivityController.apply>`
        itself, on arrays (it was told the torque written on the previous tick)."""
        pc: Any = self.pc  # PassivityController with arrays in place of floats
        out: Array = pc.apply(tau, count, tau_meas_raw)
        self.energy = pc.energy
        self.pc_damping = pc.alpha
        return out

    def _record(self) -> None:
        pl = self.plant
        est = self.estimator
        n = self.n
        values: dict[str, Callable[[], Array]] = {
            "t": lambda: np.full(n, pl.t),
            "count": lambda: pl.count,
            "position": lambda: est.position,
            "velocity": lambda: est.velocity,
            "acceleration": lambda: est.acceleration,
            "tau_ref": lambda: self.tau_ref,
            "tau_cmd": lambda: self.tau_cmd,
            "tau_out": lambda: self.tau_out,
            "tau_meas": lambda: self.tau_meas,
            "theta_ref": lambda: self.theta_ref,
            "tripped": lambda: self.tripped.astype(float),
            "theta_true": lambda: pl.theta_knob,
            "omega_true": lambda: pl.omega_knob,
            "tau_motor": lambda: pl.model.torque_per_amp * pl.current,
            "tau_transducer": lambda: pl.tau_transducer,
            "tau_hand": lambda: pl.tau_hand,
            "pc_energy": lambda: self.energy,
            "pc_damping": lambda: self.pc_damping,
        }
        for c in self.record:
            self.trace[c].append(np.array(values[c](), dtype=float))

    def run(self, ticks: int, on_tick: Callable[[BatchLoop], None] | None = None) -> None:
        """Tick ``ticks`` times, calling ``on_tick(self)`` after each."""
        for _ in range(ticks):
            self.tick()
            if on_tick is not None:
                on_tick(self)

    def traces(self) -> dict[str, Array]:
        """Recorded channels, each of shape (ticks, G)."""
        return {c: np.array(v) for c, v in self.trace.items()}
