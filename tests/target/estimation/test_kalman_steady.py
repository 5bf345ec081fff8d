"""The steady-state Kalman gain K∞ from the DARE (kf_cv_ss, kf_ca_ss): accurate, and refused clearly."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hapticbox.common.errors import EstimatorError
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.base import EncoderSpec
from hapticbox.target.estimation.kalman import (
    PRINCIPLED_Q_CA,
    PRINCIPLED_Q_CV,
    KinematicModel,
    principled_model,
)
from hapticbox.target.estimation.kalman_fast import steady_state_gain

LD = np.longdouble


def _fixed_point_gain(model: KinematicModel, K0: list[float]) -> list[float]:
    """K of the Riccati recursion's fixed point in 80-bit extended precision.

    The recursion P⁻ ← Φ(P⁻ − K H P⁻)Φᵀ + Q from P0, run to its fixed point (it converges
    for a detectable, stabilisable model), in long double so that its own rounding is ≈ 1e-19.
    """
    F, H, Q = model.F.astype(LD), model.H.astype(LD), model.Q.astype(LD)
    R = LD(model.R[0, 0])
    P = model.P0.astype(LD)
    K = np.zeros((model.dim, 1), dtype=LD)
    for _ in range(200_000):
        Pp = F @ P @ F.T + Q
        K_new = Pp @ H.T / ((H @ Pp @ H.T)[0, 0] + R)
        P = Pp - K_new @ H @ Pp
        if np.all(np.abs(K_new - K) <= LD(1e-17) * np.abs(K_new)):
            break
        K = K_new
    else:
        raise AssertionError(f"the reference recursion did not converge (K0 = {K0})")
    return [float(k) for k in K_new[:, 0]]


CASES = [
    # (dim, counts per rev, period s, q): the registry defaults on the Haptic Box, and the extremes
    (2, 14222.22222222222, 1e-3, PRINCIPLED_Q_CV),
    (3, 14222.22222222222, 1e-3, PRINCIPLED_Q_CA),
    (3, 142222.22222222222, 1e-3, 1e5),  # where the DARE in rad loses ≈ 1e-8 of K∞
    (3, 142222.22222222222, 4e-3, 1e5),
    (3, 14222.22222222222, 1e-4, 0.01),  # slow: ≈ 1000 steps of the recursion
    (2, 2000.0, 1e-3, 1.0),
]


@pytest.mark.parametrize(("dim", "cpr", "period", "q"), CASES)
def test_the_gain_is_the_riccati_fixed_point(dim: int, cpr: float, period: float, q: float) -> None:
    model = principled_model(dim, EncoderSpec(counts_per_rev=cpr, period=period), q)
    K = steady_state_gain(model)
    ref = _fixed_point_gain(model, K)
    rel = max(abs(a - b) / abs(b) for a, b in zip(K, ref, strict=True))
    assert rel < 1e-11, f"K∞ = {K} is {rel:.1e} off the fixed point {ref}"


def test_the_registered_filters_use_it() -> None:
    spec = EncoderSpec()
    for name, dim, q in (("kf_cv_ss", 2, PRINCIPLED_Q_CV), ("kf_ca_ss", 3, PRINCIPLED_Q_CA)):
        est = registry.make(name, spec)
        assert list(est.internals().values()) == steady_state_gain(principled_model(dim, spec, q))


def _alpha_beta(q: float, T: float, r: float) -> list[float]:
    """The CV filter's K∞ in closed form (Kalata 1984, the steady-state α–β filter), 60 digits.

    For piecewise-constant white acceleration of variance q over each period T (filterpy's
    ``Q_discrete_white_noise``) and position noise of variance r, the tracking index
    λ = √q·T²/√r gives α = −(λ² + 8λ − (λ + 4)√(λ² + 8λ))/8, β = (λ² + 4λ − λ√(λ² + 8λ))/4,
    K∞ = [α, β/T].
    """
    from decimal import Decimal, localcontext

    with localcontext() as ctx:
        ctx.prec = 60
        lam = Decimal(q).sqrt() * Decimal(T) ** 2 / Decimal(r).sqrt()
        root = (lam * lam + 8 * lam).sqrt()
        alpha = -(lam * lam + 8 * lam - (lam + 4) * root) / 8
        beta = (lam * lam + 4 * lam - lam * root) / 4
        return [float(alpha), float(beta / Decimal(T))]


@pytest.mark.parametrize("period", [1e-3, 1e-4, 4e-3])
@pytest.mark.parametrize("q", [1e-3, 1.0, PRINCIPLED_Q_CV, 1e8, 1e12])
def test_the_cv_gain_is_the_alpha_beta_filter(q: float, period: float) -> None:
    model = principled_model(2, EncoderSpec(period=period), q)
    K = steady_state_gain(model)
    ref = _alpha_beta(q, period, float(model.R[0, 0]))
    rel = max(abs(a - b) / abs(b) for a, b in zip(K, ref, strict=True))
    assert rel < 1e-11, f"K∞ = {K} is {rel:.1e} off the α–β filter {ref}"


@pytest.mark.parametrize(
    ("q", "period", "tol"), [(1e-18, 1e-4, 1e-4), (1e-30, 1e-3, 1e-2), (1e-30, 1e-4, 1e-4)]
)
def test_a_very_slow_filter_is_solved_without_iterating(q: float, period: float, tol: float) -> None:
    """A memory of ~10⁵–10⁹ ticks (|λ| → 1): the recursion would need that many steps; the DARE
    gives the gain at once, stable, to the looser accuracy the docstring states (at 1e-30 and
    0.1 ms the scaled pencil is too ill-conditioned for the solver: the unscaled one is used)."""
    model = principled_model(2, EncoderSpec(period=period), q)
    K = steady_state_gain(model)
    ref = _alpha_beta(q, period, float(model.R[0, 0]))
    assert max(abs(a - b) / abs(b) for a, b in zip(K, ref, strict=True)) < tol
    closed = model.F @ (np.eye(2) - np.outer(K, model.H[0]))
    assert float(np.max(np.abs(np.linalg.eigvals(closed)))) < 1.0


def test_a_q_too_small_is_refused_naming_the_estimator_and_setting() -> None:
    with pytest.raises(EstimatorError) as info:
        registry.make("kf_ca_ss", EncoderSpec(), {"q": 1e-300})
    assert info.value.errors[0][0] == "estimator.q"
    msg = str(info.value)
    assert "kf_ca_ss" in msg
    assert "1e-300" in msg
    assert "no steady-state gain" in msg


def test_an_undetectable_pair_is_refused() -> None:
    """Velocity alone (H = [0, 1]) cannot see the position: no stabilising DARE solution."""
    model = principled_model(2, EncoderSpec(), PRINCIPLED_Q_CV)
    with pytest.raises(np.linalg.LinAlgError):
        steady_state_gain(replace(model, H=np.array([[0.0, 1.0]])))


def test_a_vector_measurement_is_refused() -> None:
    model = principled_model(2, EncoderSpec(), PRINCIPLED_Q_CV)
    with pytest.raises(np.linalg.LinAlgError, match="scalar"):
        steady_state_gain(replace(model, H=np.eye(2), R=np.eye(2)))
