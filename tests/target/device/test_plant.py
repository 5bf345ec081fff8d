"""Physics of the simulated Haptic Box. Each test fails if the physics it names breaks."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hapticbox.common import constants as C
from hapticbox.target.device import plant
from hapticbox.target.device.plant import PlantModel, SimCommand, SimState

from .conftest import FRICTIONLESS, make_device, sim_params


def _energy(m: PlantModel, s: SimState) -> float:
    """Kinetic + grasp spring + link springs, J."""
    G = m.n_groups
    x = [s.theta[m.group.index(g)] for g in range(G)]
    v = [s.omega[m.group.index(g)] for g in range(G)]
    J = m.J_grasped if s.grasped else m.J
    e = sum(0.5 * J[g] * v[g] ** 2 for g in range(G))
    if s.grasped:
        e += 0.5 * m.grasp_k * (x[m.g_knob] - s.theta_i) ** 2
    for p, q, k, _ in m.links:
        e += 0.5 * k * (x[p] - x[q]) ** 2
    return e


@pytest.mark.parametrize(
    ("plant_over", "script"),
    [
        ({}, "hold"),  # knob + hand on the grasp spring
        ({"chain_compliance": True, "chain_damping": 0.0}, "release"),  # two-mass chain
        (
            {
                "chain_compliance": True,
                "chain_damping": 0.0,
                "transducer_compliance": True,
                "transducer_damping": 0.0,
            },
            "hold",
        ),  # three masses
    ],
)
def test_energy_is_conserved_without_friction_or_input(plant_over: dict[str, object], script: str) -> None:
    sim = sim_params({**FRICTIONLESS, **plant_over}, {"script": script, "grasp_damping": 0.0})
    m = PlantModel(sim)
    s = m.initial_state()
    s = replace(
        s,
        theta=(0.05, 0.02, -0.03),
        omega=(1.0, -0.5, 0.3)
        if m.n_groups == 3
        else (1.0, 1.0, 1.0)
        if m.n_groups == 1
        else (1.0, -0.5, -0.5),
    )
    e0 = _energy(m, s)
    worst = 0.0
    for _ in range(10_000):  # 10 s at 1 kHz
        s = plant.step(s, SimCommand(), m, 1e-3)
        worst = max(worst, abs(_energy(m, s) - e0) / e0)
    # velocity Verlet keeps the energy error bounded, O((h·ω)²): stated tolerance 0.5 %
    assert worst < 5e-3, f"energy drifted by {worst:.2e}"
    assert abs(_energy(m, s) - e0) / e0 < 5e-3


def test_free_decay_with_friction_stops_and_sticks() -> None:
    dev = make_device()
    m = dev.model
    dev.state = replace(dev.state, omega=(5.0, 5.0, 5.0))
    J, fc, b = m.J[0], m.fc[0], m.visc[0]
    # J·ω̇ = −b·ω − τ_c  ⇒  t_stop = (J/b)·ln(1 + b·ω₀/τ_c)
    t_stop = J / b * math.log(1.0 + b * 5.0 / fc)
    stopped_at = None
    for _ in range(1000):
        dev.read()
        if stopped_at is None and dev.truth().omega[2] == 0.0:
            stopped_at = dev.truth().t
    assert stopped_at is not None
    assert stopped_at == pytest.approx(t_stop, abs=2e-3)
    held = dev.truth().theta
    for _ in range(500):
        dev.read()
    assert dev.truth().theta == held
    assert dev.truth().omega == (0.0, 0.0, 0.0)


def test_torque_below_breakaway_does_not_move_the_knob() -> None:
    dev = make_device({"current_lag": 0.0})
    dev.activate()
    dev.write_enable(True)
    friction = dev.model.fc[0]
    dev.write_reference(-0.9 * friction / abs(dev.torque_per_volt))  # 90 % of breakaway
    for _ in range(300):
        dev.read()
    assert dev.truth().theta == (0.0, 0.0, 0.0)
    dev.write_reference(-1.5 * friction / abs(dev.torque_per_volt))
    for _ in range(300):
        dev.read()
    assert dev.truth().theta[2] > 1e-3


def _constant_torque_run(volts: float, ticks: int) -> tuple[float, list[tuple[float, int, int, float]]]:
    """Frictionless, lag-free device at constant reference; returns α and per-tick readings."""
    dev = make_device({**FRICTIONLESS, "current_lag": 0.0})
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(volts)
    m = dev.model
    lsb = m.dac_lsb
    tau = m.torque_per_volt() * round(volts / lsb) * lsb
    alpha = tau / m.J[0]
    rows = []
    for _ in range(ticks):
        r = dev.read()
        rows.append((r.t, r.edge_ticks, r.edge_count, dev.truth().theta[2]))
    return alpha, rows


def test_constant_torque_gives_the_analytic_acceleration() -> None:
    alpha, rows = _constant_torque_run(-0.5, 500)
    for t, _, _, theta in rows:
        assert theta == pytest.approx(0.5 * alpha * t * t, rel=1e-9, abs=1e-15)
    assert alpha == pytest.approx(0.5 * 0.2738888 / (C.ROTOR_INERTIA_KNOB + C.KNOB_SIDE_INERTIA), rel=1e-3)


def test_edge_times_agree_with_true_crossings_within_one_timebase_tick() -> None:
    alpha, rows = _constant_torque_run(-0.3, 400)
    step = C.ENCODER_STEP
    checked = 0
    for _, edge_ticks, edge_count, _ in rows:
        if edge_ticks < 0:
            continue
        # moving up into count c: θ = (c − φ)·Δ, reached at t = sqrt(2θ/α)
        t_true = math.sqrt(2.0 * (edge_count - C.ENCODER_PHASE) * step / alpha)
        assert abs(edge_ticks / C.COUNTER_TIMEBASE_HZ - t_true) <= 1.0 / C.COUNTER_TIMEBASE_HZ
        checked += 1
    assert checked > 300


def test_quantization_is_14222_point_2_counts_per_knob_revolution() -> None:
    m = PlantModel(sim_params(FRICTIONLESS))
    assert m.counts_per_rev == pytest.approx(14222.2222222, abs=1e-6)
    s = m.initial_state()
    omega = 2 * math.pi  # one knob revolution per second
    s = replace(s, omega=(omega, omega, omega))
    for rev in range(1, 10):
        for _ in range(1000):
            s = plant.step(s, SimCommand(), m, 1e-3)
        assert s.theta[0] == pytest.approx(rev * 2 * math.pi, rel=1e-9)
        # count = ⌊θ·c/2π + φ⌋ with c = 14 222.2̅ and φ = 0.5
        assert s.count == math.floor(rev * 128000 / 9 + 0.5)
        assert s.monitor_count == math.floor(rev * 1280000 / 9 + 0.5)
    assert s.count == 128000  # nine revolutions: exactly 9 × 14 222.2̅


def test_a_positive_reference_gives_a_negative_knob_torque() -> None:
    dev = make_device()
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(+2.0)
    for _ in range(50):
        dev.read()
    s = dev.truth()
    assert s.current < 0.0
    assert s.tau_motor < 0.0
    assert s.omega[2] < 0.0
    assert s.tau_motor / 2.0 == pytest.approx(C.KNOB_TORQUE_PER_VOLT, rel=1e-3)
    assert pytest.approx(-0.274, abs=1e-3) == C.KNOB_TORQUE_PER_VOLT


def test_current_loop_lag_is_first_order() -> None:
    dev = make_device({"current_lag": 0.3e-3})
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(1.0)
    m = dev.model
    target = m.amp_gain * round(1.0 / m.dac_lsb) * m.dac_lsb
    dev.read()  # 1 ms = 3.33 τ: 1 − e^(−10/3) of the step
    assert dev.truth().current / target == pytest.approx(1 - math.exp(-1e-3 / 0.3e-3), rel=1e-9)


def test_reference_is_clipped_and_dac_quantized() -> None:
    dev = make_device({"current_lag": 0.0})
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(25.0)
    dev.read()
    m = dev.model
    assert dev.truth().current == pytest.approx(m.amp_gain * m.dac_code_max * m.dac_lsb, rel=1e-12)
    dev.write_reference(1e-5)  # below half an LSB (0.15 mV): quantizes to 0
    dev.read()
    assert dev.truth().current == 0.0


def test_i2t_folds_back_to_the_continuous_current() -> None:
    dev = make_device(
        {"current_lag": 0.0, "amp_gain": -3.0, "peak_time": 0.2},
        {"script": "hold", "grasp_stiffness": 1e4, "grasp_damping": 10.0},
    )
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(-9.0)  # asks for 27 A
    dev.read()
    assert dev.truth().current == pytest.approx(C.AMP_PEAK_CURRENT)
    # budget (16² − 12²)·0.2 s spent at (16² − 12²) per s: fold back after 0.2 s
    for _ in range(250):
        dev.read()
    assert dev.truth().current == pytest.approx(C.AMP_CONTINUOUS_CURRENT)


def test_bus_voltage_limits_current_at_speed() -> None:
    dev = make_device({**FRICTIONLESS, "current_lag": 0.0, "supply_voltage": 12.0})
    m = dev.model
    w = 20.0  # knob rad/s: back-EMF 0.0603·7.11·20 = 8.6 V of the 12 V bus
    dev.state = replace(dev.state, omega=(w, w, w))
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(-10.0)  # asks for +6.4 A, in the direction of motion
    dev.read()
    emf = m.back_emf * dev.truth().omega[0]
    assert dev.truth().current == pytest.approx((12.0 - emf) / m.R, rel=2e-2)


def test_chain_compliance_separates_motor_and_knob() -> None:
    dev = make_device(
        {**FRICTIONLESS, "current_lag": 0.0, "chain_compliance": True},
        {"script": "hold", "grasp_stiffness": 1e4, "grasp_damping": 5.0},
    )
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(-3.0)
    for _ in range(2000):
        dev.read()
    s = dev.truth()
    # static: the chain spring carries the whole motor torque
    deflection = s.theta[0] - s.theta[1]
    assert deflection == pytest.approx(s.tau_motor / C.CHAIN_STIFFNESS, rel=1e-3)
    assert deflection > 1e-3
    assert s.theta[1] == s.theta[2]  # transducer rigid: sprocket and knob move together


def test_transducer_reads_the_operator_torque_in_a_static_hold() -> None:
    dev = make_device({"current_lag": 0.0}, {"script": "hold"}, seed=3)
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(-2.0)  # +0.55 N·m on the knob, held by the hand
    vs = []
    for k in range(2000):
        r = dev.read()
        if k >= 1000:
            vs.append(r.transducer_v)
    s = dev.truth()
    mean = sum(vs) / len(vs)
    # the hand resists the motor: it pushes −τ_m into the shaft
    assert mean == pytest.approx(s.tau_hand / C.TRANSDUCER_GAIN, abs=3e-3)
    assert s.tau_hand == pytest.approx(-s.tau_motor, rel=0.1)
    sd = math.sqrt(sum((v - mean) ** 2 for v in vs) / len(vs))
    assert sd == pytest.approx(C.TRANSDUCER_NOISE, rel=0.1)
    lsb = 20.0 / 2**16
    assert all(abs(v / lsb - round(v / lsb)) < 1e-9 for v in vs)  # 16-bit ADC codes


def test_same_seed_is_bit_identical_and_other_seeds_differ() -> None:
    def run(seed: int) -> list[SimState]:
        dev = make_device({"chain_compliance": True}, {"script": "fast-sweep"}, seed=seed)
        dev.activate()
        dev.write_enable(True)
        out = []
        for k in range(1500):
            dev.write_reference(math.sin(k * 0.01))
            dev.read()
            out.append(dev.truth())
        return out

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert [s.transducer_v for s in a] != [s.transducer_v for s in c]


def test_sub_steps_reach_10_khz_whatever_the_rate() -> None:
    # a stiff chain (500 N·m/rad between rotor and sprocket: a ≈ 3.1 ms oscillation), released
    s = sim_params({**FRICTIONLESS, "chain_compliance": True, "chain_damping": 0.0}, {"script": "release"})
    m = PlantModel(s)
    assert plant.substeps_for(m, 4e-3) >= 40
    assert plant.substeps_for(m, 1e-4) >= m.substeps
    assert plant.substeps_for(m, 4e-3) * 0.1 >= 4e-3 * m.omega_max  # h·ω ≤ 0.1
    q0 = 1e-3  # chain deflection θ_rotor − θ_sprocket, rad; the centre of mass at rest
    J0, J1 = m.J[0], m.J[1]
    st0 = replace(m.initial_state(), theta=(q0 * J1 / (J0 + J1), -q0 * J0 / (J0 + J1), -q0 * J0 / (J0 + J1)))
    w = math.sqrt(C.CHAIN_STIFFNESS * (1.0 / J0 + 1.0 / J1))  # two-mass mode, rad/s
    for dt in (1e-3, 4e-3):  # a 1 kHz and a 250 Hz loop
        st = plant.step(st0, SimCommand(), m, dt)
        q = st.theta[0] - st.theta[1]
        # exact: q(t) = q0·cos(ω t). Velocity Verlet's phase error is ≈ (h·ω)²/24 per radian:
        # with h·ω ≤ 0.1 it is < 0.4 % of q0 here; with only 10 kHz sub-steps (h·ω ≈ 0.2) it
        # would be ≈ 1–2 % at 4 ms, and one 4 ms step is unstable (h·ω ≈ 8)
        assert q == pytest.approx(q0 * math.cos(w * dt), abs=1e-2 * q0), dt
        assert J0 * st.theta[0] + J1 * st.theta[1] == pytest.approx(0.0, abs=1e-15)
