"""The tick builds no containers: no list/tuple/dict/set displays or comprehensions in its code.

Read from the bytecode of every function the loop calls per tick (the fast
estimators, the safety layer, the tick itself). A multiple assignment of more
than three names (``a, b, c, d = ...``) builds a tuple and is caught too; the
compiler turns two or three into stack swaps.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest
from hapticbox.target.control import excitation, lag, laws, modes, passivity
from hapticbox.target.device.base import Device
from hapticbox.target.device.events import DeviceEvents
from hapticbox.target.device.serial_device import SerialDevice
from hapticbox.target.device.sim import SimDevice
from hapticbox.target.estimation import edge_fit, kalman, kalman_fast, transducer
from hapticbox.target.loop.loop import Loop
from hapticbox.target.safety import limits
from hapticbox.target.safety.layer import SafetyLayer
from hapticbox.target.teleop import coupling, slot
from hbox_bytecode import builds

TICK_PATH: list[Callable[..., object]] = [
    Loop.tick,
    Loop._swap_pending,
    Loop._take_commands,
    Loop._read,
    Loop._estimate,
    Loop._control,
    Loop._account_lateness,
    Loop._safety_write,
    Loop._record,
    Device.read,
    Device.write_reference,
    Device.commit,
    SimDevice.ground_truth,
    SerialDevice.wait_sample,
    SerialDevice._pull,
    SerialDevice._read,
    SerialDevice._fill,
    SerialDevice.commit,
    SerialDevice._dac_code,
    # not listed: SerialDevice._feed and wire's decoder, which build each frame's object and a
    # list of them per read (the serial backend's known cost: BENCHMARKS.md "Loop body")
    SerialDevice._other,
    SerialDevice._lose_link,
    DeviceEvents.push,
    SafetyLayer.apply,
    SafetyLayer._apply,
    SafetyLayer._trip,
    SafetyLayer.reset,
    SafetyLayer.start,
    SafetyLayer.stop,
    SafetyLayer.estop,
    SafetyLayer.trip,
    SafetyLayer.configure,
    limits.velocity_trips,
    limits.torque_nonfinite,
    limits.torque_limit,
    limits.switch_rate,
    limits.rate_limited,
    limits.volts,
    limits.LimitCycle.configure,
    limits.LimitCycle.reset,
    limits.LimitCycle.observe,
    limits.LimitCycle.observe1,
    limits.LimitCycle.cycling,
    limits.LimitCycle.held,
    modes.OpenLoopImpedance.update,
    modes.ForceFeedbackImpedance.update,
    modes.Admittance.update,
    excitation.Excitation.update,
    excitation.Excitation.carry_over,
    modes.Controller.carry_over,
    coupling.Coupling.update,
    coupling.Coupling.publish,
    coupling.PositionPosition.coupling,
    coupling.PositionForce.coupling,
    slot.Slot.begin,
    slot.Slot.set,
    slot.Slot.end,
    slot.Slot.read_into,
    slot.TeleopPort.link_up.fget,
    passivity.PassivityController.apply,
    passivity.PassivityController.apply1,
    passivity.PassivityController.written,
    transducer.TransducerFilter.update,
    transducer.TransducerFilter.update1,
    laws.where,
    laws.minimum,
    laws.saturate,
    laws.nan_to_zero,
    laws.zeros_like,
    laws.anyof,
    laws.allof,
    laws.disk_reference,
    laws.impedance,
    laws.force_feedback,
    laws.zoh2_position,
    laws.zoh2_velocity,
    laws.zoh1_position,
    laws.first_order_velocity,
    laws.static_position,
    laws.pd,
    laws.deadband,
    lag.LagCompensator.apply,
    lag.LagCompensator.written,
    lag.LagCompensator.reset,
    lag.LagCompensator.carry_over,
    kalman.KinematicKalman.update,
    kalman.ThesisMeasurement.update,
    kalman.EdgeKalman.update,
    kalman.EdgeKalman._stand,
    kalman.EdgeKalman._constrain,
    kalman.Truncation.apply,
    kalman_fast.PlainCore.start3,
    kalman_fast.PlainCore._predict,
    kalman_fast.PlainCore.predict,
    kalman_fast.PlainCore.predict_dt,
    kalman_fast.PlainCore._update,
    kalman_fast.PlainCore.update_position,
    kalman_fast.PlainCore.update_velocity,
    kalman_fast.PlainCore.update_all,
    kalman_fast.PlainCore.state,
    kalman_fast.PlainCore.covariance,
    kalman_fast.SteadyStateKalman.update,
    edge_fit.EdgeFit.update,
    edge_fit.EdgeFit._on_edge,
    edge_fit.EdgeFit._from_rest1,
    edge_fit.EdgeFit._fit,
    edge_fit.EdgeFit._fit_n,
    edge_fit.EdgeFit._from_rest2,
    edge_fit.EdgeFit._start_fit,
    edge_fit.EdgeFit._to_rest,
    edge_fit._solve,
]


_builds = builds


@pytest.mark.parametrize("fn", TICK_PATH, ids=lambda f: f.__qualname__)
def test_builds_no_container_per_tick(fn: Callable[..., object]) -> None:
    code = fn.__code__
    assert _builds(code) == [], f"{fn.__qualname__} ({code.co_filename}) builds per tick"


def test_the_scan_sees_a_built_tuple() -> None:
    def four(p: list[float]) -> float:
        a, b, c, d = p[0], p[1], p[2], p[3]
        return a + b + c + d

    def three(p: list[float]) -> float:
        a, b, c = p[0], p[1], p[2]
        return a + b + c

    assert _builds(four.__code__) == [f"line {four.__code__.co_firstlineno + 1}: BUILD_TUPLE"]
    assert _builds(three.__code__) == []
