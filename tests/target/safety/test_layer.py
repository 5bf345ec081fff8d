"""The safety layer: bounded torque, zero torque on the tick of any fault, explicit reset."""

from __future__ import annotations

import itertools
import math

import pytest
from hapticbox.common.params import ParameterSet, SafetyParams
from hapticbox.target.device.base import Lifecycle
from hapticbox.target.device.sim import SimDevice
from hapticbox.target.safety.layer import Fault, SafetyLayer, SafetyState
from hypothesis import given, settings
from hypothesis import strategies as st

T = 1e-3


def _layer(**safety: object) -> tuple[SimDevice, SafetyLayer]:
    p = ParameterSet.from_dict({"safety": {"watchdog": False, **safety}})
    dev = SimDevice(p.sim)
    return dev, SafetyLayer(dev, p.safety, T, switch_ramp=0.0)


def _running(**safety: object) -> tuple[SimDevice, SafetyLayer]:
    dev, s = _layer(**safety)
    assert s.start(0.0)
    return dev, s


def test_torque_is_saturated_at_the_set_limit() -> None:
    dev, s = _running(torque_limit=1.0)
    r = dev.read()
    assert s.apply(0.0, 5.0, 0.0, r) == 1.0
    assert dev.output_reference == pytest.approx(1.0 / dev.torque_per_volt)
    assert s.apply(0.0, -5.0, 0.0, r) == -1.0
    assert s.apply(0.0, 0.3, 0.0, r) == 0.3


def test_the_limit_never_exceeds_what_the_device_can_do() -> None:
    dev = SimDevice()
    s = SafetyLayer(dev, SafetyParams(torque_limit=10.0, watchdog=False), T)  # unvalidated on purpose
    device_max = abs(dev.torque_per_volt) * dev.reference_limit
    assert s.limit == device_max
    s.start(0.0)
    r = dev.read()
    assert s.apply(1.0, 10.0, 0.0, r) == device_max  # after the soft start


def test_start_is_soft_the_torque_rises_at_the_switch_rate() -> None:
    p = ParameterSet.from_dict({"safety": {"watchdog": False, "torque_limit": 2.0}})
    dev = SimDevice(p.sim)
    s = SafetyLayer(dev, p.safety, T, switch_ramp=0.05)
    assert s.start(0.0)
    r = dev.read()
    outs = [s.apply(k * T, 2.0, 0.0, r) for k in range(1, 61)]
    step = 2.0 * T / 0.05  # full scale per switch_ramp
    assert outs[0] == pytest.approx(step)
    assert all(b - a <= step + 1e-12 for a, b in itertools.pairwise(outs))
    assert outs[-1] == 2.0  # after the ramp: what the controller asks


def test_a_lowered_limit_holds_on_the_tick_it_is_deployed() -> None:
    dev, s = _running(torque_limit=2.0)
    r = dev.read()
    assert s.apply(0.0, 1.8, 0.0, r) == 1.8
    lower = ParameterSet.from_dict({"safety": {"watchdog": False, "torque_limit": 0.5}}).safety
    s.configure(lower, switch_ramp=0.05, now=T)  # a deploy: the bumpless rate limit is on
    outs = [s.apply(T * k, 1.8, 0.0, r) for k in range(1, 60)]
    assert max(abs(o) for o in outs) <= 0.5
    assert outs[0] == 0.5


def test_a_deploy_while_stopping_cannot_stretch_the_stop_ramp() -> None:
    dev, s = _running(stop_ramp=0.1)
    r = dev.read()
    s.apply(0.0, 1.0, 0.0, r)
    s.stop(0.0)
    assert s.apply(0.09, 1.0, 0.0, r) == pytest.approx(0.1)
    longer = ParameterSet.from_dict({"safety": {"watchdog": False, "stop_ramp": 5.0}}).safety
    s.configure(longer, switch_ramp=0.0, now=0.09)
    assert s.apply(0.095, 1.0, 0.0, r) == pytest.approx(0.05)  # still the ramp begun at stop
    assert s.apply(0.1, 1.0, 0.0, r) == 0.0
    assert s.state is SafetyState.IDLE


@pytest.mark.parametrize(
    "path",
    ["estop-command", "estop-line", "amp-fault", "velocity", "nonfinite-torque", "nan-velocity", "overrun"],
)
def test_every_fault_path_gives_zero_torque_on_that_tick(path: str) -> None:
    dev, s = _running()
    r = dev.read()
    assert s.apply(0.0, 1.0, 0.0, r) == 1.0
    tau, vel = 1.0, 0.0
    if path == "estop-command":
        s.estop()
    elif path in ("estop-line", "amp-fault"):
        dev.inject("estop" if path == "estop-line" else "amp-fault")
        r = dev.read()
    elif path == "velocity":
        vel = 31.0
    elif path == "nonfinite-torque":
        tau = math.inf
    elif path == "nan-velocity":
        vel = math.nan
    elif path == "overrun":
        s.trip(Fault.OVERRUN)
    assert s.apply(0.001, tau, vel, r) == 0.0
    assert s.state in (SafetyState.FAULT, SafetyState.ESTOP)
    assert dev.lifecycle is Lifecycle.FAULT
    assert dev.output_reference == 0.0
    assert dev.output_enable is False
    # latched: still zero, whatever comes next
    assert s.apply(0.002, 1.0, 0.0, dev.read()) == 0.0


