"""The Haptic Box as physics: a pure, seeded step ``(state, command, model, dt) -> state``.

Everything is at the knob: angles in rad, velocities in rad/s, torques in
N·m, inertias in kg·m². The rotor's angle is its motor angle divided by the
gear ratio N = 128/18, its inertia J_m·N².

**Mechanics.** Three bodies in a chain: the rotor (reflected inertia),
sprocket + shaft, and the knob (plus the hand's inertia while it grasps).
The chain (rotor–sprocket) and the transducer (sprocket–knob) are rigid by
default; either can be made a spring-damper, which splits the bodies into a
two- or three-mass plant. Rigidly joined bodies move as one group g::

    J_g·θ̈_g = τ_motor + τ_hand + τ_links − b_g·θ̇_g − τ_c,g        (rotor on group 0)

Coulomb friction τ_c (motor + chain and bearings) acts as an impulse that
cannot reverse the velocity, so a body whose driving torque is below the
breakaway level sticks exactly (Karnopp-style stiction).

**Integrator.** Velocity Verlet (kick–drift–kick) at ``substeps`` per tick,
at least 10 kHz and at least 63 sub-steps per period of the stiffest spring
mode (h·ω ≤ 0.1, so a compliant plant costs more), with the command held
(zero-order hold) across the tick. It is symplectic (energy of an undamped
spring-mass stays bounded) and exact for a constant torque.

**Amplifier.** Reference u [V] → DAC (bits over ±u_max, clipped) → current
command i* = K_av·u (K_av < 0) → limited by the peak current, by an I²t
fold-back to the continuous current, and by the bus voltage at speed,
``|R·i + K_a·ω_m| ≤ V_bus`` → first-order lag τ_i: di/dt = (i* − i)/τ_i.
Disabled, faulted or e-stopped, i* = 0. Motor torque at the knob τ_m = K_a·N·i.

**Sensors.** Position encoder on the motor (4X, ``encoder_counts`` per motor
rev): count = ⌊θ_rotor·c/2π + φ⌋ with c counts per knob rev; the latest
edge is time-stamped on the counter clock, with the crossing solved on the
sub-step's quadratic θ(τ) = θ₀ + ω₀τ + aτ² (exact for constant acceleration)
and floored to a clock tick. A monitor encoder (validation only) the same
way with its own resolution. The transducer reads the torque the knob puts
into the shaft (positive when the operator twists towards +θ), /K_t, plus
white noise, through the ADC.

**Wiring faults** (for commissioning tests, ``hbox check``): ``amplifier_sign`` = −1
multiplies K_av (a swapped motor lead: the knob turns against the command) and
``encoder_sign`` = −1 makes the count ⌊−θ_rotor·c/2π + φ⌋ (a swapped encoder channel); at
their defaults (+1) both multiply by one, exactly.

**Wall** (``[sim.wall]``, the follower's environment in teleoperation): a one-sided
spring-damper on the knob, in front of the transducer; with penetration p = θ_knob − θ_w
(side above) or θ_w − θ_knob (below), τ_w = −s·(K_w·p + B_w·θ̇_knob)·[p > 0] with s = +1
above and −1 below, clipped so that it only ever pushes out (never pulls). Off (the
default), nothing of it is computed: the plant is the same, bit for bit.

**Faults.** encoder-glitch (counts added at once), stuck-encoder (no counts
while active: counts are lost), amp-fault (fault line up, no current),
transducer-disconnect (reads only noise), estop (line up, amplifier
inhibited by the interlock).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from hapticbox.common.params import FaultParams, SimParams
from hapticbox.target.device import noise
from hapticbox.target.device.operator import OperatorScript

TWO_PI = 2.0 * math.pi

# fault bits
ENCODER_GLITCH = 1
STUCK_ENCODER = 2
AMP_FAULT = 4
TRANSDUCER_DISCONNECT = 8
ESTOP = 16
FAULT_BITS = {
    "encoder-glitch": ENCODER_GLITCH,
    "stuck-encoder": STUCK_ENCODER,
    "amp-fault": AMP_FAULT,
    "transducer-disconnect": TRANSDUCER_DISCONNECT,
    "estop": ESTOP,
}

_NOISE_TRANSDUCER = 1  # noise stream ids


@dataclass(frozen=True, slots=True)
class SimCommand:
    """What the amplifier sees for one tick: reference (V) and enable line."""

    reference: float = 0.0
    enable: bool = False


@dataclass(frozen=True, slots=True)
class SimState:
    """The whole simulated device at one tick. Immutable; ``step`` makes the next.

    ``theta``/``omega`` are (rotor, sprocket, knob) at the knob, rad and rad/s.
    ``alpha`` is the knob's acceleration over the last sub-step, rad/s².
    Sensor fields are what a read returns; ``tau_*`` and ``theta_i`` are truth.
    """

    k: int = 0
    t: float = 0.0
    theta: tuple[float, float, float] = (0.0, 0.0, 0.0)
    omega: tuple[float, float, float] = (0.0, 0.0, 0.0)
    alpha: float = 0.0
    current: float = 0.0
    i2t: float = 0.0
    grasped: bool = False
    offset: int = 0
    count: int = 0
    edge_ticks: int = -1
    edge_count: int = 0
    monitor_count: int = 0
    transducer_v: float = 0.0
    amp_fault: bool = False
    estop: bool = False
    faults: int = 0
    tau_motor: float = 0.0
    tau_hand: float = 0.0
    tau_transducer: float = 0.0
    theta_i: float = 0.0


class PlantModel:
    """The plant compiled from :class:`~hapticbox.common.params.SimParams`. Immutable by use."""

    def __init__(self, sim: SimParams) -> None:
        p = sim.plant
        op = sim.operator
        N = p.gear_ratio
        self.params = sim
        self.seed = sim.seed
        self.substeps = p.substeps
        self.script = OperatorScript(op.script, op.scale, op.rows)
        self.hand_inertia = op.hand_inertia
        self.grasp_k = op.grasp_stiffness
        self.grasp_b = op.grasp_damping
        # bodies: 0 rotor, 1 sprocket+shaft, 2 knob
        J = (p.rotor_inertia * N * N, p.sprocket_inertia, p.knob_inertia)
        fc = (p.motor_friction, p.chain_friction, 0.0)
        visc = (0.0, p.viscous_friction, 0.0)
        g_s = 1 if p.chain_compliance else 0
        g_k = g_s + 1 if p.transducer_compliance else g_s
        self.group = (0, g_s, g_k)
        self.n_groups = g_k + 1
        self.g_knob = g_k
        G = self.n_groups
        self.J = [sum(J[b] for b in range(3) if self.group[b] == g) for g in range(G)]
        self.J_grasped = [j + (self.hand_inertia if g == g_k else 0.0) for g, j in enumerate(self.J)]
        self.fc = [sum(fc[b] for b in range(3) if self.group[b] == g) for g in range(G)]
        self.fs = [f * p.stiction_ratio for f in self.fc]
        self.visc = [sum(visc[b] for b in range(3) if self.group[b] == g) for g in range(G)]
        # compliant links between consecutive groups: (p, q, k, c)
        links = []
        if p.chain_compliance:
            links.append((0, g_s, p.chain_stiffness, p.chain_damping))
        if p.transducer_compliance:
            links.append((g_s, g_k, p.transducer_stiffness, p.transducer_damping))
        self.links = tuple(links)
        # the stiffest spring mode, ω = sqrt(k·(1/J_p + 1/J_q)) with the lighter (hand-free) knob
        self.omega_max = max(
            (math.sqrt(kk * (1.0 / self.J[a] + 1.0 / self.J[b])) for a, b, kk, _ in links),
            default=0.0,
        )
        self.transducer_link = p.transducer_compliance
        self.knob_front_inertia = p.knob_inertia
        # amplifier and motor
        self.torque_per_amp = p.torque_constant * N  # N·m at the knob per A
        self.back_emf = p.torque_constant * N  # V per knob rad/s
        self.R = p.motor_resistance
        self.V_bus = p.supply_voltage
        #: the gain the amplifier really has, A/V: K_av·s_amp (s_amp = ``amplifier_sign``, −1 for a
        #: swapped motor lead); the device still describes itself with K_av (``torque_per_volt``)
        self.amp_gain = p.amp_gain * p.amplifier_sign
        self.nominal_amp_gain = p.amp_gain
        self.ref_limit = p.reference_limit
        self.dac_lsb = 2.0 * p.reference_limit / (1 << p.dac_bits)
        self.dac_code_max = (1 << (p.dac_bits - 1)) - 1
        self.i_peak = p.peak_current
        self.i_cont = p.continuous_current
        self.i2t_budget = (p.peak_current**2 - p.continuous_current**2) * p.peak_time
        self.lag = p.current_lag
        # sensors
        self.counts_per_rev = p.encoder_counts * N
        self.monitor_counts_per_rev = p.monitor_counts * N
        # counts per knob rad, signed: s_enc = ``encoder_sign`` (−1: the encoder counts down
        # where the knob turns to +θ, a swapped channel); counts_per_rev stays what the device says
        self.enc_scale = self.counts_per_rev / TWO_PI * p.encoder_sign
        self.mon_scale = self.monitor_counts_per_rev / TWO_PI
        self.phase = p.encoder_phase
        self.timebase = p.timebase
        self.K_t = p.transducer_gain
        self.transducer_noise = p.transducer_noise
        self.adc_lsb = 2.0 * p.adc_range / (1 << p.adc_bits)
        self.adc_code_max = (1 << (p.adc_bits - 1)) - 1
        self.faults: tuple[FaultParams, ...] = sim.faults
        w = sim.wall
        #: the wall (θ_w rad, s = ±1, K_w N·m/rad, B_w N·m·s/rad), or None when off
        self.wall: tuple[float, float, float, float] | None = (
            (w.angle, 1.0 if w.side == "above" else -1.0, w.stiffness, w.damping) if w.enabled else None
        )

    def torque_per_volt(self) -> float:
        """Steady-state knob torque per reference volt the device describes, N·m/V (negative on
        the Haptic Box): from K_av, whatever ``amplifier_sign`` has done to the real gain."""
        return self.torque_per_amp * self.nominal_amp_gain

    def initial_state(self) -> SimState:
        """At rest at θ = 0, the counters at zero, the hand as the script starts."""
        _, _, grasped = self.script(0.0)
        c = math.floor(self.phase)
        return SimState(grasped=grasped, count=c, edge_count=c, monitor_count=c)

    def scheduled(self, t0: float, t1: float) -> tuple[int, int, float]:
        """Faults active during [t0, t1): bitmask, glitch counts added, time of the glitch."""
        bits = 0
        glitch = 0
        t_glitch = -1.0
        for f in self.faults:
            if f.kind == "encoder-glitch":
                if t0 < f.at <= t1 or (t0 == 0.0 and f.at == 0.0):
                    glitch += f.counts
                    t_glitch = f.at
            elif f.at <= t0 and (f.duration == 0.0 or t0 < f.at + f.duration):
                bits |= FAULT_BITS[f.kind]
        return bits, glitch, t_glitch


def _crossing(x0: float, v0: float, x1: float, h: float, xb: float) -> float:
    """Latest τ in [0, h] where θ₀ + ω₀τ + aτ² = xb, a chosen so θ(h) = x1."""
    a = (x1 - x0 - v0 * h) / (h * h)
    c = x0 - xb
    if abs(a) * h < 1e-12 * (abs(v0) + 1e-300):
        return min(max(-c / v0, 0.0), h) if v0 != 0.0 else h
    disc = v0 * v0 - 4.0 * a * c
    if disc >= 0.0:
        sq = math.sqrt(disc)
        q = -0.5 * (v0 + math.copysign(sq, v0))
        roots = (q / a, c / q if q != 0.0 else math.inf)
        best = -1.0
        tol = h * 1e-9
        for r in roots:
            if -tol <= r <= h + tol and r > best:
                best = r
        if best >= 0.0:
            return min(max(best, 0.0), h)
    dx = x1 - x0
    return h * (xb - x0) / dx if dx != 0.0 else h


def substeps_for(model: PlantModel, dt: float) -> int:
    """Sub-steps per tick: ``substeps``, at least 10 kHz, and h·ω ≤ 0.1 for every spring mode."""
    return max(
        model.substeps,
        math.ceil(dt * 10000.0 - 1e-9),
        math.ceil(dt * model.omega_max / 0.1 - 1e-9),
    )


def tick_end(state: SimState, dt: float) -> tuple[int, float]:
    """The next tick's index k + 1 and time t₁ = (k + 1)·dt, s (t₀ + dt where a rate change
    left t off that grid)."""
    k1 = state.k + 1
    t0 = state.t
    return k1, (k1 * dt if abs(k1 * dt - (t0 + dt)) < 1e-9 else t0 + dt)


def dac_current(model: PlantModel, command: SimCommand, inhibited: bool) -> float:
    """The amplifier's current command i* = K_av·u_q, A, held for the tick.

    u_q is the reference clipped to ±u_max and quantised by the DAC (LSB = 2·u_max/2^bits,
    codes −2^(bits−1) … 2^(bits−1) − 1); i* = 0 when the enable line is low or the amplifier
    is ``inhibited`` (its fault line, or the e-stop interlock).
    """
    m = model
    code = round(min(max(command.reference, -m.ref_limit), m.ref_limit) / m.dac_lsb)
    code = min(max(code, -m.dac_code_max - 1), m.dac_code_max)
    return m.amp_gain * code * m.dac_lsb if (command.enable and not inhibited) else 0.0


def current_step(
    model: PlantModel, i_ref: float, i: float, i2t: float, omega_rotor: float, decay: float
) -> float:
    """The motor current at the end of one sub-step, A: i* limited, then the current-loop lag.

    Limits on i*: the I²t fold-back (the continuous current once the budget
    (i_peak² − i_cont²)·t_peak is spent, else the peak current) and the bus voltage
    at speed, ``|R·i + K_a·ω_m| ≤ V_bus``. Lag: i(t + h) = i_cmd + (i − i_cmd)·e^(−h/τ_i)
    (``decay`` = e^(−h/τ_i), 0 without a lag).
    """
    m = model
    i_lim = m.i_cont if i2t >= m.i2t_budget else m.i_peak
    emf = m.back_emf * omega_rotor
    i_cmd = min(max(i_ref, -i_lim, (-m.V_bus - emf) / m.R), i_lim, (m.V_bus - emf) / m.R)
    return i_cmd + (i - i_cmd) * decay


def wall_torque(model: PlantModel, theta: float, omega: float) -> float:
    """The wall's torque on the knob at angle θ and velocity ω, N·m (0 out of contact or off)."""
    w = model.wall
    if w is None:
        return 0.0
    angle, side, k, b = w
    p = side * (theta - angle)
    if p <= 0.0:
        return 0.0
    push = k * p + b * side * omega  # along the penetration, ≥ 0 pushes out
    return -side * push if push > 0.0 else 0.0


