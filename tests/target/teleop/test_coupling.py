"""The coupling modes on their own (a local port, no network): the laws, peer loss ramping to
zero within N periods plus the ramp, the passivity controller's energy bound, its reserve, and
position-force's force-channel passivity."""

from __future__ import annotations

import math

import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import INDEX, N_CHANNELS
from hapticbox.target.control import environment, registry
from hapticbox.target.estimation.base import Estimate
from hapticbox.target.teleop.coupling import Coupling
from hapticbox.target.teleop.slot import (
    ENERGY_IN,
    FORCE,
    N_FIELDS,
    POSITION,
    SAFETY_STATE,
    SEQ,
    VELOCITY,
    TeleopPort,
)
from hapticbox.target.teleop.slot import T as T_FIELD

T = 1e-3


def _coupling(mode: str, **teleop: object) -> tuple[Coupling, TeleopPort]:
    pset = ParameterSet.from_dict({"controller": {"mode": mode}, "teleop": {"peer": "other", **teleop}})
    c = registry.make(pset.controller, environment.from_params(pset.environment), T)
    assert isinstance(c, Coupling)
    port = TeleopPort()
    c.bind(port, pset.teleop)
    return c, port


def _peer(port: TeleopPort, seq: int, theta: float = 0.0, omega: float = 0.0, **more: float) -> None:
    values = [math.nan] * N_FIELDS
    values[SEQ], values[T_FIELD], values[POSITION], values[VELOCITY] = seq, seq * T, theta, omega
    values[SAFETY_STATE] = 1.0  # running
    values[FORCE] = more.get("force", 0.0)
    values[ENERGY_IN] = more.get("energy_in", 1e9)
    slot = port.peer
    slot.begin()
    for i, v in enumerate(values):
        slot.set(i, v)
    slot.end()


def _est(theta: float, omega: float = 0.0) -> Estimate:
    e = Estimate()
    e.position, e.velocity = theta, omega
    return e


def _tick(c: Coupling, est: Estimate, tau_meas: float = 0.0) -> float:
    """One tick as the loop runs it: update, the safety layer writing τ as it is (within the
    limit), publish (the observers account the work of the torque held since the last tick
    along the knob's displacement there)."""
    tau = c.update(est, tau_meas)
    row = [math.nan] * N_CHANNELS
    row[INDEX["tau_out"]] = tau
    c.publish(row, 0, 0.0, 1.0)
    return tau


def _engage(c: Coupling, port: TeleopPort, ticks: int = 50, energy_in: float = 1e9) -> int:
    """The peer at this knob's angle (0) until the coupling is fully on, indexed at Δ = 0; the next seq."""
    for k in range(1, ticks):
        _peer(port, k, energy_in=energy_in)
        c.update(_est(0.0), 0.0)
    assert c.gain == 1.0
    assert c.offset == 0.0
    return ticks


def test_engaging_indexes_the_knobs_where_they_are() -> None:
    c, port = _coupling("teleop-position-position", coupling_stiffness=3.0, loss_ramp=0.0)
    _peer(port, 1, theta=10.0)  # the peer's knob was left 10 rad away
    assert c.update(_est(0.0), 0.0) == 0.0  # no yank at engagement
    assert c.offset == 10.0
    _peer(port, 2, theta=10.1)
    assert c.update(_est(0.0), 0.0) == pytest.approx(3.0 * 0.1)  # then it follows the motion


def test_position_position_is_a_spring_damper_between_the_knobs() -> None:
    c, port = _coupling(
        "teleop-position-position", coupling_stiffness=3.0, coupling_damping=0.1, loss_ramp=0.0
    )
    _peer(port, _engage(c, port), theta=0.2, omega=1.0)
    tau = c.update(_est(0.5, 2.0), 0.0)
    assert tau == pytest.approx(-3.0 * (0.5 - 0.2) - 0.1 * (2.0 - 1.0))


