"""The safety layer: every torque passes through here, and only here reaches the device.

States::

    IDLE ──start──▶ RUNNING ──stop / watchdog──▶ STOPPING ──ramp done──▶ IDLE
      ▲                │ fault, velocity limit, overrun storm, device fault, limit cycle
      │                ▼
      └──reset── FAULT (latched)          ESTOP (latched; also the device's line)

* Torque is saturated at the set's limit, never above what the device can
  do (its reference range × |N·m per V|); the reference is clipped again by
  the device.
* A fault of any kind (the device's fault or e-stop line, a velocity above
  the limit, an overrun storm, a non-finite torque) gives **zero torque on
  the same tick**: the device is put in FAULT, which drops enable and zeroes
  the reference. Only a commanded stop or the host watchdog ramps (over
  ``stop_ramp``) and then goes IDLE.
* A **limit cycle at the torque limit** (``safety.limit_cycle``, on by default:
  ``limit_cycle_reversals`` sign reversals of the written torque beyond
  ±``limit_cycle_level`` of the limit, each within ``limit_cycle_gap`` of the
  last) is the fault ``LIMIT_CYCLE``, and, if ``safety.saturation_time`` > 0, a
  torque held at that level that long is ``SATURATION``: both zero the torque on
  the tick that completes them (:class:`~hapticbox.target.safety.limits.LimitCycle`).
  A steady push into a wall at the limit never reverses, so it is not a limit cycle.
* The host-heartbeat watchdog (on by default) ramps to zero and idles the
  loop when no host has been seen for ``heartbeat_timeout``.
* Leaving FAULT or ESTOP takes an explicit :meth:`reset`; the torque then
  restarts from zero in IDLE, so no stale command is ever re-sent.
* After a parameter switch the torque is rate-limited for ``switch_ramp``:
  at most the full-scale limit per ``switch_ramp`` (bumpless).

The bounds themselves (the trips' predicates, the limit, the saturation, the
rate limit, the volts) are :mod:`hapticbox.target.safety.limits`, which the
batch loop runs on arrays; the tick writes the cheap ones out on floats (the
same comparisons and arithmetic: a function call costs more than the test,
benchmarks/tick/) and runs the limit-cycle detector's float path
(:meth:`~hapticbox.target.safety.limits.LimitCycle.observe1`). Nothing here
allocates per tick.
"""

from __future__ import annotations

import math

from hapticbox.common.params import SafetyParams
from hapticbox.common.telemetry import FAULT_TEXT as FAULT_TEXT
from hapticbox.common.telemetry import Fault as Fault
from hapticbox.common.telemetry import SafetyState as SafetyState
from hapticbox.target.device.base import Device, DeviceReading, Lifecycle
from hapticbox.target.safety.limits import LimitCycle, rate_limited, switch_rate, torque_limit


