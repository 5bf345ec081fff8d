"""Kalman filters: thesis matrices, fast == filterpy, steady state, edge filter at standstill."""

from __future__ import annotations

import numpy as np
import pytest
from estimation_synth import HIGH_SPEED, LOW_SPEED, make_trace, move_then_stop, sine
from hapticbox.common.trace import Trace
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.base import EncoderSpec
from hapticbox.target.estimation.kalman import KalmanCAThesis, KalmanCVThesis
from hapticbox.target.estimation.kalman_fast import SteadyStateCA, steady_state_gain
from hapticbox.target.estimation.replay import replay, spec_of

T = 1e-3


def test_thesis_cv_matrices_are_appendix_a() -> None:
    m = KalmanCVThesis(EncoderSpec()).model
    np.testing.assert_array_equal(m.F, [[1, T], [0, 1]])
    np.testing.assert_array_equal(m.H, np.eye(2))
    np.testing.assert_allclose(m.Q, [[0.1**2, 0], [0, 0.1**2]])  # q11^2, q22^2
    np.testing.assert_array_equal(m.R, [[0.01, 0], [0, 0.1]])
    printed = KalmanCVThesis(EncoderSpec(), square_q=False).model
    np.testing.assert_allclose(printed.Q, np.eye(2) * 0.1)


def test_thesis_ca_matrices_are_sec_6_2_2() -> None:
    m = KalmanCAThesis(EncoderSpec()).model
    np.testing.assert_allclose(m.F, [[1, T, T * T / 2], [0, 1, T], [0, 0, 1]])
    np.testing.assert_array_equal(m.R, np.diag([0.01, 0.1, 1.0]))
    np.testing.assert_allclose(m.Q, np.eye(3) * 0.01)
    assert m.accel_lag == 20


def test_thesis_cv_step_equals_appendix_a_code() -> None:
    """One tick equals KF_prediction + KF_correction of appendix A, on our measurement vector."""
    spec = EncoderSpec()
    est = registry.make("kf_cv_thesis", spec, {"impl": "filterpy"})
    r = DeviceReading()
    counts = [0, 1, 1, 3, 4, 4, 6]
    A = np.array([[1, T], [0, 1]])
    Q = np.diag([0.1**2, 0.1**2])
    R = np.diag([0.01, 0.1])
    x = np.array([0.0, 0.0])
    P = R.copy()
    for k, c in enumerate(counts):
        r.t, r.count = k * T, c
        e = est.update(r)
        if k == 0:
            continue
        y = np.array([c * spec.step, (c - counts[k - 1]) * spec.step / T])
        xp, Pp = A @ x, A @ P @ A.T + Q
        K = Pp @ np.linalg.inv(Pp + R)
        x, P = xp + K @ (y - xp), (np.eye(2) - K) @ Pp
        assert e.position == pytest.approx(x[0], abs=1e-12)
        assert e.velocity == pytest.approx(x[1], abs=1e-12)


def _random_trace(seed: int, n: int = 4000) -> Trace:
    """A random walk in velocity, exactly quantized, with edges."""
    rng = np.random.default_rng(seed)
    from estimation_synth import Motion

    tk = np.arange(n + 1) * T
    vel = np.cumsum(rng.normal(0.0, 0.4, n + 1)) + rng.normal(0, 1)
    pos = np.concatenate([[0.0], np.cumsum(vel[:-1]) * T])

    def theta(t: np.ndarray) -> np.ndarray:
        return np.interp(t, tk, pos)

    motion = Motion(theta=theta, omega=lambda t: np.interp(t, tk, vel), alpha=lambda t: np.zeros_like(t))
    return make_trace(motion, n * T)


FAST_VS_REF = [
    ("kf_cv", {}),
    ("kf_ca", {}),
    ("kf_cv_thesis", {}),
    ("kf_ca_thesis", {}),
    ("kf_ca_thesis", {"accel_lag": 5, "square_q": False}),
    ("kf_edge", {}),
    ("kf_edge", {"model": "cv"}),
]


@pytest.mark.parametrize(("name", "settings"), FAST_VS_REF)
@pytest.mark.parametrize("seed", [1, 2])
def test_fast_equals_filterpy_on_long_random_input(name: str, settings: dict[str, object], seed: int) -> None:
    tr = _random_trace(seed)
    fast = replay(registry.make(name, spec_of(tr), {**settings, "impl": "fast"}), tr)  # type: ignore[dict-item]
    ref = replay(registry.make(name, spec_of(tr), {**settings, "impl": "filterpy"}), tr)  # type: ignore[dict-item]
    np.testing.assert_allclose(fast.position, ref.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.velocity, ref.velocity, rtol=0, atol=1e-9)
    # acceleration: within 1e-9 of its range (the edge CA filter is ill-conditioned:
    # R_e = (0.02Δ)² ≈ 8e-11 rad² against P_αα ≈ 1e3, so roundoff shows at ~1e-11 of the range)
    assert np.array_equal(np.isnan(fast.acceleration), np.isnan(ref.acceleration))
    ok = ~np.isnan(ref.acceleration)
    if ok.any():
        scale = max(1.0, float(np.max(np.abs(ref.acceleration[ok]))))
        assert np.max(np.abs(fast.acceleration[ok] - ref.acceleration[ok])) <= 1e-9 * scale


