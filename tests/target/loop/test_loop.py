"""The loop: tick order, determinism, deploys at tick boundaries, storms, the ring."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.target.estimation.kalman_fast import FastKalmanCA
from hapticbox.target.loop.loop import Loop
from hapticbox.target.loop.telemetry import CHANNELS, INDEX, TelemetryRing
from hapticbox.target.safety.layer import Fault, SafetyState

from .conftest import make_loop


def _hold_rows(angle: float) -> dict[str, list[float]]:
    """An operator script, as rows in the set, that holds the knob at ``angle`` rad."""
    return {"t": [0.0, 1000.0], "theta": [angle, angle]}


def test_virtual_clock_is_deterministic() -> None:
    def run() -> np.ndarray:
        loop = make_loop(
            {
                "sim.operator.script": "fast-sweep",
                "environment.stiffness": 1.0,
                "environment.damping": 0.05,
                "sim.seed": 5,
            }
        )
        loop.start()
        loop.run(ticks=1500)
        rows = loop.ring.latest(1500)
        keep = [i for n, i in INDEX.items() if n not in ("lateness", "body")]
        return rows[:, keep]

    np.testing.assert_array_equal(run(), run())


def test_telemetry_has_every_tick_in_order() -> None:
    loop = make_loop()
    loop.start()
    loop.run(ticks=500)
    start, rows = loop.ring.drain()
    assert start == 0
    assert rows.shape == (500, len(CHANNELS))
    np.testing.assert_array_equal(rows[:, INDEX["seq"]], np.arange(500))
    np.testing.assert_allclose(rows[:, INDEX["t"]], np.arange(1, 501) * 1e-3)
    assert np.all(rows[:, INDEX["safety_state"]] == SafetyState.RUNNING)


def test_ring_counts_what_a_slow_reader_lost() -> None:
    ring = TelemetryRing(capacity=8)
    for k in range(20):
        s = ring.slot(ring.seq)
        ring.flat[s] = k
        ring.commit()
    start, rows = ring.drain()
    assert start == 12
    assert ring.lost == 12
    np.testing.assert_array_equal(rows[:, 0], np.arange(12, 20))


def test_deploy_swaps_at_a_tick_boundary_and_is_bumpless() -> None:
    loop = make_loop({"sim.operator.script": "hold", "controller.switch_ramp": 0.1})
    loop.start()
    loop.run(ticks=100)
    new = loop.pset.with_values({"environment.stiffness": 0.0, "environment.rest_angle": 1.0})
    new = new.with_values({"environment.stiffness": 2.0})  # 2 N·m/rad, 1 rad away: 2 N·m at once
    loop.deploy(new, revision=2)
    assert loop.bundle.revision == 1  # not before the tick
    loop.run(ticks=200)
    rows = loop.ring.latest(200)
    rev = rows[:, INDEX["revision"]]
    assert rev[0] == 2
    assert np.all(rev == 2)
    out = rows[:, INDEX["tau_out"]]
    steps = np.abs(np.diff(np.concatenate([[0.0], out])))
    assert steps.max() <= 2.5 * 1e-3 / 0.1 + 1e-12  # rate-limited: full scale per switch_ramp
    assert out[0] != rows[0, INDEX["tau_cmd"]]  # the first ticks were held back
    assert out[-1] == rows[-1, INDEX["tau_cmd"]]  # and then it got there


def test_a_bad_set_is_refused_before_it_reaches_the_loop() -> None:
    loop = make_loop()
    before = loop.pset.hash
    with pytest.raises(ParameterError, match=r"estimator\.name: 'nosuch' is not a known estimator"):
        loop.deploy(loop.pset.with_values({"estimator.name": "nosuch"}), revision=2)
    with pytest.raises(ParameterError, match=r"estimator\.settings\.q: "):
        loop.deploy(loop.pset.with_values({"estimator.settings.q": -1.0}), revision=2)
    with pytest.raises(ParameterError, match="loop.rate: 500 Hz differs"):
        loop.deploy(loop.pset.with_values({"loop.rate": 500.0, "sim.plant.substeps": 20}), revision=2)
    with pytest.raises(ParameterError, match="environment.kind: 'wall' is not linear"):
        loop.deploy(
            loop.pset.with_values({"controller.mode": "admittance", "environment.kind": "wall"}), revision=2
        )
    with pytest.raises(ParameterError, match="estimator.name: 'lpp' gives no acceleration"):
        loop.deploy(
            loop.pset.with_values({"estimator.name": "lpp", "environment.inertia": 0.001}), revision=2
        )
    with pytest.raises(ParameterError, match="environment.stiffness"):
        ParameterSet.default().with_values({"environment.stiffness": -1.0})
    loop.run(ticks=10)
    assert loop.pset.hash == before
    assert loop.bundle.revision == 1


def test_the_loop_refuses_the_filterpy_reference() -> None:
    """impl = filterpy allocates on every tick: offline only (``hbox estimate``), never in the loop."""
    refusal = r"^estimator\.settings\.impl: 'filterpy' is not allowed in the loop: .*hbox estimate"
    with pytest.raises(ParameterError, match=refusal):
        make_loop({"estimator.name": "kf_edge", "estimator.settings.impl": "filterpy"})
    loop = make_loop()
    before = loop.pset.hash
    estimator = loop.bundle.estimator
    for name in ("kf_ca", "kf_edge"):
        with pytest.raises(ParameterError, match=refusal):
            loop.deploy(
                loop.pset.with_values({"estimator.name": name, "estimator.settings.impl": "filterpy"}),
                revision=2,
            )
    loop.run(ticks=10)
    assert loop.pset.hash == before
    assert loop.bundle.revision == 1
    assert loop.bundle.estimator is estimator
    # the fast path, named or by default, is accepted
    loop.deploy(loop.pset.with_values({"estimator.settings.impl": "fast"}), revision=3)
    loop.run(ticks=1)
    assert loop.bundle.revision == 3
    assert isinstance(loop.bundle.estimator, FastKalmanCA)


def test_overrun_storm_is_a_fault_with_zero_torque() -> None:
    loop = make_loop(
        {"loop.overrun_storm": 3, "environment.stiffness": 2.0, "sim.operator.script": "slow-sweep"}
    )
    loop.start()
    loop.run(ticks=300)
    late = iter([0.0006, 0.0007, 0.0008] + [0.0] * 10)  # three misses in a row (> T/2)
    loop.clock.wait = lambda: next(late)  # type: ignore[method-assign]
    loop.run(ticks=3)
    assert loop.safety.state is SafetyState.FAULT
    assert loop.safety.fault is Fault.OVERRUN
    assert loop.misses == 3
    assert loop.ring.latest(1)[0, INDEX["tau_out"]] == 0.0


def test_one_stall_as_long_as_the_storm_is_a_fault() -> None:
    # the clock re-anchors after a stall, so a 20 ms stall is one late tick, not 20 misses
    loop = make_loop(
        {"loop.overrun_storm": 10, "environment.stiffness": 2.0, "sim.operator.script": "slow-sweep"}
    )
    loop.start()
    loop.run(ticks=300)
    late = iter([0.0009, 0.0, 0.0095, 0.0, 0.020] + [0.0] * 10)
    loop.clock.wait = lambda: next(late)  # type: ignore[method-assign]
    loop.run(ticks=4)
    assert loop.safety.state is SafetyState.RUNNING  # single misses shorter than 10 periods
    loop.run(ticks=1)
    assert loop.safety.state is SafetyState.FAULT
    assert loop.safety.fault is Fault.OVERRUN
    assert loop.ring.latest(1)[0, INDEX["tau_out"]] == 0.0


def test_an_estop_wins_over_a_reset_and_start_in_the_same_tick() -> None:
    loop = make_loop({"environment.stiffness": 2.0, "sim.operator.script": "slow-sweep"})
    loop.start()
    loop.run(ticks=200)
    loop.estop()
    loop.run(ticks=1)
    assert loop.safety.state is SafetyState.ESTOP
    # another host resets and starts while a third presses e-stop, all before one tick
    loop.control.reset()
    loop.control.start()
    loop.estop()
    loop.run(ticks=5)
    assert loop.safety.state is SafetyState.ESTOP
    assert np.all(loop.ring.latest(5)[:, INDEX["tau_out"]] == 0.0)


def _admittance_held(tmp_path: Path, angle: float) -> Loop:
    """Admittance rendering of a disk (I 0.001, b 0.05, k 2), the hand holding the knob at ``angle``."""
    return make_loop(
        {
            "controller.mode": "admittance",
            "environment.stiffness": 2.0,
            "environment.damping": 0.05,
            "environment.inertia": 0.001,
            "sim.operator.script": "csv",
            "sim.operator.rows": _hold_rows(angle),
        }
    )


def test_a_second_start_while_running_leaves_the_controller_alone(tmp_path: Path) -> None:
    loop = _admittance_held(tmp_path, 0.2)
    loop.start()
    loop.run(ticks=1500)
    before = loop.ring.latest(1)[0, INDEX["tau_out"]]
    loop.start()  # a double click, or a second host
    loop.run(ticks=1)
    after = loop.ring.latest(1)[0, INDEX["tau_out"]]
    assert loop.safety.state is SafetyState.RUNNING
    assert abs(after - before) < 0.02


def test_admittance_starts_bumpless_with_the_knob_away_from_rest(tmp_path: Path) -> None:
    loop = _admittance_held(tmp_path, 0.5)  # the hand holds the knob at 0.5 rad
    loop.run(ticks=1000)  # IDLE: the hand has brought the knob to 0.5 rad
    assert loop.ring.latest(1)[0, INDEX["position"]] > 0.4
    loop.start()
    loop.run(ticks=5)
    first = np.abs(loop.ring.latest(5)[:, INDEX["tau_out"]])
    # the reference starts at the knob, and the start is soft: no kp·0.5 rad jump
    assert first.max() < 0.3
    assert loop.safety.state is SafetyState.RUNNING


def test_the_transducer_filter_carries_over_a_deploy() -> None:
    loop = make_loop({"environment.stiffness": 2.0, "sim.operator.script": "slow-sweep"})
    loop.start()
    loop.run(ticks=500)
    P = loop.tfilter.P
    loop.deploy(loop.bundle.pset.with_values({"environment.stiffness": 3.0}), revision=2)
    loop.run(ticks=1)
    assert loop.bundle.revision == 2
    assert abs(loop.tfilter.P - P) <= 1e-3 * abs(P)  # converged, not a fresh filter's first sample
    rows = loop.ring.latest(3)
    assert abs(rows[-1, INDEX["tau_meas"]] - rows[-2, INDEX["tau_meas"]]) < 0.01


def test_a_running_loop_refuses_a_bigger_passivity_energy_deficit() -> None:
    """passivity.energy_bound lets the PC tolerate a deficit of E_b J: raising it while running
    relaxes a safeguard (review finding 9); lowering it is fine."""
    loop = make_loop({"passivity.enabled": True, "passivity.energy_bound": 0.01})
    loop.start()
    loop.run(ticks=10)
    running = loop.bundle
    with pytest.raises(ParameterError, match=r"passivity\.energy_bound: cannot be relaxed while the loop"):
        loop.deploy(running.pset.with_values({"passivity.energy_bound": 0.03}), revision=2)
    loop.run(ticks=1)
    assert loop.bundle is running  # untouched
    assert loop.deploy(running.pset.with_values({"passivity.energy_bound": 0.005}), revision=3)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"safety.watchdog": False}, "safety.watchdog"),
        ({"safety.heartbeat_timeout": 30.0}, "safety.heartbeat_timeout"),
        ({"loop.overrun_storm": 1000}, "loop.overrun_storm"),
        ({"safety.limit_cycle": False}, "safety.limit_cycle"),
        ({"safety.limit_cycle_reversals": 1000}, "safety.limit_cycle_reversals"),
        ({"safety.limit_cycle_level": 0.99}, "safety.limit_cycle_level"),
        ({"safety.limit_cycle_gap": 0.01}, "safety.limit_cycle_gap"),
    ],
)
def test_a_running_loop_refuses_a_set_that_weakens_its_safeguards(
    change: dict[str, object], field: str
) -> None:
    loop = make_loop({"safety.watchdog": True, "safety.heartbeat_timeout": 0.5})
    loop.start()
    loop.run(ticks=10)
    running = loop.bundle
    with pytest.raises(ParameterError, match=rf"{field}: cannot be relaxed while the loop is running"):
        loop.deploy(running.pset.with_values(change), revision=2)
    loop.run(ticks=1)
    assert loop.bundle is running  # untouched
    assert loop.deploy(
        running.pset.with_values({"safety.heartbeat_timeout": 0.2}), revision=3
    )  # tighter: fine
    loop.stop()
    loop.run(ticks=200)
    assert loop.safety.state is SafetyState.IDLE
    loop.deploy(running.pset.with_values(change), revision=4)  # stopped: the user's choice


def test_commands_reach_the_loop_through_its_mailbox() -> None:
    loop = make_loop()
    loop.run(ticks=5)
    assert loop.safety.state is SafetyState.IDLE
    loop.start()
    loop.run(ticks=5)
    assert loop.safety.state is SafetyState.RUNNING
    loop.estop()
    loop.run(ticks=1)
    assert loop.safety.state is SafetyState.ESTOP
    loop.reset()
    loop.run(ticks=1)
    assert loop.safety.state is SafetyState.IDLE


def test_watchdog_uses_heartbeats_from_the_mailbox() -> None:
    loop = make_loop({"safety.watchdog": True, "safety.heartbeat_timeout": 0.05, "safety.stop_ramp": 0.01})
    loop.start()
    for _ in range(20):
        loop.heartbeat()
        loop.run(ticks=10)
    assert loop.safety.state is SafetyState.RUNNING
    loop.run(ticks=100)
    assert loop.safety.state is SafetyState.IDLE


def test_realtime_clock_runs_the_same_loop() -> None:
    loop = make_loop(realtime=True)
    loop.start()
    loop.run(ticks=200)
    assert loop.ticks == 200
    assert any("gc" in line for line in loop.clock.report)
    assert any("scheduler" in line for line in loop.clock.report)
    stats = loop.stats()
    assert stats["ticks"] == 200
    assert stats["lateness_p50"] >= 0.0


def test_the_rate_is_configurable_and_used() -> None:
    loop = make_loop({"loop.rate": 2000.0, "sim.plant.substeps": 5})
    loop.run(ticks=100)
    t = loop.ring.latest(100)[:, INDEX["t"]]
    np.testing.assert_allclose(np.diff(t), 5e-4)
    assert loop.bundle.estimator.spec.period == 5e-4


def test_a_deploy_can_change_the_simulated_operator_but_not_the_plant() -> None:
    loop = make_loop({"sim.operator.script": "hold"})
    loop.start()
    loop.run(ticks=100)
    assert loop.device.truth().omega[2] == 0.0  # type: ignore[attr-defined]
    loop.deploy(loop.pset.with_values({"sim.operator.script": "fast-sweep"}), revision=2)
    loop.run(ticks=300)
    assert abs(loop.device.truth().omega[2]) > 0.1  # type: ignore[attr-defined]
    with pytest.raises(ParameterError, match="sim.plant: the simulated plant is fixed"):
        loop.deploy(loop.pset.with_values({"sim.plant.chain_compliance": True}), revision=3)