def forces(
    model: PlantModel, x: list[float], v: list[float], t: float, i: float, grasped: bool
) -> tuple[list[float], float]:
    """Torques on the groups, N·m, and the hand's torque τ_hand, at angles x, velocities v, time t.

    F_g = −b_g·θ̇_g, plus τ_m = K_a·N·i on the rotor's group, plus (grasped)
    τ_hand = K_g·(θ_i − θ_knob) + B_g·(ω_i − ω_knob) on the knob's, plus each compliant
    link's k·(θ_p − θ_q) + c·(θ̇_p − θ̇_q), taken from p and given to q. Coulomb
    friction is not here: :func:`kick` applies it.
    """
    m = model
    gk = m.g_knob
    F = [-m.visc[g] * v[g] for g in range(m.n_groups)]
    F[0] += m.torque_per_amp * i
    tau_h = 0.0
    if grasped:
        th_i, om_i, _ = m.script(t)
        tau_h = m.grasp_k * (th_i - x[gk]) + m.grasp_b * (om_i - v[gk])
        F[gk] += tau_h
    if m.wall is not None:
        F[gk] += wall_torque(m, x[gk], v[gk])
    for p, q, kk, cc in m.links:
        tl = kk * (x[p] - x[q]) + cc * (v[p] - v[q])
        F[p] -= tl
        F[q] += tl
    return F, tau_h


