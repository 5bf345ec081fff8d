"""Each mode renders the intended impedance on the simulated Haptic Box."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hapticbox.common import constants as C
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.target.control import environment, modes
from hapticbox.target.estimation.base import Estimate
from hapticbox.target.loop.telemetry import INDEX
from hbox_batch import batch_loop, sequential_rows

from .conftest import make_loop


def _hold_rows(angle: float) -> dict[str, list[float]]:
    """An operator script, as rows in the set, that holds the knob at ``angle`` rad."""
    return {"t": [0.0, 1000.0], "theta": [angle, angle]}


def _settle(tmp_path: Path, mode: str, k: float, angle: float = 0.3, **extra: object):  # type: ignore[no-untyped-def]
    loop = make_loop(
        {
            "controller.mode": mode,
            "environment.stiffness": k,
            "sim.operator.script": "csv",
            "sim.operator.rows": _hold_rows(angle),
            "sim.operator.grasp_stiffness": 20.0,
            "sim.operator.grasp_damping": 0.5,
            **extra,
        }
    )
    loop.start()
    loop.run(ticks=3000)
    rows = loop.ring.latest(500)
    return loop, {n: rows[:, INDEX[n]] for n in INDEX}


def test_open_loop_impedance_renders_the_spring(tmp_path: Path) -> None:
    k = 2.0
    _, r = _settle(tmp_path, "impedance", k)
    theta = r["theta_true"][-1]
    assert 0.1 < theta < 0.3  # the hand pushed into the spring and stopped
    # the motor pushes back with k·θ̂: exact to the encoder step and the DAC
    lsb_torque = abs(C.KNOB_TORQUE_PER_VOLT) * 20.0 / 2**16
    assert r["tau_out"][-1] == pytest.approx(-k * theta, abs=k * C.ENCODER_STEP + lsb_torque)
    # and the operator feels it: transducer ≈ k·θ, within friction and noise
    assert np.mean(r["tau_meas"]) == pytest.approx(k * theta, abs=0.05)


def test_force_feedback_renders_the_spring(tmp_path: Path) -> None:
    k = 2.0
    _, r = _settle(tmp_path, "impedance-ff", k, **{"controller.kp_force": 0.5})
    theta = r["theta_true"][-1]
    # with K_p = 0.5 the device's friction is divided by 1.5 at the operator
    assert np.mean(r["tau_meas"]) == pytest.approx(k * theta, abs=0.04 / 1.5 + 0.01)


def test_admittance_renders_the_spring(tmp_path: Path) -> None:
    k = 2.0
    _, r = _settle(tmp_path, "admittance", k)
    theta = r["theta_true"][-1]
    tau = np.mean(r["tau_meas"])
    # θ_ref = τ/k, and the PD makes the knob follow it, with the static error τ/K_p
    # of a PD: the knob feels k in series with K_p
    kp = ParameterSet.default().controller.position_kp
    assert np.mean(r["theta_ref"]) == pytest.approx(tau / k, rel=0.02)
    assert theta == pytest.approx(tau / k + tau / kp, abs=0.003)
    assert tau == pytest.approx(theta / (1 / k + 1 / kp), rel=0.03)
    assert theta > 0.05


def test_force_feedback_law_and_sign() -> None:
    env = environment.Environment("disk", 0.0, 0.0, 2.0, 0.0)
    c = modes.ForceFeedbackImpedance(env, 1e-3, kp=-0.2)
    est = Estimate()
    est.position, est.velocity, est.acceleration = 0.5, 0.0, 0.0
    # τ_ref = 1, τ_meas = 0.5: τ_cmd = 1 + (−0.2)(1 − 0.5) = 0.9, knob torque −0.9
    assert c.update(est, 0.5) == pytest.approx(-0.9)


def test_admittance_discretisation_is_stable_and_exact() -> None:
    env = environment.Environment("disk", 0.01, 0.05, 4.0, 0.0)
    c = modes.Admittance(env, 1e-3, kp=0.0, kd=0.0)
    est = Estimate()
    est.position = est.velocity = 0.0
    for _ in range(20000):  # 20 s of a 1 N·m step
        c.update(est, 1.0)
    assert c.theta_ref == pytest.approx(1.0 / 4.0, rel=1e-6)  # static: τ/k
    # pure inertia is unstable in the thesis; here it integrates exactly: θ = τt²/2I
    free = modes.Admittance(environment.Environment("disk", 0.01, 0.0, 0.0, 0.0), 1e-3, 0.0, 0.0)
    for _ in range(1000):
        free.update(est, 0.01)
    assert free.theta_ref == pytest.approx(0.01 * 1.0**2 / (2 * 0.01), rel=1e-9)


def test_admittance_refuses_what_it_cannot_render() -> None:
    wall = environment.from_params(ParameterSet.from_dict({"environment": {"kind": "wall"}}).environment)
    with pytest.raises(ParameterError, match="environment.kind: 'wall' is not linear"):
        modes.Admittance(wall, 1e-3, 1.0, 0.1)
    empty = environment.Environment("disk", 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ParameterError, match="environment: admittance needs"):
        modes.Admittance(empty, 1e-3, 1.0, 0.1)


# the passivity controller's tests are in test_passivity.py


def test_an_admittance_that_cannot_be_discretised_is_refused() -> None:
    env = environment.from_params(
        ParameterSet.from_dict({"environment": {"inertia": 1e-40, "stiffness": 2.0}}).environment
    )
    with pytest.raises(ParameterError, match="environment: .*cannot be discretised at T = 0.001 s"):
        modes.Admittance(env, 1e-3, 20.0, 0.2)


# --- the admittance's dead band (controller.admittance_deadband) ---------------------------------
def test_the_dead_band_removes_the_band_and_is_continuous() -> None:
    from hapticbox.target.control import laws

    xs = np.array([-0.5, -0.02, -0.01, 0.0, 0.005, 0.01, 0.0100001, 0.3])
    got = laws.deadband(xs, 0.01)
    np.testing.assert_allclose(got, [-0.49, -0.01, 0.0, 0.0, 0.0, 0.0, 1e-7, 0.29], atol=1e-12)
    for x in xs:  # the float path computes the array path's bits
        assert laws.deadband(float(x), 0.01) == got[list(xs).index(x)]


def test_admittance_with_a_dead_band_ignores_torque_within_it() -> None:
    env = environment.Environment("disk", 0.0, 0.0, 2.0, 0.0)
    c = modes.Admittance(env, 1e-3, kp=20.0, kd=0.2, deadband=0.05)
    est = Estimate()
    est.position = est.velocity = 0.0
    c.update(est, 0.04)
    assert c.theta_ref == 0.0  # inside the band: no torque, the spring at rest
    c.update(est, 0.25)
    assert c.theta_ref == pytest.approx((0.25 - 0.05) / 2.0)  # beyond it: less the band
    plain = modes.Admittance(env, 1e-3, kp=20.0, kd=0.2)
    plain.update(est, 0.04)
    assert plain.theta_ref == pytest.approx(0.02)  # the comparison can fail


@pytest.mark.parametrize("bad", [-0.01, float("nan")])
def test_a_negative_dead_band_is_refused(bad: float) -> None:
    env = environment.Environment("disk", 0.0, 0.0, 2.0, 0.0)
    with pytest.raises(ParameterError, match=r"controller\.admittance_deadband"):
        modes.Admittance(env, 1e-3, 20.0, 0.2, deadband=bad)
    with pytest.raises(ParameterError, match=r"controller\.admittance_deadband"):
        ParameterSet.default().with_values({"controller.admittance_deadband": bad})


def test_batch_admittance_with_a_dead_band_follows_the_sequential_loop() -> None:
    """Released knob, spring k = 2: the dead band in the tick and in the batch, tick by tick."""
    from hapticbox.host.zwidth import sweep

    cfg = sweep.Config(
        mode="admittance",
        estimator="kf_ca_thesis",
        case="released",
        seconds=0.6,
        overrides={"controller.admittance_deadband": 0.02},
    )
    cell = {"k": 2.0, "b": 0.0, "I": 0.0}
    rows = sequential_rows(cfg, cell)
    loop = batch_loop(cfg, cell, ("tau_out", "theta_ref"))
    loop.run(rows.shape[0])
    tr = loop.traces()
    np.testing.assert_allclose(tr["tau_out"][:, 0], rows[:, INDEX["tau_out"]], atol=1e-9)
    np.testing.assert_allclose(tr["theta_ref"][:, 0], rows[:, INDEX["theta_ref"]], atol=1e-12)


def test_a_dead_band_keeps_a_released_admittance_knob_still() -> None:
    """Released knob, admittance spring k = 1 N·m/rad (thesis filter): without the band the
    transducer's noise moves the free knob and the Z-width criterion calls the cell unstable; with a
    0.01 N·m band (five times the filtered noise) it is stable; without the noise it is stable too
    (the noise, not the loop, is what fails: BENCHMARKS.md, "Every operator case")."""
    from hapticbox.host.zwidth import sweep

    cell = {"k": np.array([1.0]), "b": np.zeros(1), "I": np.zeros(1)}

    def stable(over: dict[str, float]) -> bool:
        cfg = sweep.Config(mode="admittance", estimator="kf_ca_thesis", case="released", overrides=over)
        return bool(sweep.run(cfg, cell, workers=1).stable[0])

    assert not stable({})
    assert stable({"controller.admittance_deadband": 0.01})
    assert stable({"sim.plant.transducer_noise": 0.0})