class SafetyLayer:
    """Owns the device's writes. Call :meth:`apply` once per tick."""

    def __init__(
        self, device: Device, params: SafetyParams, period: float, switch_ramp: float = 0.05
    ) -> None:
        self.device = device
        self.period = period
        self.state = SafetyState.IDLE
        self.fault = Fault.NONE
        self.tau_out = 0.0
        self.watchdog_tripped = 0
        self._stop_from = 0.0
        self._stop_t0 = 0.0
        self._stop_ramp = 0.0
        self._switch_until = -1.0
        self._last_heartbeat = -math.inf
        self.cycle = LimitCycle(1.0)  # thresholds set by configure
        self.configure(params, switch_ramp)

    # --- configuration (at a tick boundary) ---------------------------------
    def configure(self, params: SafetyParams, switch_ramp: float, now: float | None = None) -> None:
        self.params = params
        self.limit = torque_limit(
            params.torque_limit, self.device.torque_per_volt, self.device.reference_limit
        )
        self.switch_ramp = switch_ramp
        self._rate = switch_rate(self.limit, self.period, switch_ramp)  # N·m per tick
        self.cycle.configure(
            self.limit,
            enabled=params.limit_cycle,
            level=params.limit_cycle_level,
            reversals=params.limit_cycle_reversals,
            gap=params.limit_cycle_gap,
            saturation_time=params.saturation_time,
        )
        if now is not None and switch_ramp > 0:
            self._switch_until = now + switch_ramp

    # --- commands ------------------------------------------------------------
    def start(self, now: float) -> bool:
        """IDLE → RUNNING (activates and enables the device). False if not IDLE."""
        if self.state is not SafetyState.IDLE or self.device.lifecycle is Lifecycle.FAULT:
            return False
        self.device.activate()
        self.device.write_reference(0.0)
        self.device.write_enable(True)
        self.tau_out = 0.0
        self._last_heartbeat = now
        self.cycle.reset(now)  # a new run: no reversal, not saturated
        self.state = SafetyState.RUNNING
        if self.switch_ramp > 0:  # soft start: the torque rises from 0 at most at the switch rate
            self._switch_until = now + self.switch_ramp
        return True

    def stop(self, now: float) -> None:
        """A commanded stop: ramp to zero over ``stop_ramp``, then IDLE."""
        if self.state is SafetyState.RUNNING:
            self.state = SafetyState.STOPPING
            self._stop_from = self.tau_out
            self._stop_t0 = now
            self._stop_ramp = self.params.stop_ramp  # fixed now: a deploy cannot stretch it

    def estop(self) -> None:
        """Latched e-stop: zero torque now."""
        self._trip(SafetyState.ESTOP, Fault.ESTOP_COMMAND)

    def trip(self, fault: Fault) -> None:
        """A fault from outside the layer (e.g. the loop's overrun storm)."""
        self._trip(SafetyState.FAULT, fault)

    def reset(self) -> bool:
        """FAULT/ESTOP → IDLE, if the device's lines allow. False if they do not."""
        state = self.state
        if state is not SafetyState.FAULT and state is not SafetyState.ESTOP:
            return state is SafetyState.IDLE
        try:
            self.device.clear_fault()
        except Exception:
            return False
        self.state = SafetyState.IDLE
        self.fault = Fault.NONE
        self.tau_out = 0.0
        return True

    def idle(self) -> None:
        """The loop is ending: outputs safe; RUNNING or STOPPING becomes IDLE (faults stay latched)."""
        self.device.deactivate()
        self.tau_out = 0.0
        state = self.state
        if state is SafetyState.RUNNING or state is SafetyState.STOPPING:
            self.state = SafetyState.IDLE

    def heartbeat(self, now: float) -> None:
        self._last_heartbeat = now

    # --- the tick -------------------------------------------------------------
    def apply(self, now: float, tau: float, velocity: float, reading: DeviceReading) -> float:
        """Bound ``tau`` (N·m at the knob), write it, return what was written. Every tick ends
        with the device's :meth:`~hapticbox.target.device.base.Device.commit` (a serial backend
        sends its command frame there, safe outputs included)."""
        out = self._apply(now, tau, velocity, reading)
        self.device.commit()
        return out

    def _apply(self, now: float, tau: float, velocity: float, reading: DeviceReading) -> float:
        if reading.estop and self.state is not SafetyState.ESTOP:
            self._trip(SafetyState.ESTOP, Fault.ESTOP_LINE)
        elif (reading.amp_fault or self.device.lifecycle is Lifecycle.FAULT) and (
            # `is`, not `in (...)`: no tuple per tick while the device's fault line stays up
            self.state is SafetyState.RUNNING
            or self.state is SafetyState.STOPPING
            or self.state is SafetyState.IDLE
        ):
            self._trip(SafetyState.FAULT, Fault.DEVICE)
        state = self.state
        if state is SafetyState.FAULT or state is SafetyState.ESTOP or state is SafetyState.IDLE:
            self.tau_out = 0.0
            return 0.0
        p = self.params
        # the bounds of limits.py on floats, written out (a call each costs more than the test):
        # velocity_trips ⇔ not |θ̂̇| ≤ ω_max (NaN trips too); torque_nonfinite ⇔ not |τ| < ∞
        if not abs(velocity) <= p.velocity_limit:
            self._trip(SafetyState.FAULT, Fault.VELOCITY if velocity == velocity else Fault.NONFINITE)
            return 0.0
        if not abs(tau) < math.inf:
            self._trip(SafetyState.FAULT, Fault.NONFINITE)
            return 0.0
        if state is SafetyState.RUNNING and p.watchdog and now - self._last_heartbeat > p.heartbeat_timeout:
            self.watchdog_tripped += 1
            self.stop(now)
            state = self.state
        lim = self.limit
        if state is SafetyState.STOPPING:
            ramp = self._stop_ramp
            frac = 1.0 - (now - self._stop_t0) / ramp if ramp > 0.0 else 0.0
            if frac <= 0.0:
                self.tau_out = 0.0
                self.device.deactivate()
                self.state = SafetyState.IDLE
                return 0.0
            tau = self._stop_from * frac
        out = lim if tau > lim else -lim if tau < -lim else tau  # saturate(tau, lim) on a float
        if now < self._switch_until:  # bumpless switch: rate limit, then the limit again
            out = rate_limited(out, self.tau_out, self._rate, lim)
        fault = self.cycle.observe1(now, out)  # what is about to be written
        if fault is not Fault.NONE:
            self._trip(SafetyState.FAULT, fault)
            return 0.0
        dev = self.device
        u = out / dev.torque_per_volt  # volts(out, K_τV, V_max) on a float: u = τ/K_τV, clipped
        vmax = dev.reference_limit
        dev.write_reference(vmax if u > vmax else -vmax if u < -vmax else u)
        self.tau_out = out
        return out

    def _trip(self, state: SafetyState, fault: Fault) -> None:
        self.device.fault(FAULT_TEXT[fault])  # zero reference, enable off, writes refused
        self.tau_out = 0.0
        was = self.state
        latched = was is SafetyState.FAULT or was is SafetyState.ESTOP
        if not latched or state is SafetyState.ESTOP:
            self.fault = fault
        self.state = state
