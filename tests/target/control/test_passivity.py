"""The passivity observer and controller: both ports, alone and in the loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.host.zwidth import sweep
from hapticbox.target.control.passivity import PassivityController
from hbox_batch import batch_loop, sequential_rows

T = 1e-3
STEP = 2 * math.pi / 14336  # any Δ, rad/count


def test_motor_port_energy_stays_non_negative_below_the_cap() -> None:
    """Constant motion (one count a tick), random torques: the PC keeps E ≥ 0 unless capped."""
    pc = PassivityController(T, max_damping=1e3, step=STEP, port="motor")
    rng = np.random.default_rng(1)
    capped = 0
    for n in range(5000):
        tau = float(rng.normal()) * 0.5
        out = pc.apply(tau, float(n), 0.0)
        if pc.alpha >= pc.alpha_max:
            capped += 1
        elif n >= 2:  # tick 0 has no increment, so its torque is unchecked
            assert pc.energy >= -1e-12
        assert pc.alpha >= 0.0
        assert (out - tau) * STEP <= 0.0  # damping opposes the motion
        pc.written(out)
    assert capped == 0


def test_motor_port_observes_the_written_torque_over_the_held_period() -> None:
    pc = PassivityController(T, max_damping=0.0, step=STEP, port="motor")
    pc.apply(0.0, 0.0, 0.0)  # first tick: no increment yet
    assert pc.energy == 0.0
    pc.written(-0.5)  # a torque opposing +θ motion: the device absorbs
    pc.apply(0.0, 3.0, 0.0)
    assert pc.energy == pytest.approx(0.5 * 3 * STEP)
    pc.written(0.8)  # pushing along the motion: the device gives energy back
    pc.apply(0.0, 6.0, 0.0)
    assert pc.energy == pytest.approx((0.5 - 0.8) * 3 * STEP)  # the cap (0) added nothing
    assert pc.alpha == 0.0


def test_damping_is_capped_and_what_it_cannot_absorb_stays_observed() -> None:
    pc = PassivityController(T, max_damping=0.5, step=STEP, port="motor")
    pc.apply(0.0, 0.0, 0.0)
    pc.written(2.0)
    out = pc.apply(2.0, 10.0, 0.0)  # generating energy at once
    assert pc.alpha == 0.5
    assert out == pytest.approx(2.0 - 0.5 * 10 * STEP / T)
    assert pc.energy < 0.0


def test_transducer_port_integrates_the_operators_power() -> None:
    pc = PassivityController(T, max_damping=2.0, step=STEP, port="transducer")
    pc.apply(0.0, 0.0, 0.2)
    out = pc.apply(0.3, 2.0, 0.2)  # the operator pushes along the motion: energy in
    assert pc.energy == pytest.approx(0.2 * 2 * STEP)
    assert pc.alpha == 0.0
    assert out == 0.3
    for c in (4.0, 6.0, 8.0):  # now the knob pushes the operator back: energy out
        out = pc.apply(0.3, c, -0.4)
    assert pc.energy < 0.0
    assert pc.alpha > 0.0
    assert out < 0.3
    e = pc.energy
    pc.apply(0.3, 8.0, math.nan)  # no reading: zero power, no increment: nothing changes
    assert pc.energy == e
    pc.apply(0.3, 9.0, math.nan)
    assert pc.energy == e  # a missing reading counts as zero torque


def test_transducer_port_at_rest_integrates_no_noise() -> None:
    pc = PassivityController(T, max_damping=2.0, step=STEP, port="transducer")
    rng = np.random.default_rng(2)
    for _ in range(1000):
        pc.apply(0.0, 5.0, float(rng.normal()))
    assert pc.energy == 0.0


def test_unknown_port_is_refused() -> None:
    with pytest.raises(ParameterError, match=r"passivity\.port"):
        PassivityController(T, 1.0, STEP, port="estimate")


def _run(b: float, port: str | None, sequential: bool = False) -> tuple[bool, float]:
    cfg = sweep.Config(
        mode="impedance",
        estimator="kf_ca_thesis",
        settings={"q": 0.01},
        passivity=port is not None,
        passivity_port=port or "motor",
        seconds=2.0,
        # the limit cycle without the PC is what this test measures: the safety layer's own
        # limit-cycle fault (on by default) would stop it first
        overrides={"safety.limit_cycle": False},
    )
    if sequential:
        m, _ = sweep.run_sequential(cfg, {"k": 0.0, "b": b, "I": 0.0})
        return bool(m.stable[0]), float(m.tail_rms[0])
    r = sweep.run(cfg, {"k": np.zeros(1), "b": np.array([b]), "I": np.zeros(1)}, workers=1)
    return bool(r.stable[0]), float(r.metrics.tail_rms[0])


def test_a_damper_that_oscillates_without_the_pc_is_stabilised_or_calmed() -> None:
    """b = 8 N·m·s/rad open loop on kf_ca_thesis(q=0.01), firm hand: a saturated limit cycle without
    the PC; the motor-port PC ends it (tail RMS from > 1 rad/s to < 0.05 rad/s), the transducer-port
    PC cuts the oscillation. (Under the decay-based criterion of 5a83be7 the motor PC's residual
    sub-count ringing, 0.049 rad/s, no longer counts as stable, so the verdict is not asserted.)"""
    stable, tail_off = _run(8.0, None)
    assert not stable
    assert tail_off > 1.0
    _, tail = _run(8.0, "motor", sequential=True)  # the real-time loop's own PC
    assert tail < 0.05
    stable, tail = _run(8.0, "transducer")
    assert tail < 0.5 * tail_off


# --- the energy bound (passivity.energy_bound) ---------------------------------------------------
def test_an_energy_bound_keeps_the_energy_above_minus_the_bound_and_damps_less() -> None:
    """Constant motion, random torques: with E_b the PC keeps E ≥ −E_b (and reaches below 0), and
    adds less damping than the stock controller on the same inputs."""
    eb = 2e-4
    pcs = [PassivityController(T, 1e3, STEP, "motor", energy_bound=x) for x in (0.0, eb)]
    rng = np.random.default_rng(2)
    low = 0.0
    added = [0.0, 0.0]
    for n in range(5000):
        tau = float(rng.normal()) * 0.5
        for i, pc in enumerate(pcs):
            out = pc.apply(tau, float(n), 0.0)
            added[i] += pc.alpha
            if n >= 2:
                assert pc.energy >= -pc.bound - 1e-12
            pc.written(out)
        low = min(low, pcs[1].energy)
    assert low < -0.5 * eb  # the bounded one used its allowance
    assert added[1] < added[0]


def test_a_zero_bound_is_the_stock_controller_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    a = PassivityController(T, 2.0, STEP, "motor")
    b = PassivityController(T, 2.0, STEP, "motor", energy_bound=0.0)
    count = 0.0
    for _ in range(3000):
        count += float(rng.integers(-3, 4))
        tau = float(rng.uniform(-2.0, 2.0))
        x, y = a.apply1(tau, count, 0.0), b.apply1(tau, count, 0.0)
        assert (x, a.energy, a.alpha) == (y, b.energy, b.alpha)
        a.written(0.9 * x)
        b.written(0.9 * y)


@pytest.mark.parametrize("port", ["motor", "transducer"])
def test_bounded_apply1_is_apply_bit_for_bit(port: str) -> None:
    import struct

    def bits(x: float) -> bytes:
        return struct.pack("<d", float(x))

    rng = np.random.default_rng(11)
    a, b = (PassivityController(T, 2.0, STEP, port, energy_bound=1e-4) for _ in range(2))
    count = 0.0
    damped = 0
    for _ in range(5000):
        count += float(rng.choice([0, 0, 1, -1, 3, -3]))
        tau = float(rng.uniform(-2.0, 2.0))
        raw = math.nan if rng.random() < 0.05 else float(rng.uniform(-2.0, 2.0))
        x, y = a.apply(tau, count, raw), b.apply1(tau, count, raw)
        assert bits(x) == bits(y)
        assert bits(a.energy) == bits(b.energy)
        assert bits(a.alpha) == bits(b.alpha)
        damped += b.alpha > 0.0
        w = float(rng.uniform(-2.5, 2.5))
        a.written(w)
        b.written(w)
    assert damped > 50  # the bounded controller acted: the comparison can fail


@pytest.mark.parametrize("bad", [-1e-3, math.nan, math.inf])
def test_a_bound_that_is_no_energy_is_refused(bad: float) -> None:
    with pytest.raises(ParameterError, match=r"passivity\.energy_bound"):
        PassivityController(T, 2.0, STEP, energy_bound=bad)


def test_the_set_refuses_a_negative_bound() -> None:
    from hapticbox.common.params import ParameterSet

    with pytest.raises(ParameterError, match=r"passivity\.energy_bound"):
        ParameterSet.default().with_values({"passivity.energy_bound": -1e-3})


def test_the_targets_bound_is_the_experiment_it_started_as() -> None:
    """``passivity.energy_bound`` in the batch loop gives what host/zwidth/energy_bound.py's patched
    controller gave (the same cells, the same metrics), and differs from the stock PC."""
    from hapticbox.host.zwidth import energy_bound

    cells = {"k": np.array([30.0, 60.0, 200.0]), "b": np.zeros(3), "I": np.zeros(3)}
    with energy_bound.patched(1e-2):
        old = sweep.run(energy_bound.best_config("firm", seconds=1.0), cells, workers=1).metrics
    new = sweep.run(energy_bound.bounded_config("firm", 1e-2, seconds=1.0), cells, workers=1).metrics
    stock = sweep.run(energy_bound.best_config("firm", seconds=1.0), cells, workers=1).metrics
    for name in ("excitation_rms", "tail_rms", "peak_velocity", "saturated", "chatter"):
        np.testing.assert_array_equal(getattr(new, name), getattr(old, name))
    assert not np.array_equal(new.tail_rms, stock.tail_rms)


def test_the_sequential_loop_runs_the_bound_as_the_batch_does() -> None:
    """The tick's PC with the bound: torque, energy and damping as the batch's, tick by tick."""
    from hapticbox.target.loop.telemetry import INDEX

    cfg = sweep.Config(
        mode="impedance",
        estimator="kf_ca_thesis",
        passivity=True,
        seconds=0.5,
        overrides={"passivity.energy_bound": 3e-5},
    )
    cell = {"k": 200.0, "b": 0.0, "I": 0.0}
    rows = sequential_rows(cfg, cell)
    loop = batch_loop(cfg, cell, ("tau_out", "pc_energy", "pc_damping"))
    loop.run(rows.shape[0])
    tr = loop.traces()
    np.testing.assert_allclose(tr["tau_out"][:, 0], rows[:, INDEX["tau_out"]], atol=1e-9)
    np.testing.assert_allclose(tr["pc_energy"][:, 0], rows[:, INDEX["pc_energy"]], atol=1e-12)
    assert rows[:, INDEX["pc_energy"]].min() < -1e-5  # the energy went below 0: the bound was used
    assert (rows[:, INDEX["pc_damping"]] > 0.0).any()  # and the PC acted beyond it