def test_position_force_follower_tracks_and_leader_feels() -> None:
    f, fport = _coupling(
        "teleop-position-force", role="follower", coupling_stiffness=4.0, loss_ramp=0.0, reference_rate=1e6
    )
    _peer(fport, _engage(f, fport), theta=0.3)
    assert f.update(_est(0.1), -0.7) == pytest.approx(4.0 * 0.2 - 0.02 * 0.0)
    assert f.force == -0.7  # the follower sends its transducer torque
    lead, lport = _coupling("teleop-position-force", role="leader", force_gain=2.0, loss_ramp=0.0)
    _peer(lport, _engage(lead, lport), theta=0.3, force=-0.7)
    assert lead.update(_est(0.1), 0.0) == pytest.approx(2.0 * -0.7)


@pytest.mark.parametrize("n_loss", [5, 50])
def test_peer_loss_ramps_the_torque_to_zero_within_n_periods_and_the_ramp(n_loss: int) -> None:
    ramp = 0.01
    c, port = _coupling("teleop-position-position", peer_loss_periods=n_loss, loss_ramp=ramp)
    k0 = _engage(c, port)
    for k in range(k0, k0 + 200):  # the peer, 0.1 rad away, present for 0.2 s: full coupling
        _peer(port, k, theta=0.1)
        tau = c.update(_est(0.0), 0.0)
    assert c.gain == 1.0
    assert tau == pytest.approx(0.2)
    ticks = 0
    while tau != 0.0:  # the peer is silent from here
        tau = c.update(_est(0.0), 0.0)
        ticks += 1
        assert ticks < 10_000
    assert c.lost
    assert c.gain == 0.0
    assert n_loss <= ticks <= n_loss + round(ramp / T) + 1


def test_liveliness_lost_ramps_to_zero_at_once() -> None:
    c, port = _coupling("teleop-position-position", peer_loss_periods=1000, loss_ramp=0.005)
    k0 = _engage(c, port)
    k = k0
    for k in range(k0, k0 + 100):
        _peer(port, k, theta=0.1)
        c.update(_est(0.0), 0.0)
    port.set_link(False)  # the daemon saw the peer's token go
    n = 0
    while c.gain > 0.0:
        k += 1
        _peer(port, k, theta=0.1)  # samples still in flight do not hold it up
        c.update(_est(0.0), 0.0)
        n += 1
    assert n <= 6


def test_the_passivity_controller_never_takes_out_more_than_the_peer_put_in() -> None:
    # the peer claims it put in 1 mJ; the coupling pulls this knob along its motion (active)
    for passive in (False, True):
        c, port = _coupling(
            "teleop-position-position",
            passivity=passive,
            coupling_stiffness=5.0,
            loss_ramp=0.0,
            max_damping=50.0,
        )
        k0 = _engage(c, port)
        work = 0.0
        tau = 0.0
        for j, k in enumerate(range(k0, k0 + 499)):
            _peer(port, k, theta=1.0, energy_in=1e-3)
            work += tau * 0.5 * T  # the torque held over the last period, along its displacement
            tau = _tick(c, _est(0.5 * T * j, 0.5))  # τ ≈ 5 N·m·rad⁻¹ × 1 rad along ω = 0.5 rad/s
            assert tau >= 0.0  # the controller takes the torque to zero at most, never through it
        if passive:
            assert c.e_out <= 1e-3 + 1e-12
            assert c.beta > 0.0
        else:
            assert c.e_out == pytest.approx(work)
            assert work > 0.5