def kick(model: PlantModel, v: list[float], F: list[float], hh: float, J: list[float]) -> list[float]:
    """Velocities after a kick of ``hh`` s under torques F with Coulomb friction as an impulse.

    Moving: v' = v + hh·F/J, then friction takes up to hh·τ_c/J off |v'| and cannot
    reverse it (the body stops). At rest: it stays stuck while |F| ≤ τ_s (static
    friction), else breaks away with hh·(F − sign(F)·τ_c)/J.
    """
    m = model
    fc = m.fc
    fs = m.fs
    out = [0.0] * m.n_groups
    for g in range(m.n_groups):
        vg = v[g]
        Fg = F[g]
        if vg == 0.0:
            if abs(Fg) <= fs[g]:
                continue  # stuck: static friction holds
            out[g] = hh * (Fg - math.copysign(fc[g], Fg)) / J[g]
        else:
            vn = vg + hh * Fg / J[g]
            jmp = hh * fc[g] / J[g]
            out[g] = 0.0 if abs(vn) <= jmp else vn - math.copysign(jmp, vn)
    return out


def edge_tick(
    model: PlantModel, x0: float, v0: float, x1: float, h: float, ts: float, raw1: int, raw0: int
) -> int:
    """The counter-clock tick of the encoder edge crossed in a sub-step from count raw0 to raw1.

    The boundary is the one next to raw1 (count b = raw1 going up, raw1 + 1 going down),
    at θ_b = (b − φ)/c·2π; its time on the sub-step's quadratic (:func:`_crossing`),
    floored to the timebase.
    """
    m = model
    b = raw1 if raw1 > raw0 else raw1 + 1
    xb = (b - m.phase) / m.enc_scale
    tau = _crossing(x0, v0, x1, h, xb)
    return math.floor((ts + tau) * m.timebase)


