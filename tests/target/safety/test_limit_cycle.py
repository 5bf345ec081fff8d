"""A limit cycle at the torque limit is a fault with zero torque; a steady push at the limit is not.

The detector (:class:`hapticbox.target.safety.limits.LimitCycle`) on made-up torques, the
safety layer on its own, and whole runs of the real-time loop on the simulated Haptic Box
(virtual clock): the thesis admittance on a released knob (the demo's chatter) and a hand
pushing into a stiff wall until the torque saturates. The batch loop runs the same check.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import Fault, SafetyState
from hapticbox.host.zwidth import sweep
from hapticbox.target.batch.script import PiecewiseScript
from hapticbox.target.device.base import Lifecycle
from hapticbox.target.device.sim import SimDevice
from hapticbox.target.loop.loop import Loop
from hapticbox.target.loop.telemetry import INDEX, TelemetryRing
from hapticbox.target.safety.layer import SafetyLayer
from hapticbox.target.safety.limits import LimitCycle
from hbox_batch import batch_loop, sequential_rows

T = 1e-3
LIMIT = 2.5


def _square(hz: float, seconds: float, amp: float = LIMIT) -> np.ndarray:
    t = np.arange(1, round(seconds / T) + 1) * T
    return amp * np.sign(np.sin(2 * np.pi * hz * t + 0.1))


def _first_trip(tau: np.ndarray, **kw: float) -> tuple[int, bool]:
    """The tick (0-based) at which a float detector trips on ``tau``, and whether by cycling."""
    det = LimitCycle(LIMIT, **kw)  # type: ignore[arg-type]
    for i, x in enumerate(tau):
        now = (i + 1) * T
        det.observe(now, float(x))
        if det.cycling():
            return i, True
        if det.held(now):
            return i, False
    return -1, False


def test_a_fast_swing_between_the_limits_trips_on_the_tenth_reversal() -> None:
    tau = _square(56.0, 1.0)
    i, cycling = _first_trip(tau)
    assert cycling
    s = np.sign(tau)
    rev = np.flatnonzero(s[1:] != s[:-1]) + 1  # every sign change of a ±limit square wave reverses
    assert i == rev[9]  # the 10th reversal, not earlier, not later
    n, _ = _first_trip(tau, reversals=20)
    assert n == rev[19]


def test_slow_swings_a_ring_below_the_level_and_a_steady_push_are_not_limit_cycles() -> None:
    assert _first_trip(_square(3.0, 3.0))[0] == -1  # a fast hand: ≥ 50 ms between reversals
    assert _first_trip(_square(56.0, 3.0, amp=0.9 * LIMIT))[0] == -1  # below 95 % of the limit
    assert _first_trip(np.full(3000, -LIMIT))[0] == -1  # pushing into a wall at the limit
    # a cycle interrupted before its 10th reversal starts its chain again
    burst = np.concatenate([_square(56.0, 0.07), np.zeros(100), _square(56.0, 0.07)])
    assert _first_trip(burst)[0] == -1
    assert _first_trip(_square(56.0, 3.0), enabled=False)[0] == -1  # type: ignore[arg-type]


def test_sustained_saturation_trips_only_when_asked_for() -> None:
    push = np.concatenate([np.zeros(10), np.full(3000, LIMIT)])
    assert _first_trip(push)[0] == -1  # off by default
    i, cycling = _first_trip(push, saturation_time=1.0)
    assert not cycling
    assert i == 10 + 1000 - 1 or i == 10 + 1000  # 1 s after the torque reached the limit
    dip = push.copy()
    dip[500] = 0.0  # a break resets the clock
    j, _ = _first_trip(dip, saturation_time=1.0)
    assert j == i + 491 or j == i + 490


def test_arrays_compute_what_floats_compute() -> None:
    rng = np.random.default_rng(3)
    G, n = 40, 1500
    hz = rng.uniform(2.0, 80.0, G)
    amp = rng.uniform(0.5, 1.2, G) * LIMIT
    t = np.arange(1, n + 1) * T
    tau = np.clip(amp * np.sin(2 * np.pi * np.outer(t, hz)) + rng.normal(0, 0.3, (n, G)), -LIMIT, LIMIT)
    arr = LimitCycle(LIMIT, saturation_time=0.2, like=np.zeros(G))
    first = np.full(G, -1)
    for i in range(n):
        arr.observe(float(t[i]), tau[i])
        hit = (arr.cycling() | arr.held(float(t[i]))) & (first < 0)
        first[hit] = i
    seq = [_first_trip(tau[:, g], saturation_time=0.2)[0] for g in range(G)]
    np.testing.assert_array_equal(first, seq)
    assert (first >= 0).any()
    assert (first < 0).any()  # both kinds of cell: the comparison can fail


def _layer(**safety: object) -> tuple[SimDevice, SafetyLayer]:
    p = ParameterSet.from_dict({"safety": {"watchdog": False, **safety}})
    dev = SimDevice(p.sim)
    layer = SafetyLayer(dev, p.safety, T, switch_ramp=0.0)
    assert layer.start(0.0)
    return dev, layer


def test_the_layer_faults_with_zero_torque_on_the_completing_tick_and_a_start_begins_afresh() -> None:
    dev, layer = _layer()
    tau = _square(56.0, 1.0)
    written = []
    for i, x in enumerate(tau):
        written.append(layer.apply((i + 1) * T, float(x), 0.0, dev.read()))
        if layer.state is SafetyState.FAULT:
            break
    assert layer.fault is Fault.LIMIT_CYCLE
    assert written[-1] == 0.0
    assert max(abs(w) for w in written[:-1]) == LIMIT  # the cycle itself was written until then
    assert dev.lifecycle is Lifecycle.FAULT  # enable dropped, reference zeroed, writes refused
    assert layer.apply(2.0, LIMIT, 0.0, dev.read()) == 0.0  # latched
    assert layer.reset()
    assert layer.start(2.0)
    # a fresh run: the old chain is gone, so nine reversals do not trip
    for i, x in enumerate(_square(56.0, 0.08)):
        assert layer.apply(2.0 + (i + 1) * T, float(x), 0.0, dev.read()) != 0.0 or x == 0.0
    assert layer.state is SafetyState.RUNNING


def test_the_layer_can_be_told_to_fault_on_sustained_saturation() -> None:
    dev, layer = _layer(saturation_time=0.5)
    for i in range(2000):
        out = layer.apply((i + 1) * T, -10.0, 0.0, dev.read())
        if layer.state is SafetyState.FAULT:
            break
    assert layer.fault is Fault.SATURATION
    assert out == 0.0
    assert 499 <= i <= 501


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("limit_cycle_reversals", 1, ">= 2"),
        ("limit_cycle_gap", 0.0, "> 0"),
        ("limit_cycle_level", 1.5, "<= 1"),
        ("saturation_time", -1.0, ">= 0"),
        ("limit_cycle", 1, "true or false"),
    ],
)
def test_bad_settings_are_refused_naming_the_field(field: str, value: object, words: str) -> None:
    with pytest.raises(ParameterError) as e:
        ParameterSet.from_dict({"safety": {field: value}})
    assert f"safety.{field}" in str(e.value)
    assert words in str(e.value)


def test_the_check_is_on_by_default() -> None:
    s = ParameterSet.default().safety
    assert s.limit_cycle is True
    assert s.limit_cycle_reversals == 10
    assert s.saturation_time == 0.0


# --- whole runs on the simulated Haptic Box ------------------------------------------------------

RELEASED_ADMITTANCE = sweep.Config(mode="admittance", estimator="kf_ca", case="released", seconds=2.0)
SPRING = {"k": 2.0, "b": 0.0, "I": 0.0}


def test_a_released_admittance_faults_on_its_limit_cycle_with_zero_torque_from_that_tick() -> None:
    """The demo's failure (thesis admittance PD, the knob let go after a flick): without the check it
    chatters at ±2.5 N·m until the end; with it (the default) the layer faults LIMIT_CYCLE."""
    _, off = sweep.run_sequential(
        sweep.Config(**{**RELEASED_ADMITTANCE.__dict__, "overrides": {"safety.limit_cycle": False}}),
        SPRING,
        record=True,
    )
    _, on = sweep.run_sequential(RELEASED_ADMITTANCE, SPRING, record=True)
    assert off is not None
    assert on is not None
    tau_off = off[:, INDEX["tau_out"]]
    assert (off[:, INDEX["fault"]] == 0).all()
    assert (np.abs(tau_off[-500:]) >= 0.95 * LIMIT).sum() > 100  # still chattering at the end
    fault = on[:, INDEX["fault"]]
    i = int(np.flatnonzero(fault)[0])
    assert fault[i] == Fault.LIMIT_CYCLE
    assert (on[i:, INDEX["safety_state"]] == SafetyState.FAULT).all()
    assert (on[i:, INDEX["tau_out"]] == 0.0).all()  # zero from the tick of the fault
    np.testing.assert_array_equal(on[:i, INDEX["tau_out"]], tau_off[:i])  # the same run until then
    t_release = 0.15
    assert t_release < on[i, INDEX["t"]] < t_release + 0.6  # within a few cycles of the release
    assert np.abs(on[:i, INDEX["tau_out"]]).max() >= 0.95 * LIMIT


def test_the_batch_loop_trips_on_the_same_tick_as_the_layer() -> None:
    rows = sequential_rows(RELEASED_ADMITTANCE, SPRING)
    loop = batch_loop(RELEASED_ADMITTANCE, SPRING, ("tau_out",))
    loop.run(rows.shape[0])
    i = int(np.flatnonzero(rows[:, INDEX["fault"]])[0])
    assert loop.trip_tick[0] == i + 1  # 1-based ticks
    assert loop.fault[0] == Fault.LIMIT_CYCLE
    np.testing.assert_array_equal(loop.traces()["tau_out"][:, 0], rows[:, INDEX["tau_out"]])


def _wall_push(**safety: object) -> np.ndarray:
    """A firm hand pushes the knob into a stiff wall (k = 60 N·m/rad at 0.2 rad, b = 0.3) hard enough
    to saturate the motor (its intended angle 3 rad past the wall), holds, backs off: telemetry rows."""
    script = PiecewiseScript(
        [
            (0.0, 0.0, True),
            (0.1, 0.0, True),
            (1.0, 3.2, True),
            (3.5, 3.2, True),
            (4.0, 0.0, True),
            (9.0, 0.0, True),
        ]
    )
    pset = ParameterSet.default().with_values(
        {
            "controller.mode": "impedance",
            "estimator.name": "kf_ca_thesis",
            "environment.kind": "wall",
            "environment.wall_angle": 0.2,
            "environment.stiffness": 60.0,
            "environment.damping": 0.3,
            "safety.watchdog": False,
            **{f"safety.{k}": v for k, v in safety.items()},
            **script.settings(),
        }
    )
    ticks = 4500
    dev = SimDevice(pset.sim, period=T)
    loop = Loop(dev, pset, ring=TelemetryRing(capacity=ticks + 1))
    loop.start()
    loop.run(ticks=ticks)
    return loop.ring.latest(ticks)


def test_a_steady_push_into_a_wall_at_the_limit_is_not_a_fault() -> None:
    rows = _wall_push()
    tau = rows[:, INDEX["tau_out"]]
    at_limit = np.abs(tau) >= 0.95 * LIMIT
    assert at_limit.sum() * T > 2.0  # the torque sat at the limit for seconds
    assert (np.sign(tau[at_limit]) == -1).all()  # one way: the wall pushes back
    assert (rows[:, INDEX["fault"]] == 0).all()
    assert (rows[:, INDEX["safety_state"]] == SafetyState.RUNNING).all()
    # with sustained saturation switched on, the same push is a fault: the run really saturates
    held = _wall_push(saturation_time=1.0)
    codes = held[:, INDEX["fault"]]
    assert int(codes.max()) == Fault.SATURATION
    assert math.isclose(float(held[int(np.flatnonzero(codes)[0]), INDEX["tau_out"]]), 0.0)
