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
* **control**: the modes of :mod:`hapticbox.target.control.modes` on arrays —
  open-loop impedance ``−τ_ref``, force feedback ``−(τ_ref + K_p(τ_ref −
  τ_meas))``, admittance (exact ZOH discretisation of I·θ̈_r + b·θ̇_r +
  k·θ_r = τ_meas per point, then PD) — rendering a disk (``rack`` is mapped
  to its disk, I = m·r², b = c·r², k = K·r²; the one-sided wall is refused);
* **passivity**: :class:`~hapticbox.target.control.passivity.PassivityController`
  on arrays, if the set enables it (either port: the count increment and the raw
  transducer torque, the motor port with the torque written on the previous tick);
* **safety → write**: as :class:`~hapticbox.target.safety.layer.SafetyLayer`
  in RUNNING: a velocity estimate above the limit (or NaN) or a non-finite
  torque trips the point (latched: zero torque from that tick, enable off);
  otherwise the torque is saturated at min(torque limit, device maximum) and
  written as ``τ/(N·m per V)``, clipped to the reference range; during the
  first ``controller.switch_ramp`` the torque moves at most at the soft start's
  rate, and an admittance reference starts at the knob, as after a START. The
  host watchdog, stops, deploys and e-stops do not exist in a batch.

The grid's arrays (``inertia``, ``damping``, ``stiffness`` and the hand's
``hand_inertia``, ``grasp_damping``, ``grasp_stiffness``) override the set's
scalars per point. ``record`` names channels kept for every tick (for tests
and experiments; a 100×100 sweep records none and summarises through
``on_tick``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.target.batch import estimators as best
from hapticbox.target.batch.plant import Array, BatchPlant, Script
from hapticbox.target.control import environment as envmod
from hapticbox.target.estimation.base import EncoderSpec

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
    """:class:`~hapticbox.target.control.modes.Admittance` per point (its order chosen per point)."""

    def __init__(self, I: Array, b: Array, k: Array, rest: float, T: float, kp: float, kd: float) -> None:
        n = I.shape[0]
        self.valid = (I > 0) | (b > 0) | (k > 0)
        self.o2 = I > 0.0
        self.o1 = ~self.o2 & (b > 0.0)
        self.o0 = ~self.o2 & ~self.o1 & (k > 0.0)
        self.k, self.b, self.rest, self.kp, self.kd = k, b, rest, kp, kd
        self.p00 = np.zeros(n)
        self.p01 = np.zeros(n)
        self.p10 = np.zeros(n)
        self.p11 = np.zeros(n)
        self.g0 = np.zeros(n)
        self.g1 = np.zeros(n)
        if self.o2.any():
            from scipy.linalg import expm

            idx = np.flatnonzero(self.o2)
            M = np.zeros((idx.size, 3, 3))
            M[:, 0, 1] = 1.0
            M[:, 1, 0] = -k[idx] / I[idx]
            M[:, 1, 1] = -b[idx] / I[idx]
            M[:, 1, 2] = 1.0 / I[idx]
            E = expm(M * T)
            self.p00[idx], self.p01[idx] = E[:, 0, 0], E[:, 0, 1]
            self.p10[idx], self.p11[idx] = E[:, 1, 0], E[:, 1, 1]
            self.g0[idx], self.g1[idx] = E[:, 0, 2], E[:, 1, 2]
        if self.o1.any():
            idx = np.flatnonzero(self.o1)
            kk, bb = k[idx], b[idx]
            a = np.exp(-kk / bb * T)
            self.p00[idx] = a
            safe_k = np.where(kk > 0.0, kk, 1.0)
            self.g0[idx] = np.where(kk > 0.0, (1.0 - a) / safe_k, T / bb)
        if self.o0.any():
            idx = np.flatnonzero(self.o0)
            self.g0[idx] = 1.0 / k[idx]
        self._b_safe = np.where(self.o1, b, 1.0)
        self.x = np.zeros(n)
        self.v = np.zeros(n)
        self.theta_ref = np.full(n, rest)
        self._fresh = True

    def update(self, pos: Array, vel: Array, tau_meas: Array) -> Array:
        if self._fresh:  # bumpless start, as the sequential controller: θ_r(0) = θ̂
            self._fresh = False
            self.x = np.where(pos == pos, pos - self.rest, 0.0)
        tau = np.where(tau_meas == tau_meas, tau_meas, 0.0)
        x, v = self.x, self.v
        x2 = self.p00 * x + self.p01 * v + self.g0 * tau
        v2 = self.p10 * x + self.p11 * v + self.g1 * tau
        x1 = self.p00 * x + self.g0 * tau
        v1 = (tau - self.k * x1) / self._b_safe
        x0 = self.g0 * tau
        x = np.where(self.o2, x2, np.where(self.o1, x1, x0))
        v = np.where(self.o2, v2, np.where(self.o1, v1, 0.0))
        x = np.where(self.valid, x, 0.0)
        v = np.where(self.valid, v, 0.0)
        self.x, self.v = x, v
        self.theta_ref = self.rest + x
        out: Array = self.kp * (self.theta_ref - pos) + self.kd * (v - vel)
        return np.where(self.valid, out, 0.0)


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
        )
        m = self.plant.model
        spec = EncoderSpec(counts_per_rev=m.counts_per_rev, timebase_hz=m.timebase, period=period)
        self.estimator = best.make(pset.estimator.name, spec, n, pset.estimator.settings)
        self.mode = pset.controller.mode
        if self.mode != "admittance" and (self.I > 0).any() and not self.estimator.gives_acceleration:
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
            )
            if self.mode == "admittance"
            else None
        )
        self.passivity = pset.passivity.enabled
        self.pc_max = pset.passivity.max_damping
        self.pc_motor = pset.passivity.port == "motor"
        self.step = spec.step
        self.energy = np.zeros(n)
        self.pc_damping = np.zeros(n)
        self._pc_count: Array | None = None  # c(n−1); None: no tick yet
        self._pc_meas = np.zeros(n)  # τ_m(n−1), N·m
        tpv = m.torque_per_volt()
        self.torque_per_volt = tpv
        self.limit = min(pset.safety.torque_limit, abs(tpv) * m.ref_limit)
        # the safety layer's soft start: while t < switch_ramp (the loop started at t = 0)
        # the torque moves at most limit·T/switch_ramp per tick
        ramp = pset.controller.switch_ramp
        self.switch_until = ramp if ramp > 0 else -1.0
        self.switch_rate = self.limit * period / ramp if ramp > 0 else math.inf
        self.velocity_limit = pset.safety.velocity_limit
        self.tripped = np.zeros(n, dtype=bool)
        self.trip_tick = np.full(n, -1)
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
        tau_meas = self.tfilter.update(tau_meas_raw)
        self.tau_meas = tau_meas
        pos, vel, acc = est.position, est.velocity, est.acceleration
        if self.admittance is not None:  # control
            tau = self.admittance.update(pos, vel, tau_meas)
            self.tau_ref = np.where(tau_meas == tau_meas, tau_meas, 0.0)
            self.theta_ref = self.admittance.theta_ref
        else:
            # summed in Environment.reference's order (I·θ̈ + b·θ̇) + k·(θ − θ₀): the same rounding
            inertial = np.where(self.I != 0.0, self.I * acc, 0.0) if est.gives_acceleration else 0.0
            ref = inertial + self.b * vel + self.k * (pos - self.rest)
            self.tau_ref = ref
            tau = -ref if self.mode == "impedance" else -(ref + self.kp_force * (ref - tau_meas))
        if self.passivity:  # passivity observer and controller
            tau = self._passivity(tau, pl.count, tau_meas_raw)
        self.tau_cmd = tau
        # safety: trip on the velocity limit (NaN too) or a non-finite torque; saturate; write
        bad = ~(np.abs(vel) <= self.velocity_limit) | ~np.isfinite(tau)
        new = bad & ~self.tripped
        if new.any():
            self.trip_tick[new] = self.ticks + 1
            self.tripped |= new
            self.enable = ~self.tripped
        lim = self.limit
        out = np.clip(np.nan_to_num(tau), -lim, lim)
        if pl.t < self.switch_until:  # soft start (SafetyLayer.apply's rate limit)
            r = self.switch_rate
            out = np.clip(np.clip(out, self.tau_out - r, self.tau_out + r), -lim, lim)
        out = np.where(self.tripped, 0.0, out)
        self.tau_out = out
        ref_lim = pl.model.ref_limit
        self.reference = np.clip(out / self.torque_per_volt, -ref_lim, ref_lim)
        self.ticks += 1
        if self.record:
            self._record()

    def _passivity(self, tau: Array, count: Array, tau_meas_raw: Array) -> Array:
        """:meth:`PassivityController.apply <hapticbox.target.control.passivity.PassivityController.apply>`
        on arrays, the same expressions element by element; ``self.tau_out`` is still the
        torque written on the previous tick."""
        prev = self._pc_count
        self._pc_count = count.copy()
        d = (count - prev) * self.step if prev is not None else np.zeros(self.n)
        e = self.energy
        if self.pc_motor:
            e = e - self.tau_out * d
            e_next = e - tau * d
        else:
            m = np.where(tau_meas_raw == tau_meas_raw, tau_meas_raw, 0.0)
            e = e + 0.5 * (self._pc_meas + m) * d
            self._pc_meas = m
            e_next = e
        self.energy = e
        need = (e_next < 0.0) & (d != 0.0)
        alpha = np.zeros(self.n)
        if need.any():
            T = self.period
            v = np.where(need, d, 1.0) / T
            alpha = np.where(need, np.minimum(-e_next / (T * v * v), self.pc_max), 0.0)
            tau = np.where(need, tau - alpha * v, tau)
        self.pc_damping = alpha
        return tau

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