@dataclass(slots=True)
class Motion:
    """What the sub-steps of one tick leave: group angles/velocities, current, I²t, hand, encoder."""

    x: list[float]
    v: list[float]
    i: float
    i2t: float
    grasped: bool
    tau_h: float
    v_prev_knob: float  # the knob's velocity one sub-step before the end, rad/s
    count_raw: int  # ⌊θ_rotor·c/2π + φ⌋ at the end
    offset: int
    edge_ticks: int
    edge_count: int


def integrate(
    model: PlantModel,
    state: SimState,
    n: int,
    h: float,
    i_ref: float,
    stuck: bool,
    glitch: int,
    t_glitch: float,
) -> Motion:
    """The ``n`` velocity-Verlet sub-steps of ``h`` s of one tick, the current command held.

    Per sub-step: the hand grasps (perfectly inelastic: momentum kept with the hand's
    inertia added) or lets go as the script says; the current (:func:`current_step`);
    kick–drift–kick (:func:`forces`, :func:`kick`); the encoder's count and edge time
    stamp on the rotor (:func:`edge_tick`; a stuck encoder loses the counts instead); the
    I²t integral ∫(i² − i_cont²)dt, kept ≥ 0. A glitch scheduled in the tick adds its
    counts to the offset at once and stamps an edge at its time.
    """
    m = model
    G = m.n_groups
    grp = m.group
    gk = m.g_knob
    t0 = state.t
    decay = math.exp(-h / m.lag) if m.lag > 0.0 else 0.0
    x = [state.theta[grp.index(g)] for g in range(G)]
    v = [state.omega[grp.index(g)] for g in range(G)]
    i = state.current
    i2t = state.i2t
    grasped = state.grasped
    J = m.J_grasped if grasped else m.J
    count_raw0 = math.floor(x[0] * m.enc_scale + m.phase)
    offset = state.offset + glitch
    edge_ticks = state.edge_ticks
    edge_count = state.edge_count
    if glitch:
        edge_ticks = math.floor(t_glitch * m.timebase)
        edge_count = count_raw0 + offset

    tau_h = 0.0
    v_prev_knob = v[gk]
    for j in range(n):
        ts = t0 + j * h
        _, om_i, g_now = m.script(ts)
        if g_now != grasped:  # grasp (perfectly inelastic) or release
            if g_now:
                v[gk] = (m.J[gk] * v[gk] + m.hand_inertia * om_i) / m.J_grasped[gk]
            grasped = g_now
            J = m.J_grasped if grasped else m.J
        i_new = current_step(m, i_ref, i, i2t, v[0], decay)
        if decay == 0.0:  # no lag: the current is the command for the whole sub-step
            i = i_new
        # velocity Verlet, kick-drift-kick
        F0, _ = forces(m, x, v, ts, i, grasped)
        vh = kick(m, v, F0, 0.5 * h, J)
        x_new = [x[g] + h * vh[g] for g in range(G)]
        F1, tau_h = forces(m, x_new, vh, ts + h, i_new, grasped)
        v_new = kick(m, vh, F1, 0.5 * h, J)
        # encoder edge on the rotor, on the sub-step's quadratic
        raw1 = math.floor(x_new[0] * m.enc_scale + m.phase)
        if raw1 != count_raw0:
            if stuck:
                offset -= raw1 - count_raw0
            else:
                edge_ticks = edge_tick(m, x[0], v[0], x_new[0], h, ts, raw1, count_raw0)
                edge_count = raw1 + offset
            count_raw0 = raw1
        i2t = max(0.0, i2t + (i_new * i_new - m.i_cont * m.i_cont) * h)
        v_prev_knob = v[gk]
        x, v, i = x_new, v_new, i_new
    return Motion(x, v, i, i2t, grasped, tau_h, v_prev_knob, count_raw0, offset, edge_ticks, edge_count)


