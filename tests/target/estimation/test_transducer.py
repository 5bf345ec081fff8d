"""The transducer's scalar Kalman filter (thesis sec. 6.3)."""

from __future__ import annotations

import numpy as np
import pytest
from hapticbox.common import constants as C
from hapticbox.common.errors import EstimatorError
from hapticbox.target.estimation.transducer import TransducerFilter


def test_defaults_are_the_thesis_values() -> None:
    f = TransducerFilter()
    assert (f.Q, f.R, f.H) == (C.TRANSDUCER_KF_Q, C.TRANSDUCER_KF_R, 1.0) == (0.0005, 0.1, 1.0)


def test_recursion_and_steady_state_gain() -> None:
    f = TransducerFilter()
    assert f.update(1.0) == 1.0
    p = 0.1 + 0.0005
    k = p / (p + 0.1)
    assert f.update(0.0) == pytest.approx(1.0 - k)
    for _ in range(2000):
        f.update(0.0)
    # scalar Riccati fixed point: P⁻ = P + Q, K = P⁻/(P⁻ + R), P = (1 − K)P⁻
    q, r = 0.0005, 0.1
    pp = (q + np.sqrt(q * q + 4 * q * r)) / 2
    assert f.internals()["gain"] == pytest.approx(pp / (pp + r), rel=1e-9)


def test_filters_noise_and_follows_a_step() -> None:
    rng = np.random.default_rng(0)
    z = np.where(np.arange(3000) < 1000, 0.0, 1.0) + rng.normal(0, 0.02, 3000)
    f = TransducerFilter()
    y = np.array([f.update(float(v)) for v in z])
    assert np.std(y[500:1000]) < 0.3 * 0.02
    assert abs(y[-1] - 1.0) < 0.01
    f.reset()
    assert f.update(5.0) == 5.0


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(EstimatorError, match=r"^estimator\.r: 0\.0 is not allowed"):
        TransducerFilter(r=0.0)