def test_a_stale_command_is_never_resent_after_a_fault() -> None:
    dev, s = _running()
    r = dev.read()
    s.apply(0.0, 2.0, 0.0, r)
    s.estop()
    s.apply(0.001, 2.0, 0.0, r)
    assert s.reset()
    assert s.state is SafetyState.IDLE
    # reset alone writes nothing: zero until an explicit start
    assert s.apply(0.002, 2.0, 0.0, dev.read()) == 0.0
    assert dev.output_reference == 0.0
    assert s.start(0.003)
    assert dev.output_reference == 0.0  # start begins from zero torque


def test_reset_is_refused_while_the_line_is_asserted() -> None:
    dev, s = _running()
    dev.inject("estop")
    s.apply(0.0, 1.0, 0.0, dev.read())
    assert s.state is SafetyState.ESTOP
    assert not s.reset()
    dev.inject("estop", active=False)
    dev.read()
    assert s.reset()


def test_commanded_stop_ramps_then_idles() -> None:
    dev, s = _running(stop_ramp=0.01)
    r = dev.read()
    s.apply(0.0, 1.0, 0.0, r)
    s.stop(0.0)
    outs = [s.apply(k * T, 1.0, 0.0, r) for k in range(1, 12)]
    assert outs[0] == pytest.approx(0.9)
    assert all(a >= b for a, b in itertools.pairwise(outs))
    assert outs[-1] == 0.0
    assert s.state is SafetyState.IDLE
    assert dev.lifecycle is Lifecycle.INACTIVE


def test_watchdog_ramps_to_zero_and_idles_without_a_host() -> None:
    dev, s = _layer(watchdog=True, heartbeat_timeout=0.05, stop_ramp=0.02)
    s.start(0.0)
    r = dev.read()
    t = 0.0
    for _ in range(40):  # host seen
        t += T
        s.heartbeat(t)
        assert s.apply(t, 1.0, 0.0, r) == 1.0
    for _ in range(100):  # host gone
        t += T
        s.apply(t, 1.0, 0.0, r)
    assert s.state is SafetyState.IDLE
    assert s.watchdog_tripped == 1
    assert s.apply(t + T, 1.0, 0.0, r) == 0.0


def test_watchdog_can_be_disabled_for_stand_alone_use() -> None:
    dev, s = _running(watchdog=False)
    r = dev.read()
    assert all(s.apply(k * T, 1.0, 0.0, r) == 1.0 for k in range(2000))


def test_switch_rate_limit_is_bumpless() -> None:
    dev, s = _running(torque_limit=2.0)
    r = dev.read()
    s.apply(0.0, 0.0, 0.0, r)
    s.configure(s.params, switch_ramp=0.1, now=0.0)
    out = s.apply(T, 2.0, 0.0, r)
    assert out == pytest.approx(2.0 * T / 0.1)  # full scale per switch_ramp
    later = s.apply(0.2, 2.0, 0.0, r)  # after the window: no limit
    assert later == 2.0


@settings(max_examples=200, deadline=None)
@given(
    limit=st.floats(0.01, 2.73),
    steps=st.lists(
        st.tuples(
            st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e6, 1e6)),
            st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-50, 50)),
            st.sampled_from(
                ["none", "none", "none", "start", "stop", "estop", "reset", "switch", "heartbeat"]
            ),
        ),
        max_size=60,
    ),
)
def test_torque_never_exceeds_the_limit(limit: float, steps: list[tuple[float, float, str]]) -> None:
    """Property: over any sequence of commands, torques and velocity estimates, |τ| ≤ limit
    and the reference written is ≤ limit / |N·m per V|."""
    p = ParameterSet.from_dict({"safety": {"torque_limit": limit, "heartbeat_timeout": 0.01}})
    dev = SimDevice(p.sim)
    s = SafetyLayer(dev, p.safety, T, switch_ramp=0.02)
    vmax = limit / abs(dev.torque_per_volt) * (1 + 1e-12)
    t = 0.0
    for tau, vel, cmd in steps:
        t += T
        if cmd == "start":
            s.start(t)
        elif cmd == "stop":
            s.stop(t)
        elif cmd == "estop":
            s.estop()
        elif cmd == "reset":
            s.reset()
        elif cmd == "switch":
            s.configure(SafetyParams(torque_limit=limit), 0.02, now=t)
        elif cmd == "heartbeat":
            s.heartbeat(t)
        out = s.apply(t, tau, vel, dev.read())
        assert abs(out) <= limit
        assert abs(dev.output_reference) <= vmax
        if s.state in (SafetyState.FAULT, SafetyState.ESTOP, SafetyState.IDLE):
            assert out == 0.0
            assert dev.output_reference == 0.0