def transducer_torque(model: PlantModel, mo: Motion, alpha: float) -> float:
    """The torque the knob puts into the shaft, N·m (positive when the operator twists to +θ).

    With a compliant transducer its link's k·(θ_knob − θ_shaft) + c·(θ̇_knob − θ̇_shaft);
    rigid, the hand's torque (and the wall's, when it is on) less what accelerates the knob in
    front of it (and the hand's inertia while it grasps): τ_hand + τ_w − (J_front + J_h)·α.
    """
    m = model
    if m.transducer_link:
        p_, q_, kk, cc = m.links[-1]
        return kk * (mo.x[q_] - mo.x[p_]) + cc * (mo.v[q_] - mo.v[p_])
    tau = mo.tau_h - (m.knob_front_inertia + (m.hand_inertia if mo.grasped else 0.0)) * alpha
    if m.wall is not None:
        gk = m.g_knob
        tau += wall_torque(m, mo.x[gk], mo.v[gk])
    return tau


def transducer_reading(model: PlantModel, tau_t: float, disconnected: bool, k1: int) -> float:
    """What the ADC reads of the transducer on tick k1, V: τ_t/K_t (0 disconnected) plus the
    seeded white noise, quantised (LSB = 2·range/2^bits) and clipped to the ADC's codes."""
    m = model
    volts = 0.0 if disconnected else tau_t / m.K_t
    if m.transducer_noise > 0.0:
        volts += m.transducer_noise * noise.gauss(m.seed, k1, _NOISE_TRANSDUCER)
    adc = round(volts / m.adc_lsb)
    adc = min(max(adc, -m.adc_code_max - 1), m.adc_code_max)
    return adc * m.adc_lsb


