"""The loop: one tick is read → estimate → control → safety → write, each step with one owner.

* **read**: the device (:class:`~hapticbox.target.device.base.Device`);
* **estimate**: the set's motion estimator, and the transducer's scalar Kalman filter;
* **control**: the set's mode rendering its environment, then the passivity controller
  (observing the encoder's count and the raw transducer torque, told what was written),
  then the current-lag compensator when ``controller.lag_compensation`` > 0
  (:mod:`hapticbox.target.control.lag`, told what was written);
* **safety → write**: :class:`~hapticbox.target.safety.SafetyLayer`, the only writer.

Other threads (or, through shared memory, other processes) talk to the loop
only through what it reads at the start of a tick: a compiled parameter set
waiting to be swapped in (built and validated by the caller, off the
real-time path) and the counters of a :class:`LoopControl` block (start,
stop, reset, e-stop, heartbeat, exit). The tick itself builds no
containers, logs nothing, does no I/O and takes no lock: its telemetry goes
into a preallocated :class:`~hapticbox.target.loop.telemetry.TelemetryRing`.

Timing: every tick records its wake lateness and body time (a task
execution time monitor in the spirit of Simulink Real-Time). A tick late by
more than T/2 is a deadline miss; ``loop.overrun_storm`` consecutive misses
trip the safety layer (zero torque on that tick).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, MutableSequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from hapticbox.common.errors import EstimatorError, ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.target.control import environment as envmod
from hapticbox.target.control import modes
from hapticbox.target.control import registry as mode_registry
from hapticbox.target.control.lag import LagCompensator
from hapticbox.target.control.passivity import PassivityController
from hapticbox.target.device.base import Device, DeviceReading
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.base import EncoderSpec, Estimate, Estimator
from hapticbox.target.estimation.transducer import TransducerFilter
from hapticbox.target.loop.clock import PacedClock, RealtimeClock, VirtualClock
from hapticbox.target.loop.telemetry import (
    ESTOP_AT,
    ESTOPS,
    INDEX,
    MAX_LATENESS,
    MISSES,
    TICKS,
    WATCHDOG_TRIPS,
    TelemetryRing,
)
from hapticbox.target.safety.layer import Fault, SafetyLayer, SafetyState
from hapticbox.target.teleop.coupling import CHANNELS as TELEOP_CHANNELS
from hapticbox.target.teleop.coupling import Coupling
from hapticbox.target.teleop.slot import TeleopPort

#: control-block slots: each is a counter another thread or process increments
CONTROL_SLOTS = 8
HEARTBEAT, START, STOP, RESET, ESTOP, EXIT = range(6)


class LoopControl:
    """Commands to a loop as counters in a float64 block (local, or shared memory).

    The sender increments a slot; the loop compares it with the value it saw
    last, at the start of each tick. No lock, no queue, no allocation; one
    sender per block (the daemon) keeps increments from racing.
    """

    def __init__(self, buffer: memoryview | None = None, attach: bool = False) -> None:
        if buffer is None:
            self._bytes = bytearray(8 * CONTROL_SLOTS)
            buffer = memoryview(self._bytes)
        self.slots = cast("MutableSequence[float]", buffer.cast("B")[: 8 * CONTROL_SLOTS].cast("d"))
        if not attach:
            for i in range(CONTROL_SLOTS):
                self.slots[i] = 0.0

    def bump(self, slot: int) -> None:
        self.slots[slot] += 1.0

    def heartbeat(self) -> None:
        self.bump(HEARTBEAT)

    def start(self) -> None:
        self.bump(START)

    def stop(self) -> None:
        self.bump(STOP)

    def reset(self) -> None:
        self.bump(RESET)

    def estop(self) -> None:
        self.bump(ESTOP)

    def exit(self) -> None:
        self.bump(EXIT)


_I = INDEX  # row offsets, bound once
# the row offsets the tick stores into, as module constants (a dict look-up each costs ≈ 30 ns)
_SEQ, _T, _COUNT, _EDGE_TICKS = _I["seq"], _I["t"], _I["count"], _I["edge_ticks"]
_POSITION, _VELOCITY, _ACCELERATION = _I["position"], _I["velocity"], _I["acceleration"]
_TAU_REF, _TAU_CMD, _TAU_OUT, _VOLTS = _I["tau_ref"], _I["tau_cmd"], _I["tau_out"], _I["volts"]
_TAU_MEAS_RAW, _TAU_MEAS, _THETA_REF = _I["tau_meas_raw"], _I["tau_meas"], _I["theta_ref"]
_MODE, _SAFETY_STATE, _FAULT, _LATENESS = _I["mode"], _I["safety_state"], _I["fault"], _I["lateness"]
_BODY, _PC_ENERGY, _PC_DAMPING, _REVISION = _I["body"], _I["pc_energy"], _I["pc_damping"], _I["revision"]
_THETA_TRUE, _OMEGA_TRUE, _ALPHA_TRUE = _I["theta_true"], _I["omega_true"], _I["alpha_true"]


@dataclass
class Bundle:
    """A parameter set compiled for one device and period: everything a tick calls."""

    pset: ParameterSet
    revision: int
    estimator: Estimator
    controller: modes.Controller
    passivity: PassivityController | None
    mode_code: float
    device_part: object | None = None  # the device's own part of the set (Device.prepare), if changed
    teleop: Coupling | None = None  # the controller, when it is a teleoperation coupling
    lag: LagCompensator | None = None  # controller.lag_compensation > 0: the lead on the torque


def _refuse_relaxing(old: ParameterSet, new: ParameterSet) -> None:
    """ParameterError for each safeguard ``new`` weakens relative to ``old`` (see Loop.deploy)."""
    errors: list[tuple[str, str]] = []
    why = "cannot be relaxed while the loop is running: stop it first"
    if old.safety.watchdog and not new.safety.watchdog:
        errors.append(("safety.watchdog", f"{why} (true → false)"))
    if new.safety.heartbeat_timeout > old.safety.heartbeat_timeout:
        errors.append(
            (
                "safety.heartbeat_timeout",
                f"{why} ({old.safety.heartbeat_timeout:g} → {new.safety.heartbeat_timeout:g} s)",
            )
        )
    if new.loop.overrun_storm > old.loop.overrun_storm:
        errors.append(
            ("loop.overrun_storm", f"{why} ({old.loop.overrun_storm} → {new.loop.overrun_storm} ticks)")
        )
    o, n = old.safety, new.safety
    if o.limit_cycle and not n.limit_cycle:
        errors.append(("safety.limit_cycle", f"{why} (true → false)"))
    if o.limit_cycle and n.limit_cycle:  # a check that is on may not be made harder to trip
        for name, before, after in (
            ("limit_cycle_reversals", o.limit_cycle_reversals, n.limit_cycle_reversals),
            ("limit_cycle_level", o.limit_cycle_level, n.limit_cycle_level),
        ):
            if after > before:
                errors.append((f"safety.{name}", f"{why} ({before:g} → {after:g})"))
        if n.limit_cycle_gap < o.limit_cycle_gap:
            gap = f"{o.limit_cycle_gap:g} → {n.limit_cycle_gap:g} s"
            errors.append(("safety.limit_cycle_gap", f"{why} ({gap})"))
    op, np_ = old.passivity, new.passivity
    if op.enabled and np_.enabled and np_.energy_bound > op.energy_bound:  # a bigger deficit allowed
        bound = f"{op.energy_bound:g} → {np_.energy_bound:g} J"
        errors.append(("passivity.energy_bound", f"{why} ({bound})"))
    if o.saturation_time > 0 and not 0 < n.saturation_time <= o.saturation_time:
        sat = f"{o.saturation_time:g} → {n.saturation_time:g} s"
        errors.append(("safety.saturation_time", f"{why} ({sat})"))
    if errors:
        raise ParameterError(errors)


def compile_set(pset: ParameterSet, device: Device, revision: int, previous: Bundle | None = None) -> Bundle:
    """Build (and so validate) what ``pset`` needs; raise ParameterError naming the field.

    Runs on the caller's thread, never on the tick. If ``previous`` runs the
    same estimator with the same settings, its (warm) instance is kept. The
    filterpy reference of the Kalman filters (``estimator.settings.impl =
    "filterpy"``) is refused: it allocates on every tick.
    """
    period = 1.0 / pset.loop.rate
    if previous is not None and pset.loop.rate != previous.pset.loop.rate:
        raise ParameterError(
            [
                (
                    "loop.rate",
                    f"{pset.loop.rate:g} Hz differs from the running "
                    f"{previous.pset.loop.rate:g} Hz: the rate is fixed while running",
                )
            ]
        )
    device_part = None
    if previous is not None:
        if pset.device != previous.pset.device:
            raise ParameterError(
                [
                    (
                        "device",
                        "the device is fixed for the life of the target: "
                        "restart hbox-target with --device or --params to change it",
                    )
                ]
            )
        device_part = device.prepare(pset, previous.pset)  # e.g. the simulator's operator script
    device_max = abs(device.torque_per_volt) * device.reference_limit
    if pset.safety.torque_limit > device_max * (1.0 + 1e-9):
        raise ParameterError(
            [
                (
                    "safety.torque_limit",
                    f"{pset.safety.torque_limit:g} N·m is more than the {device.backend or 'connected'} "
                    f"device can apply: ≤ {device_max:.6g} N·m (|{device.torque_per_volt:.6g}| N·m/V "
                    f"× {device.reference_limit:g} V)",
                )
            ]
        )
    spec = EncoderSpec(counts_per_rev=device.counts_per_rev, timebase_hz=device.timebase_hz, period=period)
    same_est = previous is not None and previous.pset.estimator == pset.estimator
    try:
        estimator = (
            previous.estimator
            if same_est and previous
            else registry.make(pset.estimator.name, spec, pset.estimator.settings)
        )
    except EstimatorError as e:
        raise ParameterError([_in_set(field, msg) for field, msg in e.errors]) from None
    impl = pset.estimator.settings.get("impl", "fast")
    if impl != "fast":  # the registry has checked it: "filterpy", the allocating reference
        raise ParameterError(
            [
                (
                    "estimator.settings.impl",
                    f"{impl!r} is not allowed in the loop: it runs the fast path only "
                    "(filterpy allocates on every tick); filterpy is for offline use (`hbox estimate`)",
                )
            ]
        )
    env = envmod.from_params(pset.environment)
    controller = mode_registry.make(pset.controller, env, period)
    if (
        controller.uses_acceleration
        and env.I > 0.0
        and not registry.gives_acceleration(pset.estimator.name, pset.estimator.settings)
    ):
        raise ParameterError(
            [
                (
                    "estimator.name",
                    f"{pset.estimator.name!r} gives no acceleration, but environment inertia > 0 needs it",
                )
            ]
        )
    pc = (
        PassivityController(
            period,
            pset.passivity.max_damping,
            spec.step,
            pset.passivity.port,
            pset.passivity.energy_bound,
        )
        if pset.passivity.enabled
        else None
    )
    lag_c = pset.controller.lag_compensation
    return Bundle(
        pset,
        revision,
        estimator,
        controller,
        pc,
        float(controller.code),
        device_part,
        controller if isinstance(controller, Coupling) else None,
        LagCompensator(period, lag_c) if lag_c > 0.0 else None,
    )


def _in_set(field: str, message: str) -> tuple[str, str]:
    """An estimator registry's pair with the field as a set names it: the registry says
    ``estimator.<setting>``, a set ``estimator.settings.<setting>``."""
    if field == "estimator.name" or field.startswith("estimator.settings."):
        return (field, message)
    if field.startswith("estimator."):
        return ("estimator.settings." + field.removeprefix("estimator."), message)
    return ("estimator", message if field in ("", "estimator") else f"{field}: {message}")


class Loop:
    """The real-time loop over one device. Drive it with :meth:`run` or :meth:`tick`."""

    def __init__(
        self,
        device: Device,
        pset: ParameterSet,
        *,
        realtime: bool = False,
        revision: int = 1,
        ring: TelemetryRing | None = None,
        control: LoopControl | None = None,
        cpu: int | None = None,
        teleop: TeleopPort | None = None,
    ) -> None:
        self.device = device
        #: the teleoperation slots (this side's state out, the peer's in), see target/teleop
        self.teleop = teleop if teleop is not None else TeleopPort()
        self.period = 1.0 / pset.loop.rate
        self.clock: RealtimeClock | VirtualClock | PacedClock = (
            PacedClock(
                self.period, device.wait_sample, realtime=realtime, start_stream=device.start_stream, cpu=cpu
            )
            if device.paced
            else RealtimeClock(self.period, cpu=cpu)
            if realtime
            else VirtualClock(self.period)
        )
        self.bundle = self._bind(compile_set(pset, device, revision))
        self.safety = SafetyLayer(device, pset.safety, self.period, pset.controller.switch_ramp)
        self.ring = ring if ring is not None else TelemetryRing()
        # rows to come that must store NaN teleoperation channels (see _record)
        fresh = self.ring.cleared and self.ring.write_seq == 0  # NaN-filled here, nothing written yet
        self._teleop_rows = 0 if fresh else self.ring.capacity
        self.ticks = 0
        self.estops = 0  # e-stop commands taken
        self._watchdog_seen = 0  # the safety layer's watchdog trips, as last published
        self.misses = 0
        self.consecutive_misses = 0
        self.max_lateness = 0.0
        self._truth = device.ground_truth() is not None  # a simulator's truth goes into telemetry
        self._kt = device.transducer_gain
        self._pending: Bundle | None = None
        # the transducer's filter (thesis Q, R: no setting) is the loop's, not a set's: it runs
        # on across every deploy, so no raw sample reaches the controllers at a swap
        self.tfilter = TransducerFilter()
        # the newest accepted set, read and written by deploy() only (never by the tick): what a
        # deploy compiles against, even while the tick is in the middle of swapping _pending in
        self._latest = self.bundle
        self.control = control if control is not None else LoopControl()
        self._ctl = self.control.slots
        self._seen = [self._ctl[i] for i in range(CONTROL_SLOTS)]  # preallocated, updated in place
        self._t_last = 0.0
        self._tau_meas_raw = 0.0  # this tick's transducer torque, raw and filtered (N·m): set by
        self._tau_meas = 0.0  # _estimate, read by _control and _record

    # --- from other threads ----------------------------------------------------
    @property
    def pset(self) -> ParameterSet:
        return self.bundle.pset

    def deploy(self, pset: ParameterSet, revision: int) -> Bundle:
        """Validate and compile ``pset`` now; swap it in at the next tick boundary.

        While the loop runs (RUNNING or STOPPING) a set that weakens the protection
        against a lost host or a stalled machine is refused: the watchdog turned off,
        a longer heartbeat timeout, a larger overrun storm. Stop first.
        """
        current = self._latest
        state = self.safety.state
        if state is SafetyState.RUNNING or state is SafetyState.STOPPING:
            _refuse_relaxing(current.pset, pset)
        b = self._bind(compile_set(pset, self.device, revision, previous=current))
        self._latest = b
        self._pending = b
        return b

    def _bind(self, b: Bundle) -> Bundle:
        """A teleoperation coupling gets this loop's port and the set's ``[teleop]`` (off the tick)."""
        if b.teleop is not None:
            b.teleop.bind(self.teleop, b.pset.teleop)
        return b

    def start(self) -> None:
        self.control.start()

    def stop(self) -> None:
        self.control.stop()

    def reset(self) -> None:
        self.control.reset()

    def estop(self) -> None:
        self.control.estop()

    def heartbeat(self) -> None:
        self.control.heartbeat()

    def request_exit(self) -> None:
        self.control.exit()

    # --- the tick ----------------------------------------------------------------
    def tick(self) -> None:
        """One period: wait, take a pending set and the commands, then read → estimate →
        control → safety → write, and one telemetry row. Each step is a method below; none
        builds a container, logs, does I/O or takes a lock."""
        late = self.clock.wait()
        t_start = time.perf_counter()
        b = self._swap_pending()
        estop = self._take_commands(b)
        r = self._read()
        est = self._estimate(b, r)
        tau = self._control(b, est, r)
        self._account_lateness(b, late)
        out = self._safety_write(b, tau, est, r, estop)
        self._record(b, late, r, est, tau, out, t_start)

    def _swap_pending(self) -> Bundle:
        """A set deployed since the last tick takes over at this boundary (reference
        assignments only); the bundle in force."""
        pending = self._pending
        if pending is not None:
            self._pending = None
            self.safety.configure(
                pending.pset.safety,
                pending.pset.controller.switch_ramp,
                now=self._t_last,
            )
            if pending.device_part is not None:
                self.device.reconfigure(pending.device_part)
            pending.controller.carry_over(self.bundle.controller)  # e.g. a playing table's clock
            if pending.lag is not None:  # the amplifier keeps delivering what it did
                pending.lag.carry_over(self.bundle.lag, self.safety.tau_out)
            self.bundle = pending
        return self.bundle

    def _take_commands(self, b: Bundle) -> bool:
        """The control block's counters that moved since the last tick, to the safety layer;
        True if an e-stop came (it wins: a reset or start in the same tick is dropped)."""
        safety = self.safety
        ctl = self._ctl
        seen = self._seen
        estop = ctl[ESTOP] != seen[ESTOP]
        if estop:
            seen[ESTOP] = ctl[ESTOP]
            seen[RESET] = ctl[RESET]
            seen[START] = ctl[START]
            safety.estop()
        if ctl[RESET] != seen[RESET]:
            seen[RESET] = ctl[RESET]
            safety.reset()
        if ctl[START] != seen[START]:
            seen[START] = ctl[START]
            # only a real IDLE → RUNNING starts the controllers afresh (a repeated START
            # while running must not reset an admittance reference under the operator's hand)
            if safety.start(self._t_last):
                b.controller.reset()
                if b.passivity is not None:
                    b.passivity.reset()
                if b.lag is not None:
                    b.lag.reset()
        if ctl[STOP] != seen[STOP]:
            seen[STOP] = ctl[STOP]
            safety.stop(self._t_last)
        if ctl[HEARTBEAT] != seen[HEARTBEAT]:
            seen[HEARTBEAT] = ctl[HEARTBEAT]
            safety.heartbeat(self._t_last)
        return estop

    def _read(self) -> DeviceReading:
        """**read**: the device's sample of this tick; its time t is the loop's now."""
        r = self.device.read()
        self._t_last = r.t
        return r

    def _estimate(self, b: Bundle, r: DeviceReading) -> Estimate:
        """**estimate**: θ̂, θ̂̇, θ̂̈ from the set's estimator; τ_meas = K_t·V raw
        (``_tau_meas_raw``) and through the transducer's Kalman filter (``_tau_meas``), N·m."""
        est = b.estimator.update(r)
        raw = r.transducer_v * self._kt
        self._tau_meas_raw = raw
        self._tau_meas = self.tfilter.update1(raw)
        return est

    def _control(self, b: Bundle, est: Estimate, r: DeviceReading) -> float:
        """**control**: the mode's knob torque τ_cmd, N·m, through the passivity controller
        when it is on (observing the encoder count and the raw transducer torque), then the
        current-lag compensator's lead when it is on."""
        tau = b.controller.update(est, self._tau_meas)
        pc = b.passivity
        if pc is not None:
            tau = pc.apply1(tau, r.count, self._tau_meas_raw)
        lag = b.lag
        if lag is not None:
            tau = lag.apply(tau)
        return tau

    def _account_lateness(self, b: Bundle, late: float) -> None:
        """Deadline misses (late > T/2, s) counted; ``loop.overrun_storm`` misses in a row, or
        one stall that many periods long, trips the safety layer while it runs."""
        if late > 0.5 * self.period:  # deadline miss
            self.misses += 1
            self.ring.flat[MISSES] = self.misses
            self.consecutive_misses += 1
            safety = self.safety
            state = safety.state
            storm = b.pset.loop.overrun_storm
            # a storm: that many misses in a row, or one stall as long as that many periods
            # (the clock re-anchors after a stall, so a long one is a single late tick)
            if (self.consecutive_misses >= storm or late >= storm * self.period) and (
                state is SafetyState.RUNNING or state is SafetyState.STOPPING
            ):
                safety.trip(Fault.OVERRUN)
        else:
            self.consecutive_misses = 0
        if late > self.max_lateness:
            self.max_lateness = late
            self.ring.flat[MAX_LATENESS] = late

    def _safety_write(self, b: Bundle, tau: float, est: Estimate, r: DeviceReading, estop: bool) -> float:
        """**safety → write**: the safety layer bounds τ and writes it; the torque written, N·m.
        Its watchdog trips and this tick's e-stop (the time its zero reached the device) go
        into the ring's header; the passivity controller is told what was written (τ_out)."""
        safety = self.safety
        out = safety.apply(self._t_last, tau, est.velocity, r)  # now: the read sample's t
        if safety.watchdog_tripped != self._watchdog_seen:  # an int compare a tick; rare store
            self._watchdog_seen = safety.watchdog_tripped
            self.ring.flat[WATCHDOG_TRIPS] = self._watchdog_seen
        if estop:  # when the e-stop's zero reached the device, on the machine's monotonic clock
            self.estops += 1
            self.ring.flat[ESTOP_AT] = time.perf_counter()
            self.ring.flat[ESTOPS] = self.estops
        pc = b.passivity
        if pc is not None:
            pc.written(out)  # the torque held until the next tick: the motor port's τ_out
        lag = b.lag
        if lag is not None:
            lag.written(out)  # what the amplifier's lag now follows
        return out

    def _record(
        self,
        b: Bundle,
        late: float,
        r: DeviceReading,
        est: Estimate,
        tau: float,
        out: float,
        t_start: float,
    ) -> None:
        """Telemetry: one row, stored element by element into the preallocated ring.

        The teleoperation channels are NaN in a row of another mode. A fresh ring is NaN
        throughout, so they are stored only while a slot may still hold a coupling's row:
        for ``capacity`` rows after the last teleoperation tick (and, on a ring attached to
        memory or written before this loop, for the first ``capacity`` rows); otherwise a
        non-teleoperation tick skips seven stores."""
        safety = self.safety
        pc = b.passivity
        ring = self.ring
        seq = ring.write_seq
        f = ring.flat
        s = ring.slot(seq)
        t = self._t_last  # the read sample's t
        ctl = b.controller
        f[s + _SEQ] = seq
        f[s + _T] = t
        f[s + _COUNT] = r.count
        f[s + _EDGE_TICKS] = r.edge_ticks
        f[s + _POSITION] = est.position
        f[s + _VELOCITY] = est.velocity
        f[s + _ACCELERATION] = est.acceleration
        f[s + _TAU_REF] = ctl.tau_ref
        f[s + _TAU_CMD] = tau
        f[s + _TAU_OUT] = out
        f[s + _VOLTS] = out / self.device.torque_per_volt
        f[s + _TAU_MEAS_RAW] = self._tau_meas_raw
        f[s + _TAU_MEAS] = self._tau_meas
        f[s + _THETA_REF] = ctl.theta_ref
        f[s + _MODE] = b.mode_code
        state = safety.state
        f[s + _SAFETY_STATE] = state
        f[s + _FAULT] = safety.fault
        f[s + _LATENESS] = late
        if pc is not None:
            f[s + _PC_ENERGY] = pc.energy
            f[s + _PC_DAMPING] = pc.alpha
        else:
            f[s + _PC_ENERGY] = math.nan
            f[s + _PC_DAMPING] = math.nan
        f[s + _REVISION] = b.revision
        tp = b.teleop
        if tp is not None:  # this side's state to the daemon, and the coupling's channels
            tp.publish(f, s, t, state)
            self._teleop_rows = ring.capacity  # rows that may hold teleoperation channels
        elif self._teleop_rows:  # a row a coupling wrote into may still be in this slot: NaN
            self._teleop_rows -= 1
            for j in TELEOP_CHANNELS:
                f[s + j] = math.nan
        if self._truth:
            g = self.device.ground_truth()
            if g is not None:
                f[s + _THETA_TRUE] = g.theta
                f[s + _OMEGA_TRUE] = g.omega
                f[s + _ALPHA_TRUE] = g.alpha
        self.ticks += 1
        f[TICKS] = self.ticks
        f[s + _BODY] = time.perf_counter() - t_start
        ring.commit()

    # --- running -------------------------------------------------------------------
    def run(
        self,
        ticks: int | None = None,
        seconds: float | None = None,
        on_started: Callable[[], None] | None = None,
    ) -> None:
        """Tick until ``ticks``/``seconds`` are done or :meth:`request_exit`.

        The safety state carries over between calls; an exception out of a tick
        makes the outputs safe before it propagates. A normal return leaves the
        device as the last tick left it (running, if it was: that is how a run is
        continued in steps); call :meth:`shutdown` to end a run with zero torque,
        as the loop process and thread do.
        """
        n = ticks if ticks is not None else (round(seconds / self.period) if seconds is not None else None)
        try:
            self.clock.start()  # a paced device's START is sent here: its failure stops the clock too
            if on_started is not None:
                on_started()
            k = 0
            ctl = self._ctl
            exit_seen = self._seen[EXIT]
            while (n is None or k < n) and ctl[EXIT] == exit_seen:
                self.tick()
                k += 1
        except BaseException:
            self.safety.idle()
            raise
        finally:
            self.clock.stop()

    def shutdown(self) -> None:
        """Outputs safe, device inactive; a latched fault stays latched."""
        self.safety.idle()

    def stats(self, window: int = 10_000) -> dict[str, float]:
        """Loop statistics over the last ``window`` ticks (off the real-time path)."""
        rows = self.ring.latest(window)
        if len(rows) == 0:
            return {"ticks": 0.0, "misses": 0.0}
        late = rows[:, _I["lateness"]]
        body = rows[:, _I["body"]]
        return {
            "ticks": float(self.ticks),
            "misses": float(self.misses),
            "lateness_p50": float(np.percentile(late, 50)),
            "lateness_p99": float(np.percentile(late, 99)),
            "lateness_max": float(self.max_lateness),
            "body_p50": float(np.percentile(body, 50)),
            "body_max": float(body.max()),
        }
