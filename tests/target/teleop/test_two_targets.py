"""Two real targets coupled over loopback Zenoh: tracking, the delay line, passivity under 50 ms
(both architectures), a leader e-stop, rates that differ, peer loss (no samples, then liveliness).

The leader's simulated hand plays the ``demo`` script (turns, flicks, lets go in 5 s cycles);
the follower's knob is free (``release``). Loops at 1 kHz in their own processes, realtime clock.
"""

from __future__ import annotations

import numpy as np
import pytest
from hapticbox.common.messages import CommandKind
from hapticbox.common.telemetry import SafetyState

from .conftest import Pair, free_port, start_side, teleop_set


def generated(lead: dict[str, np.ndarray], foll: dict[str, np.ndarray]) -> float:
    """The energy the channel gave out beyond what it took in, J (> 0: it generated energy)."""
    return float(
        lead["channel_energy_out"][-1]
        + foll["channel_energy_out"][-1]
        - lead["channel_energy_in"][-1]
        - foll["channel_energy_in"][-1]
    )


@pytest.mark.parametrize(
    ("architecture", "gains", "tolerance"),
    [
        ("position-position", {}, 0.05),
        ("position-force", {"coupling_stiffness": 10.0, "coupling_damping": 0.05}, 0.05),
    ],
)
def test_the_follower_tracks_the_leader_in_free_motion(
    pair: Pair, architecture: str, gains: dict[str, float], tolerance: float
) -> None:
    pair.deploy(controller={"mode": f"teleop-{architecture}"}, teleop=gains)
    lead, foll = pair.run(3.0)
    coupled = foll["coupling_gain"] == 1.0  # both running, the peer present
    assert coupled.sum() > 1500, f"coupled for {coupled.sum()} of {len(coupled)} ticks"
    err = foll["position"][coupled] - foll["theta_ref"][coupled]  # the leader's θ, indexed
    rms = float(np.sqrt(np.mean(err**2)))
    assert np.ptp(lead["position"]) > 0.3
    assert np.ptp(foll["position"]) > 0.3
    assert rms < tolerance, f"{architecture}: tracking RMS {rms:.4f} rad"
    assert not np.any(foll["fault"] != 0)
    assert not np.any(lead["fault"] != 0)


def test_the_delay_line_delays_by_what_it_says_on_the_device_clock(pair: Pair) -> None:
    medians = {}
    for delay in (0.0, 0.05):
        pair.deploy(teleop={"delay": delay, "passivity": True})
        lead, _ = pair.run(1.5)
        medians[delay] = float(np.nanmedian(lead["round_trip"]))
    added = medians[0.05] - medians[0.0]
    # the base round trip (zenoh, the daemons' threads, a tick each side) varies with the load
    assert 0.045 < added < 0.060, f"round trip {medians}"


@pytest.mark.parametrize(
    ("architecture", "gains"),
    [
        ("position-position", {}),
        ("position-force", {"coupling_stiffness": 10.0, "coupling_damping": 0.05}),
    ],
)
def test_passivity_keeps_a_50_ms_coupling_stable_and_the_leader_within_its_reserve(
    pair: Pair, architecture: str, gains: dict[str, float]
) -> None:
    # 4 s of the demo script: the turns, the flick and 1.6 s of both knobs let go (where a 50 ms
    # position-position coupling once grew into a velocity fault: the passivity controller sat
    # on a 0.7 J reserve), ending before the script's re-grasp at 5 s
    reserve = 0.02
    pair.deploy(
        controller={"mode": f"teleop-{architecture}"},
        teleop={**gains, "delay": 0.05, "passivity": True, "energy_reserve": reserve},
    )
    lead, foll = pair.run(4.0, until_fault=True)
    for side, rows in ((pair.lead, lead), (pair.foll, foll)):
        # a fault latches (the run's rows are the running ones: the fault's own row is not there)
        assert side.state() < SafetyState.FAULT, (
            f"{architecture}: {side.id} faulted after {len(rows['t'])} ticks: "
            f"{[e.detail for e in side.events[-3:]]}"
        )
    assert min(len(lead["t"]), len(foll["t"])) >= 4000
    assert np.ptp(lead["position"]) > 0.3  # the hand did move the leader
    if architecture == "position-position":  # the delay makes the spring active: the controller acts
        assert np.nanmax(lead["pc_damping"]) > 0.0 or np.nanmax(foll["pc_damping"]) > 0.0
    # what the leader took out beyond what the follower's side put in stays within the reserve
    excess = float(lead["channel_energy_out"][-1] - foll["channel_energy_in"][-1])
    assert excess <= reserve + 1e-3, f"{architecture}: the leader took {excess:.4f} J beyond the follower's"


def test_a_leader_estop_stops_both(pair: Pair) -> None:
    pair.deploy()
    for s in (pair.foll, pair.lead):
        s.command(CommandKind.START)
    for s in (pair.foll, pair.lead):
        assert s.wait(lambda s=s: s.state() == SafetyState.RUNNING, 5.0)
    pair.lead.command(CommandKind.ESTOP)
    assert pair.foll.wait(lambda: pair.foll.state() == SafetyState.ESTOP, 5.0)
    pair.foll.event(f"teleop: peer {pair.lead.id} e-stopped: e-stopping {pair.foll.id}")
    pair.reset()


def test_a_peer_with_another_rate_is_refused(pair: Pair) -> None:
    slow = start_side(
        "tslow",
        teleop_set(
            pair.lead.id, "follower", "release", loop={"rate": 500.0}, sim={"plant": {"substeps": 20}}
        ),
        free_port(),
        pair.lead_port,
    )
    try:
        e = slow.event(
            f"teleop: peer {pair.lead.id} refused: its loop rate 1000 Hz differs from this side's 500 Hz"
        )
        assert e.kind == "teleop"
        rows = slow.since(0)
        assert np.all(rows["coupling_gain"] == 0.0)  # never coupled
    finally:
        slow.close()


def test_peer_loss_zeroes_the_coupling_within_n_periods_then_liveliness(pair: Pair) -> None:
    n, ramp = 20, 0.01
    pair.deploy(teleop={"peer_loss_periods": n, "loss_ramp": ramp})
    for s in (pair.foll, pair.lead):
        s.command(CommandKind.START)
    first = pair.foll.rows()
    assert pair.foll.wait(lambda: pair.foll.last_gain == 1.0, 5.0)
    # the leader stops publishing (a set without teleoperation), its token stays: samples stop
    pair.lead.deploy(teleop_set("", "leader", "demo", controller={"mode": "impedance"}, teleop={"peer": ""}))
    pair.foll.event(f"teleop: peer {pair.lead.id} lost: no sample for {n} periods")
    assert pair.foll.wait(lambda: pair.foll.last_gain == 0.0, 5.0)
    rows = pair.foll.since(first)
    last_fresh = int(np.flatnonzero(rows["peer_age"] == 0)[-1])
    zero = int(np.flatnonzero((rows["tau_cmd"] == 0.0) & (np.arange(len(rows["t"])) > last_fresh))[0])
    assert zero - last_fresh <= n + round(ramp * 1000) + 1
    assert np.all(rows["tau_cmd"][zero:] == 0.0)  # and it stays at zero
    assert rows["safety_state"][-1] == SafetyState.RUNNING  # the follower runs on, at zero torque
    # the leader's process goes: its liveliness token with it
    assert pair.lead.node is not None
    pair.lead.node.close(timeout=0.5)
    pair.foll.event(f"teleop: peer {pair.lead.id} lost: its liveliness token went away")
    pair.foll.command(CommandKind.STOP)