def step(state: SimState, command: SimCommand, model: PlantModel, dt: float) -> SimState:
    """Advance the device by one tick of ``dt`` seconds under ``command`` (held). Pure.

    Faults scheduled for the tick → the amplifier's current command (:func:`dac_current`)
    → the sub-steps (:func:`integrate`) → the transducer (:func:`transducer_torque`,
    :func:`transducer_reading`) → the next state.
    """
    m = model
    n = substeps_for(m, dt)
    h = dt / n
    k1, t1 = tick_end(state, dt)
    bits, glitch, t_glitch = m.scheduled(state.t, t1)
    faults = state.faults | bits
    amp_fault = bool(faults & AMP_FAULT)
    estop = bool(faults & ESTOP)
    i_ref = dac_current(m, command, amp_fault or estop)
    mo = integrate(m, state, n, h, i_ref, bool(faults & STUCK_ENCODER), glitch, t_glitch)
    gk = m.g_knob
    grp = m.group
    x, v = mo.x, mo.v
    alpha = (v[gk] - mo.v_prev_knob) / h
    tau_t = transducer_torque(m, mo, alpha)
    th_i, _, _ = m.script(t1)
    return SimState(
        k=k1,
        t=t1,
        theta=(x[grp[0]], x[grp[1]], x[grp[2]]),
        omega=(v[grp[0]], v[grp[1]], v[grp[2]]),
        alpha=alpha,
        current=mo.i,
        i2t=mo.i2t,
        grasped=mo.grasped,
        offset=mo.offset,
        count=mo.count_raw + mo.offset,
        edge_ticks=mo.edge_ticks,
        edge_count=mo.edge_count,
        monitor_count=math.floor(x[0] * m.mon_scale + m.phase),
        transducer_v=transducer_reading(m, tau_t, bool(faults & TRANSDUCER_DISCONNECT), k1),
        amp_fault=amp_fault,
        estop=estop,
        faults=state.faults,
        tau_motor=m.torque_per_amp * mo.i,
        tau_hand=mo.tau_h if mo.grasped else 0.0,
        tau_transducer=tau_t,
        theta_i=th_i,
    )


def with_faults(state: SimState, set_bits: int = 0, clear_bits: int = 0, glitch: int = 0) -> SimState:
    """Inject or clear runtime faults (the backend's ``inject``). Pure."""
    return replace(
        state,
        faults=(state.faults | set_bits) & ~clear_bits,
        offset=state.offset + glitch,
        count=state.count + glitch,
    )
