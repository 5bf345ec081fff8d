"""The passivity observer and controller: both ports, alone and in the loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.host.zwidth import sweep
from hapticbox.target.control.passivity import PassivityController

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
    the PC; the motor-port PC makes it stable, the transducer-port PC cuts the oscillation."""
    stable, tail_off = _run(8.0, None)
    assert not stable
    assert tail_off > 1.0
    stable, tail = _run(8.0, "motor", sequential=True)  # the real-time loop's own PC
    assert stable
    assert tail < 0.05
    stable, tail = _run(8.0, "transducer")
    assert tail < 0.5 * tail_off