def test_fast_equals_filterpy_on_sine_with_reversals() -> None:
    tr = make_trace(sine(0.02, 3.0), 2.0)
    for name in ("kf_edge", "kf_ca"):
        a = replay(registry.make(name, spec_of(tr), {"impl": "fast"}), tr)
        b = replay(registry.make(name, spec_of(tr), {"impl": "filterpy"}), tr)
        np.testing.assert_allclose(a.velocity, b.velocity, rtol=0, atol=1e-9)


def test_steady_state_gain_is_the_limit_of_the_time_varying_filter() -> None:
    spec = EncoderSpec()
    ss = SteadyStateCA(spec)
    tv = registry.make("kf_ca", spec)
    tr = make_trace(sine(0.5, 1.0), 3.0)
    replay(tv, tr)
    from hapticbox.target.estimation.kalman import principled_model

    K = steady_state_gain(principled_model(3, spec, 20.0))
    assert ss.gain == pytest.approx(K)
    # time-varying filter reaches the same estimates once its gain has converged
    a = replay(SteadyStateCA(spec), tr)
    b = replay(registry.make("kf_ca", spec), tr)
    assert np.max(np.abs(a.velocity[2000:] - b.velocity[2000:])) < 1e-6
    # but not during the transient
    assert np.max(np.abs(a.velocity[:50] - b.velocity[:50])) > 1e-3


def test_principled_beats_thesis_and_lpp() -> None:
    from estimation_synth import velocity_rms

    for tr in (make_trace(LOW_SPEED, 2.0), make_trace(HIGH_SPEED, 1.0)):
        lpp = velocity_rms("lpp", tr)
        thesis = velocity_rms("kf_ca_thesis", tr)
        principled = velocity_rms("kf_ca", tr)
        edge = velocity_rms("kf_edge", tr)
        assert principled < thesis < lpp
        assert edge < principled / 5


def test_edge_kalman_bounds_itself_at_standstill() -> None:
    tr = make_trace(move_then_stop(0.3, 0.5), 1.5)
    for model in ("ca", "cv"):
        out = replay(registry.make("kf_edge", spec_of(tr), {"model": model}), tr)
        assert abs(out.velocity[490] - 0.3) < 1e-3
        # bounded by the count: never drifts more than a couple of counts from the knob
        assert tr.theta_true is not None
        assert np.max(np.abs(out.position[500:] - tr.theta_true[500:])) < 2.5 * tr.step
        # after the timeout (0.2 s) it coasts on the count: velocity decays to 0
        assert np.max(np.abs(out.velocity[800:])) < 1e-6


def test_edge_kalman_uses_the_edge_position_convention() -> None:
    """A single edge into count 1 (moving up) is at θ = 0.5Δ, into -1 (down) at -0.5Δ."""
    spec = EncoderSpec()
    for direction in (1, -1):
        est = registry.make("kf_edge", spec, {"model": "cv", "edge_noise": 1e-4})
        r = DeviceReading()
        r.t, r.count, r.edge_count = 0.0, 0, 0
        est.update(r)
        r.t, r.count, r.edge_count, r.edge_ticks = T, direction, direction, int(0.5e-3 * spec.timebase_hz)
        est.update(r)
        # the filter predicted back from T to the edge; at the edge it sat on 0.5Δ·direction
        assert est.core.state(0) - est.core.state(1) * 0.5e-3 == pytest.approx(
            0.5 * spec.step * direction, abs=1e-3 * spec.step
        )


