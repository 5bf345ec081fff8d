"""The simulated operator's script restarts when the device is activated (START), on the device.

Device level (a SimDevice read tick by tick) and end to end (a Rig's target in its own
process, started seconds after boot, records the knob moving in its first second).
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
from hapticbox.common.messages import CommandKind, Status, TelemetryBatch
from hapticbox.common.params import ParameterSet
from hapticbox.target.device.operator import OperatorScript
from hapticbox.target.device.sim import SimDevice

from .conftest import sim_params

REPO = Path(__file__).resolve().parents[3]

PERIOD = 1e-3


def _counts(dev: SimDevice, ticks: int) -> list[int]:
    return [dev.read().count for _ in range(ticks)]


def test_the_script_starts_again_at_activation() -> None:
    """flick-release: hold 0.5 s, ease to −0.3 rad by 1 s, flick and let go. Idle for 3 s the
    knob has long come to rest; activated then, the hand grasps it where it lies and turns it
    again at once."""
    sim = sim_params(operator={"script": "flick-release"})
    idle = SimDevice(sim, PERIOD)
    _counts(idle, 3000)
    still = _counts(idle, 1000)  # never activated: the script's 4th second, the knob free and at rest
    assert len(set(still)) == 1

    dev = SimDevice(sim, PERIOD)
    _counts(dev, 3000)
    t_start = dev.truth().t
    knob = dev.truth().theta[2]
    dev.activate()  # a START: the safety layer activates, then enables (outputs stay 0 V here)
    assert dev.script_origin == t_start
    # the hand grasps the knob where it lies (the flick left it away from 0): no jump of θ_i
    assert knob != 0.0
    assert dev.script_offset == knob  # θ_knob(t₀) − θ_i(0), θ_i(0) = 0
    assert dev.model.script(t_start)[0] == knob
    moved = _counts(dev, 1000)
    assert len(set(moved)) > 100  # eased to −0.3 rad (≈ 680 counts) within the first second
    assert min(moved) < moved[0] - 500
    # and the hand's intent at script time τ = t − t₀ is the script's from zero
    script = OperatorScript("flick-release")
    assert dev.truth().theta_i == script(dev.truth().t - t_start)[0] + knob


def test_an_opened_device_holds_the_hand_until_the_first_start() -> None:
    """Opened for a loop (hbox-target): 3 s idle, the hand holds the script's first pose and
    the knob does not move; at START the script runs from its start, with no offset."""
    dev = SimDevice(sim_params(operator={"script": "flick-release"}), PERIOD)
    dev.open()
    assert len(set(_counts(dev, 3000))) == 1
    assert dev.truth().theta[2] == 0.0
    dev.activate()
    assert (dev.script_held, dev.script_origin, dev.script_offset) == (False, dev.truth().t, 0.0)
    moved = _counts(dev, 1000)
    assert min(moved) < moved[0] - 500  # eased to −0.3 rad within the first second


def test_activation_at_zero_and_no_activation_are_bit_identical() -> None:
    """t₀ = 0: the plain script, the same states bit for bit (the pinned plant digests)."""
    sim = sim_params(operator={"script": "demo"})
    a, b = SimDevice(sim, PERIOD), SimDevice(sim, PERIOD)
    b.activate()
    for _ in range(2000):
        a.read()
        b.read()
    assert a.truth() == b.truth()
    assert b.script_origin == 0.0
    assert type(b.model.script) is OperatorScript  # the plain script, not a restarted one


def test_reactivation_restarts_it_again_and_a_deploy_keeps_the_clock() -> None:
    sim = sim_params(operator={"script": "flick-release"})
    dev = SimDevice(sim, PERIOD)
    _counts(dev, 500)
    dev.activate()
    _counts(dev, 1500)
    dev.deactivate()  # a STOP, idle for a while
    _counts(dev, 1000)
    t1 = dev.truth().t
    dev.activate()
    assert dev.script_origin == t1
    # a set deployed while running: a new model, the same t₀
    running = ParameterSet.default().with_values({"sim.operator.script": "flick-release"})
    new = running.with_values({"sim.operator.script": "hold"})
    prepared = dev.prepare(new, running)
    assert prepared is not None
    dev.reconfigure(prepared)
    assert dev.script_origin == t1
    dev.read()
    assert dev.truth().theta_i == dev.script_offset  # hold: θ_i = 0 at any τ, where it was grasped


def test_a_target_started_seconds_after_boot_records_motion_in_its_first_second() -> None:
    """The README walkthrough's case: the thesis disk set (flick-release, which ends 1 s into the
    script) started 3 s of device time after boot; its first second of RUNNING moves the knob."""
    from hapticbox.host.rig import Rig

    pset = ParameterSet.load(REPO / "deploy" / "params" / "thesis-disk-impedance.toml").with_values(
        {"safety.watchdog": False, "loop.overrun_storm": 10000}  # the shared-machine setting
    )
    with Rig(pset, device_id="restart") as rig:
        c, dev = rig.client, rig.device_id
        late = threading.Event()
        last: list[Status] = []

        def on_status(s: Status) -> None:
            last[:] = [s]
            if s.t >= 3.0:
                late.set()

        c.subscribe_status(dev, on_status)
        assert late.wait(60), "the target's device time never reached 3 s"
        rows: list[TelemetryBatch] = []
        enough = threading.Event()
        lock = threading.Lock()

        def on_batch(b: TelemetryBatch) -> None:
            with lock:
                rows.append(b)
                running = sum(int(np.count_nonzero(x.channels["safety_state"] == 1)) for x in rows)
            if running >= 1000:
                enough.set()

        c.subscribe_telemetry(dev, on_batch)
        c.command(dev, CommandKind.START)
        assert enough.wait(60), f"no second of RUNNING telemetry; last status: {last}"
        with lock:
            state = np.concatenate([b.channels["safety_state"] for b in rows])
            count = np.concatenate([b.channels["count"] for b in rows])
            t = np.concatenate([b.channels["t"] for b in rows])
        run = np.flatnonzero(state == 1)
        assert t[run[0]] >= 3.0
        first_second = count[run[:1000]]
        assert np.ptp(first_second) > 100, f"the knob did not move: counts {np.unique(first_second)[:5]}"
