"""Behaviour of every estimator on exact synthetic traces (fixed-time, fixed-position, CET, adaptive)."""

from __future__ import annotations

import numpy as np
import pytest
from estimation_synth import constant_velocity, make_trace, move_then_stop
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.base import EncoderSpec
from hapticbox.target.estimation.replay import replay, spec_of

# max |v̂ − ω| after 0.3 s at constant ω, rad/s (mean error must be < 1/10 of it, FOAW < 0.03)
TOLERANCE = {
    "lpp": 0.45,  # ±1 count per period
    "bde": 0.7,
    "tse": 0.7,
    "lsf": 0.05,
    "fixed_position": 1e-4,
    "cet": 1e-4,
    "cet_variable": 1e-4,
    "adaptive": 0.04,
    "foaw": 0.45,
    "kf_cv": 0.1,
    "kf_ca": 0.1,
    "kf_cv_thesis": 0.1,
    "kf_ca_thesis": 0.1,
    "kf_edge": 1e-4,
    "edge_fit": 1e-4,
    "kf_cv_ss": 0.1,
    "kf_ca_ss": 0.1,
}


def test_tolerance_table_covers_the_registry() -> None:
    assert set(TOLERANCE) == set(registry.names())


@pytest.mark.parametrize("name", sorted(TOLERANCE))
@pytest.mark.parametrize("omega", [2.0, -0.5, 0.1])
def test_constant_velocity_is_recovered(name: str, omega: float) -> None:
    tr = make_trace(constant_velocity(omega, 0.01), 1.0)
    out = replay(registry.make(name, spec_of(tr)), tr)
    err = out.velocity[300:] - omega
    assert np.max(np.abs(err)) < TOLERANCE[name]
    mean_tol = 0.03 if name == "foaw" else TOLERANCE[name] / 10
    assert abs(np.mean(err)) < mean_tol
    # position convention: count·Δ for count-based methods, within a count for the filters
    assert tr.theta_true is not None
    assert np.max(np.abs(out.position[300:] - tr.theta_true[300:])) < 1.01 * tr.step


def test_lpp_shows_false_zeros_below_one_count_per_period() -> None:
    tr = make_trace(constant_velocity(0.15), 1.0)  # 0.34 counts per period
    v = replay(registry.make("lpp", spec_of(tr)), tr).velocity[10:]
    zeros = np.mean(v == 0.0)
    assert zeros > 0.5  # most periods see no count
    assert np.all((v == 0.0) | (np.abs(v - tr.step / tr.period) < 1e-9))  # steps of one count/T


def test_lpp_uses_the_measured_period() -> None:
    spec = EncoderSpec(period=0.002)
    est = registry.make("lpp", spec)
    r = DeviceReading()
    r.t, r.count = 0.0, 0
    est.update(r)
    r.t, r.count = 0.004, 3
    assert est.update(r).velocity == pytest.approx(3 * spec.step / 0.004)


def test_adaptive_window_hits_m_at_low_speed_and_not_at_high() -> None:
    slow = make_trace(constant_velocity(0.1), 0.5)
    est = registry.make("adaptive", spec_of(slow))
    replay(est, slow)
    assert est.internals()["at_limit"] == 1.0
    assert est.internals()["window"] == 50
    fast = make_trace(constant_velocity(5.0), 0.5)
    est = registry.make("adaptive", spec_of(fast))
    replay(est, fast)
    assert est.internals()["at_limit"] == 0.0
    # s = 2/r = 40 counts at 11.3 counts per period: 4 periods
    assert est.internals()["window"] == 4


def test_adaptive_window_is_in_seconds_of_the_actual_period() -> None:
    est = registry.make("adaptive", EncoderSpec(period=0.0005), {"m": 0.05})
    tr = make_trace(constant_velocity(0.05), 0.2, EncoderSpec(period=0.0005))
    replay(est, tr)
    assert est.internals()["window"] == 100


