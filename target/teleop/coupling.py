"""The coupling modes: position-position and position-force, with the time-domain passivity controller.

Each side of a teleoperation runs one of these as its control mode; it reads the peer's
latest state from its :class:`~hapticbox.target.teleop.slot.TeleopPort` at each tick and
writes its own after the safety layer (:meth:`Coupling.publish`). Angles rad, velocities
rad/s, torques N·m (at the knob, positive towards +θ), energies J, T the period in s.

**Position-position** (a virtual coupling spring-damper between the two knobs; the same law
on both sides, each with the peer's delayed state θ_p, ω_p)::

    τ = −K_c·(θ − (θ_p − Δ)) − B_c·(ω − ω_p)

**Position-force**: the follower tracks the leader's position with a PD,
τ_F = K_c·(θ_L − θ_F) + B_c·(ω_L − ω_F); the leader feels the follower's interaction
torque, τ_L = K_f·F_F, with F_F the follower's filtered transducer torque (measured;
the wall's torque on the follower's knob reads negative when it pushes towards −θ) or
−τ_F (``teleop.force_source = "coupling"``: estimated, exact in a steady contact).

**Indexing.** Each time the coupling engages (g leaves 0: at START, and again after a peer
loss) it takes the knobs' offset then, Δ = θ_p − θ, and couples to θ_p − Δ from there on
(``theta_ref``): knobs left apart (a fault, a loss) are not yanked together at the torque
limit, as a clutch would not. Both sides take theirs, ±Δ up to the channel's delay.

**Peer loss.** The coupling torque is g·τ with g ramping at T/``teleop.loss_ramp`` per tick
towards 1 while the peer is present and running, and towards 0 when no new peer sample
came for ``teleop.peer_loss_periods`` periods, when its liveliness token went away, or when
it does not run (g jumps when the ramp is 0).

**Time-domain passivity** (Ryu, Kwon and Hannaford 2004; Artigas, Ryu, Preusche 2010: the
time-delay power network). Each side's energy observer takes the work done at its channel
port over each period, W(n) = τ_out(n−1)·(θ(n) − θ(n−1)) (τ_out the torque the safety layer
wrote, read from the tick's telemetry row in :meth:`Coupling.publish`, and held until this
tick: exact for a zero-order hold, and taken before this tick's controller; τ·ω̂·T with the
estimator's lagging ω̂ was not: it read +0.3 J "generated" by a 0 ms coupling), and splits
it by direction::

    E_out(n) = E_out(n−1) + max(W(n), 0)     (energy the channel gave this side)
    E_in(n)  = E_in(n−1)  + max(−W(n), 0)    (energy this side put into the channel)

and publishes E_in with its state. The channel, delays included, is passive when each
side never takes out more than the other put in: E_out,this(n) ≤ E_in,peer(n − d), with
E_in,peer as received (late, so smaller: conservative). With ``teleop.passivity`` on, a
side about to break that adds damping for this tick (the passivity controller),

    β = min((E_s(n−1) + T·P(n) − E_in,peer) / (T·ω²), β_max, τ/ω),    τ ← τ − β·ω

(P(n) = τ·ω, the coming period's work predicted with the estimated ω)
with E_s ≥ E_out this side's spent account (below). β ≤ τ/ω (P > 0, so τ/ω > 0) takes the
coupling's torque at most to zero, never through it: the controller only removes torque, so
it cannot itself ring as a discrete damper of β·T/J ≥ 2 would (β_max, ``teleop.max_damping``,
is a further bound: 100 N·m·s/rad by default; one below what the excess needs leaks energy).

**The energy reserve** (``teleop.energy_reserve``, E_r J). E_in,peer − E_out is what the
channel took in and has not given back: the coupling damper's loss, a spring's storage
before a re-index, a peer's energies from before this side's START. Left alone it grows
for the whole run and lets the channel be *active* later by as much: a 50 ms position-position
coupling went into a growing oscillation (the knobs let go) while 0.7 J of reserve kept the
controller idle, until the velocity limit faulted it. So the controller spends from
E_s = max(E_s + T·max(P, 0), E_in,peer − E_r): energy older than the reserve is forgotten,
never spent (and a peer whose E_in went back, its coupling restarted by a deploy, is
owed nothing: E_s = E_in,peer). The channel's net output stays ≤ E_r per side beyond what it took in (a
knob of J ≈ 8.3·10⁻⁴ kg·m²: 0.02 J is about 7 rad/s), and a reserve of 0 is strictly
passive at every tick. E_out and E_in stay the physical observers (telemetry).

**Position-force: the force channel** (Ryu, Artigas, Preusche 2010). The follower's PD is
its local position controller (its motor's energy comes from its own supply, as any
position-controlled robot's): the channel is the force path, with its port on the follower
at the environment, P_F = −F_F·ω_F (the power the channel gives the environment; < 0: the
environment gives energy back, E_in,F), and on the leader P_L = τ_L·ω_L with
τ_L = K_f·F_F(n − d). Only the leader runs the passivity
controller, on E_out,L ≤ K_f·E_in,F (passive in the K_f-scaled power): in free motion
F_F ≈ 0 and nothing is damped, so the follower is never starved (a controller on the
follower's PD, with no E_in from a leader that only feels a force, limit-cycled it in every
cell); in contact the leader is damped when it would get back more than the wall returned.
The follower's port is not bounded: its PD pushes the wall with its own motor's energy (and a
coasting knob's), so the wall can take more than the operator put in at the leader. A second
controller there (damping the PD when K_f·E_out,F > E_in,L, commit b1659b4) was tried and taken
out: damping that never reverses the PD's torque cannot stop a knob already moving into the
wall: in one run of the study with it (`python -m hapticbox.target.teleop.study --repeats 2`
at b1659b4, load 22-27, not kept) it still gave the wall up to 0.9 J beyond the leader's
input, and 3 of 8 passivity-on cells faulted.

The observers run either way: with passivity off, E_out − E_in summed over both sides is
the energy the channel generated (telemetry ``channel_energy_in``/``_out``). Nothing here
allocates per tick.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, MutableSequence
from typing import ClassVar

from hapticbox.common.params import ControllerParams, TeleopParams
from hapticbox.common.settings import SettingValue
from hapticbox.common.telemetry import INDEX
from hapticbox.target.control import laws
from hapticbox.target.control.environment import Environment
from hapticbox.target.control.modes import Controller
from hapticbox.target.estimation.base import Estimate
from hapticbox.target.teleop.slot import (
    ECHO_T,
    ENERGY_IN,
    ENERGY_OUT,
    FORCE,
    N_FIELDS,
    PEER_AGE,
    POSITION,
    SAFETY_STATE,
    SEQ,
    VELOCITY,
    TeleopPort,
)
from hapticbox.target.teleop.slot import T as T_FIELD

_RUNNING = 1.0  # SafetyState.RUNNING, as the slot carries it
_I_PEER_POSITION = INDEX["peer_position"]
_I_PEER_FORCE = INDEX["peer_force"]
_I_PEER_AGE = INDEX["peer_age"]
_I_GAIN = INDEX["coupling_gain"]
_I_E_IN = INDEX["channel_energy_in"]
_I_E_OUT = INDEX["channel_energy_out"]
_I_RTT = INDEX["round_trip"]
_I_PC_DAMPING = INDEX["pc_damping"]
_I_TAU_OUT = INDEX["tau_out"]
#: the telemetry channels only a coupling writes (NaN in every other mode)
CHANNELS: range = range(_I_PEER_POSITION, _I_RTT + 1)


class Coupling(Controller):
    """What both coupling modes share: the peer's state, peer loss, the energy observers and
    the passivity controller. A subclass gives :meth:`coupling`, the torque before both."""

    settings = ()
    gains = ()
    batch = False
    uses_acceleration = False
    #: the value of ``teleop.architecture`` this mode is (for messages)
    architecture: ClassVar[str] = ""

    @classmethod
    def from_params(
        cls, p: ControllerParams, settings: Mapping[str, SettingValue], env: Environment, period: float
    ) -> Controller:
        return cls(env, period)

    def __init__(self, env: Environment, period: float) -> None:
        super().__init__(env, period)
        self.port: TeleopPort | None = None
        self.peer: MutableSequence[float] = [math.nan] * N_FIELDS  # the peer's latest state
        self.kc = 0.0
        self.bc = 0.0
        self.kf = 1.0
        self.follower = False
        self.coupling_force = False  # the follower's force: −τ (estimated) instead of τ_meas
        self.passive = False
        self.beta_max = 0.0
        self.reserve = 0.0  # E_r, J
        self.ref_step = math.inf  # a position-force follower's reference moves ≤ this a tick, rad
        self.ref = math.nan  # that reference, rad (NaN: not yet, or re-indexed)
        self.budget_gain = 1.0  # E_out ≤ budget_gain·E_in,peer (K_f for a position-force leader)
        self.force_port = False  # the port's power is F·ω (a position-force follower), not τ·ω
        self.pc = False  # this side runs the passivity controller
        self.n_loss = 1
        self.ramp_step = 1.0
        self._peer_seq = -1.0
        self.age = 0  # ticks since the latest new peer sample
        self.ever = False
        self.lost = True
        self.gain = 0.0
        self.offset = 0.0  # Δ = θ_p − θ when the coupling engaged, rad
        self.e_in = 0.0
        self.e_out = 0.0
        self.e_spent = 0.0  # E_s ≥ E_out: what the passivity controller counts as taken out, J
        self._budget = 0.0  # the last budget_gain·E_in,peer seen, J
        self._held = 0.0  # the torque held since the last tick, N·m
        self._theta_prev = math.nan  # θ at the last tick, rad
        self.beta = 0.0
        self.force = math.nan
        self.rtt = math.nan
        self._fresh = False
        self.seq = 0
        self._theta = math.nan
        self._omega = math.nan

    def bind(self, port: TeleopPort, tp: TeleopParams) -> None:
        """Attach the loop's port and take the set's ``[teleop]`` (off the tick, at compile)."""
        self.port = port
        self.kc = tp.coupling_stiffness
        self.bc = tp.coupling_damping
        self.kf = tp.force_gain
        self.follower = tp.role == "follower"
        self.coupling_force = tp.force_source == "coupling"
        self.passive = tp.passivity
        self.beta_max = tp.max_damping
        self.reserve = tp.energy_reserve
        self.ref_step = tp.reference_rate * self.period
        self.force_port = self.follower and self.architecture == "position-force"
        self.budget_gain = tp.force_gain if (self.architecture == "position-force") else 1.0
        self.pc = self.passive and not self.force_port
        self.n_loss = tp.peer_loss_periods
        self.ramp_step = self.period / tp.loss_ramp if tp.loss_ramp > 0.0 else 1.0

    def coupling(self, theta: float, omega: float, tau_meas: float) -> float:
        """The coupling torque before the ramp and the passivity controller, N·m."""
        raise NotImplementedError

    def update(self, est: Estimate, tau_meas: float) -> float:
        port = self.port
        if port is None:
            self.tau_ref = 0.0
            return 0.0
        peer = self.peer
        port.peer.read_into(peer)
        seq = peer[SEQ]
        if seq >= 0.0 and seq != self._peer_seq:
            self._peer_seq = seq
            self.age = 0
            self.ever = True
            self._fresh = True
        else:
            self.age += 1
            self._fresh = False
        lost = (not self.ever) or self.age >= self.n_loss or not port.link_up
        self.lost = lost
        target = 1.0 if (not lost and peer[SAFETY_STATE] == _RUNNING) else 0.0
        g = self.gain
        theta = est.position
        if g == 0.0 and target == 1.0:  # engaging: index the knobs where they are
            self.offset = laws.nan_to_zero(peer[POSITION] - theta)
            self.ref = math.nan
        if g < target:
            g = min(target, g + self.ramp_step)
        elif g > target:
            g = max(target, g - self.ramp_step)
        self.gain = g
        omega = laws.nan_to_zero(est.velocity)
        # the observers: the work of the torque held over the last period along the knob's
        # displacement over it, W = τ(n−1)·(θ(n) − θ(n−1)) (exact for a zero-order hold)
        work = self._held * (theta - self._theta_prev)
        if work > 0.0:
            self.e_out += work
            self.e_spent += work
        elif work < 0.0:
            self.e_in -= work
        self._theta_prev = theta
        self._theta = theta
        self._omega = omega
        tau = 0.0
        if g > 0.0:
            tau = laws.nan_to_zero(g * self.coupling(theta, omega, tau_meas))
        T = self.period
        power = tau * omega
        beta = 0.0
        budget = self.budget_gain * laws.nan_to_zero(peer[ENERGY_IN])
        if budget < self._budget:  # the peer's observers restarted (a deploy): it owes nothing
            self.e_spent = budget
        self._budget = budget
        if self.e_spent < budget - self.reserve:  # the reserve is full: what is older is forgotten
            self.e_spent = budget - self.reserve
        if self.pc and power > 0.0:
            excess = self.e_spent + T * power - budget
            if excess > 0.0:
                beta = min(excess / (T * omega * omega), self.beta_max, tau / omega)
                tau -= beta * omega
        self.beta = beta
        self.force = -tau if (self.follower and self.coupling_force) else tau_meas
        self.tau_ref = tau
        self.theta_ref = peer[POSITION] - self.offset
        return tau

    def publish(self, f: MutableSequence[float], s: int, t: float, state: float) -> None:
        """After the safety layer: this side's state into the port's own slot (the daemon
        publishes it) and the coupling's telemetry into the ring's row at ``s``."""
        port = self.port
        # the torque held until the next tick (the observers take its work there): the one the
        # safety layer wrote, or a position-force follower's −F_F while coupled
        self._held = -self.force * (self.gain > 0.0) if self.force_port else f[s + _I_TAU_OUT]
        if self._fresh:
            self.rtt = t - self.peer[ECHO_T]
        self.seq += 1
        if port is not None:
            own = port.own
            own.begin()
            own.set(SEQ, self.seq)
            own.set(T_FIELD, t)
            own.set(POSITION, self._theta)
            own.set(VELOCITY, self._omega)
            own.set(FORCE, self.force)
            own.set(ENERGY_IN, self.e_in)
            own.set(ENERGY_OUT, self.e_out)
            own.set(SAFETY_STATE, state)
            own.set(ECHO_T, self.peer[T_FIELD])
            own.set(PEER_AGE, self.age)
            own.end()
        peer = self.peer
        f[s + _I_PEER_POSITION] = peer[POSITION]
        f[s + _I_PEER_FORCE] = peer[FORCE]
        f[s + _I_PEER_AGE] = self.age
        f[s + _I_GAIN] = self.gain
        f[s + _I_E_IN] = self.e_in
        f[s + _I_E_OUT] = self.e_out
        f[s + _I_RTT] = self.rtt
        if self.passive and f[s + _I_PC_DAMPING] != f[s + _I_PC_DAMPING]:  # the device port's PC is off
            f[s + _I_PC_DAMPING] = self.beta

    def internals(self) -> dict[str, float]:
        return {
            "tau_ref": self.tau_ref,
            "theta_ref": self.theta_ref,
            "gain": self.gain,
            "energy_in": self.e_in,
            "energy_out": self.e_out,
        }


class PositionPosition(Coupling):
    """A virtual spring-damper between the knobs: τ = −K_c·(θ − θ_p) − B_c·(ω − ω_p)."""

    name = "teleop-position-position"
    description = "teleoperation, position-position: τ = −K_c·(θ − θ_peer) − B_c·(ω − ω_peer)"
    code = 4
    architecture = "position-position"

    def coupling(self, theta: float, omega: float, tau_meas: float) -> float:
        peer = self.peer
        ref = peer[POSITION] - self.offset
        return -self.kc * (theta - ref) - self.bc * (omega - laws.nan_to_zero(peer[VELOCITY]))


class PositionForce(Coupling):
    """Follower: τ_F = K_c·(r − θ_F) + B_c·(ω_L − ω_F), r the reference θ_L − Δ slewed at most
    ω_r = ``teleop.reference_rate`` rad/s; leader: τ_L = K_f·F_F."""

    name = "teleop-position-force"
    description = (
        "teleoperation, position-force: the follower tracks θ_leader (PD), the leader feels F_follower"
    )
    code = 5
    architecture = "position-force"

    def coupling(self, theta: float, omega: float, tau_meas: float) -> float:
        peer = self.peer
        if self.follower:
            # the reference θ_L − Δ at most ω_r·T a tick (teleop.reference_rate): after a gap in
            # the leader's samples (loss, a stall) it ramps to the new angle instead of stepping
            # (a 0.25 rad step through K_c = 10 N·m/rad is the torque limit, then the velocity limit)
            target = peer[POSITION] - self.offset
            ref = self.ref
            if ref != ref:  # NaN: engaging
                ref = target
            elif target > ref + self.ref_step:
                ref += self.ref_step
            elif target < ref - self.ref_step:
                ref -= self.ref_step
            else:
                ref = target
            self.ref = ref
            return self.kc * (ref - theta) + self.bc * (laws.nan_to_zero(peer[VELOCITY]) - omega)
        return self.kf * peer[FORCE]