def test_truncation_matches_the_truncated_gaussian() -> None:
    from hapticbox.target.estimation.kalman import Truncation

    t = Truncation()
    # symmetric truncation to ±1σ: mean unchanged, variance 0.2911σ² (tables of the truncated normal)
    assert t.apply(0.0, 1.0, -1.0, 1.0)
    assert t.z == pytest.approx(0.0)
    assert t.r / (1.0 + t.r) == pytest.approx(0.29112, abs=1e-4)  # posterior variance of the update
    # half-line [0, ∞): mean sqrt(2/π), variance 1 − 2/π
    assert t.apply(0.0, 1.0, 0.0, 1e9)
    k = 1.0 / (1.0 + t.r)
    assert t.z * k == pytest.approx(np.sqrt(2 / np.pi), rel=1e-9)
    assert t.r * k == pytest.approx(1 - 2 / np.pi, rel=1e-9)
    # entirely outside: project on the bound
    assert t.apply(50.0, 1.0, -1.0, 1.0)
    assert (t.z, t.r) == (1.0, 0.0)
    assert t.apply(-50.0, 1.0, -1.0, 1.0)
    assert (t.z, t.r) == (-1.0, 0.0)
    # far inside, or no variance: nothing to do, and z, r are left alone
    t.z = t.r = -123.0
    assert not t.apply(0.0, 1e-6, -1.0, 1.0)
    assert not t.apply(0.0, 0.0, -1.0, 1.0)
    assert (t.z, t.r) == (-123.0, -123.0)


@pytest.mark.parametrize(("mu", "var", "lo", "hi"), [(1.3, 0.04, 0.0, 1.0), (-0.2, 0.5, 0.0, 1.0)])
def test_truncation_is_the_moments_of_scipys_truncated_normal(
    mu: float, var: float, lo: float, hi: float
) -> None:
    """An independent reference: the update (z, r) must give truncnorm's mean and variance."""
    from hapticbox.target.estimation.kalman import Truncation
    from scipy.stats import truncnorm

    sd = float(np.sqrt(var))
    ref = truncnorm((lo - mu) / sd, (hi - mu) / sd, loc=mu, scale=sd)
    t = Truncation()
    assert t.apply(mu, var, lo, hi)
    gain = var / (var + t.r)  # the scalar Kalman update with measurement z and noise r
    assert mu + gain * (t.z - mu) == pytest.approx(float(ref.mean()), rel=1e-9)
    assert (1.0 - gain) * var == pytest.approx(float(ref.var()), rel=1e-7)


@pytest.mark.parametrize("dim", [2, 3])
def test_start3_is_start_from_three_scalars(dim: int) -> None:
    from hapticbox.target.estimation.kalman import FilterpyCore, edge_model
    from hapticbox.target.estimation.kalman_fast import PlainCore

    model = edge_model(dim, EncoderSpec(), 0.5)
    for core_type in (PlainCore, FilterpyCore):
        a, b = core_type(model, 1e3), core_type(model, 1e3)
        a.predict_dt(1e-3)  # start overwrites whatever was there
        a.start([0.25, -3.0, 7.0])
        b.start3(0.25, -3.0, 7.0)
        for i in range(dim):
            assert a.state(i) == b.state(i)
            for j in range(dim):
                assert a.covariance(i, j) == b.covariance(i, j)
        assert b.state(0) == 0.25
        assert b.state(1) == -3.0
        if dim == 3:
            assert b.state(2) == 7.0


@pytest.mark.parametrize("omega", [0.03, 0.1])
def test_edge_kalman_cv_does_not_oscillate_at_low_speed(omega: float) -> None:
    """Edges 5–15 ms apart: the cell constraint (not a projection on the bound) keeps ω exact."""
    from estimation_synth import constant_velocity

    tr = make_trace(constant_velocity(omega), 2.0)
    out = replay(registry.make("kf_edge", spec_of(tr), {"model": "cv"}), tr)
    assert np.sqrt(np.mean((out.velocity[500:] - omega) ** 2)) < 1e-3 * omega


@pytest.mark.parametrize("model", ["ca", "cv"])
def test_edge_kalman_is_exactly_zero_within_timeout_of_the_last_edge(model: str) -> None:
    tr = make_trace(move_then_stop(0.3, 0.5), 1.5)
    out = replay(registry.make("kf_edge", spec_of(tr), {"model": model}), tr)
    assert tr.edge_time is not None
    last_edge = float(np.nanmax(tr.edge_time))
    after = tr.t >= last_edge + 0.2 + 1e-3
    assert np.all(out.velocity[after] == 0.0)
    assert tr.theta_true is not None
    assert np.max(np.abs(out.position[after] - tr.theta_true[after])) <= tr.step


@pytest.mark.parametrize("omega", [0.01, 0.05])
def test_fast_equals_filterpy_when_the_cell_constraint_acts(omega: float) -> None:
    from estimation_synth import constant_velocity

    tr = make_trace(constant_velocity(omega), 1.5)
    for model in ("ca", "cv"):
        a = replay(registry.make("kf_edge", spec_of(tr), {"model": model, "impl": "fast"}), tr)
        b = replay(registry.make("kf_edge", spec_of(tr), {"model": model, "impl": "filterpy"}), tr)
        np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.velocity, b.velocity, rtol=0, atol=1e-9)
