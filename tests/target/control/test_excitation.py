"""The excitation mode: the table played on the loop's time base, zero outside it, the velocity
guard latched until START, the table restarted at START, and the set's table validated."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import MODE_CODES
from hapticbox.target.control import registry
from hapticbox.target.control.environment import from_params
from hapticbox.target.control.excitation import Excitation
from hapticbox.target.device.sim import SimDevice
from hapticbox.target.estimation.base import Estimate
from hapticbox.target.loop.loop import Loop
from hapticbox.target.loop.telemetry import INDEX

T = 1e-3


def _mode(t: list[float], torque: list[float], guard: float = 10.0) -> Excitation:
    env = from_params(ParameterSet.default().environment)
    return Excitation(env, T, t, torque, guard)


def _play(m: Excitation, ticks: int, velocity: float = 0.0) -> np.ndarray:
    est = Estimate()
    est.velocity = velocity
    return np.array([m.update(est, 0.0) for _ in range(ticks)])


def test_the_table_is_interpolated_on_ticks_since_start_and_zero_outside() -> None:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.002, 0.05, 12)) + 0.01
    tau = rng.uniform(-0.3, 0.3, 12)
    m = _mode(list(t), list(tau))
    out = _play(m, 700)
    k = np.arange(700) * T
    want = np.where((k >= t[0]) & (k <= t[-1]), np.interp(k, t, tau), 0.0)
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-12)
    assert (k > t[-1]).sum() > 50
    assert np.all(out[k > t[-1]] == 0.0)
    assert np.all(out[k < t[0]] == 0.0)
    assert m.tau_ref == -out[-1]


def test_an_empty_table_is_zero_torque() -> None:
    assert np.all(_play(_mode([], []), 50) == 0.0)


def test_the_velocity_guard_latches_until_the_next_start() -> None:
    m = _mode([0.0, 1.0], [0.2, 0.2], guard=5.0)
    assert np.all(_play(m, 10, velocity=4.9) == pytest.approx(0.2))
    assert _play(m, 1, velocity=-5.1)[0] == 0.0  # |θ̂̇| > ω_g, either direction
    assert np.all(_play(m, 20, velocity=0.0) == 0.0)  # slow again: still zero
    assert m.guarded
    m.reset()  # a START
    assert not m.guarded
    assert np.all(_play(m, 10) == pytest.approx(0.2))


def test_a_nan_velocity_does_not_trip_the_guard() -> None:
    m = _mode([0.0, 1.0], [0.1, 0.1], guard=1.0)
    assert np.all(_play(m, 5, velocity=math.nan) == pytest.approx(0.1))


def test_start_restarts_the_table() -> None:
    m = _mode([0.0, 0.01, 0.02], [0.0, 0.5, 0.0])
    first = _play(m, 30)
    m.reset()
    np.testing.assert_array_equal(_play(m, 30), first)
    assert first[10] == pytest.approx(0.5)


def test_the_mode_is_registered_with_its_telemetry_code() -> None:
    assert registry.get("excitation") is Excitation
    assert MODE_CODES["excitation"] == Excitation.code == 3
    assert not Excitation.batch


def test_the_loop_plays_the_table_through_the_safety_layer() -> None:
    """On the simulated device with the hand off: the written torque follows the table (soft
    start at the first edge, limited by the safety layer's torque limit), the knob turns +θ."""
    pset = ParameterSet.default().with_values(
        {
            "safety.watchdog": False,
            "safety.torque_limit": 0.2,
            "sim.operator.script": "release",
            "controller.mode": "excitation",
            "controller.excitation.t": [0.0, 0.1, 0.101, 0.14, 0.141, 0.3],
            "controller.excitation.torque": [0.0, 0.0, 0.15, 0.15, 0.0, 0.0],
        }
    )
    loop = Loop(SimDevice(pset.sim, period=T), pset)
    loop.start()
    loop.run(ticks=300)
    rows = loop.ring.latest(300)
    out = rows[:, INDEX["tau_out"]]
    assert np.all(rows[:, INDEX["mode"]] == 3)
    assert np.all(np.abs(out) <= 0.2 + 1e-12)
    assert np.all(out[:95] == 0.0)
    assert np.max(out) == pytest.approx(0.15, abs=0.01)
    assert rows[-1, INDEX["count"]] - rows[0, INDEX["count"]] > 10  # a positive torque turns +θ


@pytest.mark.parametrize(
    ("fields", "field", "why"),
    [
        ({"t": [0.0, 0.1], "torque": [0.1]}, "controller.excitation.torque", "1 values for 2 times"),
        (
            {"t": [0.0, 0.2, 0.1], "torque": [0, 0, 0]},
            "controller.excitation.t",
            r"t\[2\] = 0.1 does not increase",
        ),
        (
            {"t": [0.0, 0.1], "torque": [0.0, 2.6]},
            r"controller.excitation.torque\[1\]",
            "beyond the torque limit",
        ),
        ({"t": [0.0, math.inf], "torque": [0.0, 0.0]}, r"controller.excitation.t\[1\]", "not finite"),
        ({"t": [0.0, 1.0], "torque": [math.nan, 0.0]}, r"controller.excitation.torque\[0\]", "not finite"),
        ({"t": [-1.0, 1.0], "torque": [0.0, 0.0]}, r"controller.excitation.t\[0\]", "out of range"),
        ({"velocity_guard": 0.0}, "controller.excitation.velocity_guard", "out of range"),
    ],
)
def test_a_bad_table_is_refused_naming_the_field(fields: dict[str, object], field: str, why: str) -> None:
    with pytest.raises(ParameterError, match=rf"{field}: .*{why}"):
        ParameterSet.from_dict({"controller": {"mode": "excitation", "excitation": fields}})


def test_too_many_rows_are_refused() -> None:
    n = 10_001
    with pytest.raises(ParameterError, match=rf"controller\.excitation\.t: {n} items: at most 10000"):
        ParameterSet.from_dict({"controller": {"excitation": {"t": list(range(n)), "torque": [0.0] * n}}})


def test_the_torque_limit_the_table_is_checked_against_is_the_sets() -> None:
    fields = {"t": [0.0, 0.1], "torque": [0.0, 0.6]}
    ParameterSet.from_dict({"controller": {"excitation": fields}})  # within the default 2.5 N·m
    with pytest.raises(ParameterError, match=r"torque\[1\]: 0.6 N·m is beyond .*= 0.5 N·m"):
        ParameterSet.from_dict({"controller": {"excitation": fields}, "safety": {"torque_limit": 0.5}})


def test_a_live_deploy_keeps_the_tables_clock_and_a_tripped_guard() -> None:
    """Review finding: a live `hbox set` built a fresh controller and replayed the table with the
    guard re-armed, on a knob the guard had stopped."""
    old = _mode([0.0, 10.0], [0.15, 0.15], guard=2.0)
    _play(m := old, 100)
    assert _play(m, 1, velocity=5.0)[0] == 0.0  # tripped
    new = _mode([0.0, 10.0], [0.15, 0.15], guard=2.0)  # the same table, deployed live
    new.carry_over(old)
    assert new.ticks == old.ticks
    assert _play(new, 1)[0] == 0.0  # still tripped: no torque until the next START
    new.reset()  # START
    assert _play(new, 1)[0] == pytest.approx(0.15)
    # a new table: the clock runs on, the cursor is found in the new one
    mid = _mode([0.0, 10.0], [0.1, 0.1])
    _play(mid, 150)
    longer = _mode([0.0, 0.05, 0.2, 10.0], [0.0, 0.1, 0.2, 0.2])
    longer.carry_over(mid)
    assert longer.row == 1  # t = 0.15 s lies in [0.05, 0.2)
    assert _play(longer, 1)[0] == pytest.approx(0.1 + 0.1 * (0.15 - 0.05) / 0.15)


def test_a_live_deploy_in_the_loop_does_not_replay_a_stopped_table() -> None:
    pset = ParameterSet.default().with_values(
        {
            "safety.watchdog": False,
            "controller.mode": "excitation",
            "controller.excitation.t": [0.0, 20.0],
            "controller.excitation.torque": [0.15, 0.15],
            "controller.excitation.velocity_guard": 2.0,
            "sim.operator.script": "release",
        }
    )
    loop = Loop(SimDevice(pset.sim, period=T), pset)
    loop.start()
    loop.run(ticks=4000)  # the free knob speeds up past 2 rad/s: the guard trips
    assert loop.ring.latest(1)[0, INDEX["tau_cmd"]] == 0.0
    assert np.any(loop.ring.latest(4000)[:, INDEX["tau_cmd"]] > 0.1)  # it did play first
    loop.deploy(pset.with_values({"environment.stiffness": 3.0}), 2)  # an unrelated live change
    loop.run(ticks=200)
    rows = loop.ring.latest(200)
    assert rows[-1, INDEX["revision"]] == 2
    assert np.all(rows[:, INDEX["tau_cmd"]] == 0.0)  # not one tick of torque again
    loop.shutdown()