@pytest.mark.parametrize("reserve", [0.0, 0.02])
def test_energy_older_than_the_reserve_is_forgotten_not_spent(reserve: float) -> None:
    # the peer put in 1 J long ago (a damper's loss, a spring before a re-index) and nothing since;
    # the coupling then pulls this knob along its motion: it may spend the reserve, no more
    c, port = _coupling(
        "teleop-position-position",
        passivity=True,
        coupling_stiffness=5.0,
        loss_ramp=0.0,
        max_damping=50.0,
        energy_reserve=reserve,
    )
    k0 = _engage(c, port, energy_in=1.0)
    for j, k in enumerate(range(k0, k0 + 2000)):
        _peer(port, k, theta=1.0, energy_in=1.0)
        _tick(c, _est(0.5 * T * j, 0.5))
    assert c.e_out <= reserve + 1e-12
    assert c.e_out >= 0.9 * reserve  # and it did spend what it kept
    assert c.e_spent >= 1.0 - reserve - 1e-12


def test_a_peer_whose_energy_went_back_restarted_and_is_owed_nothing() -> None:
    c, port = _coupling(
        "teleop-position-position", passivity=True, coupling_stiffness=5.0, loss_ramp=0.0, max_damping=50.0
    )
    k0 = _engage(c, port, energy_in=1.0)
    for j, k in enumerate(range(k0, k0 + 10)):
        _peer(port, k, theta=1.0, energy_in=0.0)  # its coupling was deployed afresh: E_in from 0
        _tick(c, _est(0.5 * T * j, 0.5))
    assert c.e_out == 0.0


def test_position_force_passivity_is_on_the_force_channel_at_the_leader() -> None:
    # the follower's PD is its local position controller: no passivity controller starves it, and
    # its port is the environment's, F_F·ω_F (> 0: the wall gives energy back, E_in)
    f, fport = _coupling(
        "teleop-position-force",
        role="follower",
        passivity=True,
        coupling_stiffness=4.0,
        loss_ramp=0.0,
        reference_rate=1e6,
    )
    k0 = _engage(f, fport)
    for j, k in enumerate(range(k0, k0 + 100)):
        _peer(fport, k, theta=1.0, energy_in=0.0)  # a leader that put nothing in
        theta = 0.5 * T * j
        tau = _tick(f, _est(theta, 0.5), 0.3)  # the wall pushes +0.3 N·m along ω = 0.5 rad/s
        assert tau == pytest.approx(4.0 * (1.0 - theta) - 0.02 * 0.5)  # not damped
    assert f.beta == 0.0
    assert f.e_in == pytest.approx(99 * T * 0.3 * 0.5)  # over the 99 periods since the first tick
    assert f.e_out == 0.0
    # the leader feels K_f·F_F and takes out at most K_f·E_in,F
    lead, lport = _coupling(
        "teleop-position-force",
        role="leader",
        passivity=True,
        force_gain=2.0,
        loss_ramp=0.0,
        max_damping=50.0,
    )
    k0 = _engage(lead, lport)
    for j, k in enumerate(range(k0, k0 + 500)):
        _peer(lport, k, force=0.5, energy_in=1e-3)
        tau = _tick(lead, _est(1.0 * T * j, 1.0))  # pushed along its motion: active unless damped
        assert 0.0 <= tau <= 1.0
    assert lead.e_out <= 2.0 * 1e-3 + 1e-12
    assert lead.beta > 0.0


def test_the_followers_reference_ramps_after_a_jump_in_the_leaders_angle() -> None:
    # a gap in the leader's samples (loss, a stall) and then its angle 0.25 rad on: the follower's
    # PD sees a ramp at teleop.reference_rate, not a step (0.25 rad × 10 N·m/rad: the torque limit)
    f, fport = _coupling(
        "teleop-position-force", role="follower", coupling_stiffness=10.0, loss_ramp=0.0, reference_rate=5.0
    )
    k = _engage(f, fport)
    refs = []
    for j in range(80):
        _peer(fport, k + j, theta=0.25)
        f.update(_est(0.0), 0.0)
        refs.append(f.ref)
    steps = [b - a for a, b in zip([0.0, *refs], refs, strict=False)]
    assert max(steps) == pytest.approx(5.0 * T)  # ω_r·T a tick
    assert refs[-1] == 0.25  # and it gets there: 0.25 rad at 5 rad/s is 50 ticks
    assert refs[48] < 0.25