@pytest.mark.parametrize("name", ["fixed_position", "cet", "cet_variable"])
def test_edge_methods_decay_to_zero_after_timeout(name: str) -> None:
    tr = make_trace(move_then_stop(0.3, 0.5), 1.0)
    out = replay(registry.make(name, spec_of(tr), {"timeout": 0.05}), tr)
    v = out.velocity
    assert abs(v[480] - 0.3) < 1e-3
    # between the last edge and the timeout: bounded by Δ/τ, never the stale 0.3
    tau = tr.t[510:560] - (tr.edge_time[509] if tr.edge_time is not None else 0.0)
    assert np.all(np.abs(v[510:560]) <= tr.step / tau + 1e-12)
    assert np.all(v[560:] == 0.0)


@pytest.mark.parametrize("name", ["fixed_position", "cet", "cet_variable", "kf_edge"])
def test_edge_methods_start_at_rest(name: str) -> None:
    tr = make_trace(constant_velocity(0.0), 0.1)
    out = replay(registry.make(name, spec_of(tr)), tr)
    assert np.all(out.velocity == 0.0)


def test_cet_window_is_at_least_t_el() -> None:
    tr = make_trace(constant_velocity(1.0), 0.5)
    est = registry.make("cet", spec_of(tr), {"t_el": 0.01})
    replay(est, tr)
    assert 40 <= est.internals()["windows"] <= 50


def test_cet_variable_adapts_t_el_to_speed() -> None:
    fast = make_trace(constant_velocity(5.0), 0.3)
    est = registry.make("cet_variable", spec_of(fast), {"counts": 10, "t_el_min": 0.0005})
    replay(est, fast)
    assert est.internals()["t_el"] == pytest.approx(10 * fast.step / 5.0, rel=1e-3)
    slow = make_trace(constant_velocity(0.01), 0.3)
    est = registry.make("cet_variable", spec_of(slow))
    replay(est, slow)
    assert est.internals()["t_el"] == 0.05


def test_foaw_grows_its_window_at_standstill_and_best_fit_works() -> None:
    tr = make_trace(constant_velocity(0.0), 0.2)
    est = registry.make("foaw", spec_of(tr))
    out = replay(est, tr)
    assert est.internals()["window"] == 50
    assert np.all(out.velocity == 0.0)
    tr = make_trace(constant_velocity(0.2), 1.0)
    out = replay(registry.make("foaw", spec_of(tr), {"fit": "best", "band": 1.0}), tr)
    assert np.max(np.abs(out.velocity[300:] - 0.2)) < 0.05


def test_fixed_time_weights_are_the_textbook_ones() -> None:
    from hapticbox.target.estimation.fixed_time import BackwardDifference, LeastSquares, TaylorSeries

    spec = EncoderSpec()
    assert BackwardDifference(spec, 2)._w == pytest.approx((1.5, -2.0, 0.5))
    assert BackwardDifference(spec, 3)._w == pytest.approx((11 / 6, -3.0, 1.5, -1 / 3))
    assert TaylorSeries(spec, 1)._w == pytest.approx((1.5, -2.0, 0.5))
    assert LeastSquares(spec, 3, 1)._w == pytest.approx((0.5, 0.0, -0.5))


def test_acceleration_of_quadratic_motion() -> None:
    from estimation_synth import Motion

    a = 40.0
    m = Motion(theta=lambda t: 0.5 * a * t * t, omega=lambda t: a * t, alpha=lambda t: np.full_like(t, a))
    tr = make_trace(m, 1.0)
    for name, tol in (("lsf", 15.0), ("kf_ca", 15.0), ("kf_edge", 1.0)):
        out = replay(registry.make(name, spec_of(tr)), tr)
        assert abs(np.mean(out.acceleration[500:]) - a) < tol / 5, name
        assert np.max(np.abs(out.acceleration[500:] - a)) < min(tol * 10, 0.8 * a), name
