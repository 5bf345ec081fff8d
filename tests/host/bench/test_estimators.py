"""Bench metrics on synthetic data with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hapticbox.host.bench import estimators as be

T = 1e-3


def _sine(n: int = 3000) -> np.ndarray:
    t = np.arange(n) * T
    return np.sin(2 * np.pi * 2.0 * t) + 0.3 * np.sin(2 * np.pi * 7.0 * t)


@pytest.mark.parametrize("shift", [0, 3, 7, -2])
def test_a_known_shift_gives_that_lag(shift: int) -> None:
    truth = _sine()
    est = np.roll(truth, shift)  # est[k] = truth[k - shift]
    mask = np.zeros(len(truth), dtype=bool)
    mask[100:-100] = True
    assert be.best_lag(est, truth, mask, T) == pytest.approx(shift * T, abs=0.02 * T)


def test_a_fractional_delay_is_refined_between_ticks() -> None:
    t = np.arange(4000) * T
    truth = np.sin(2 * np.pi * 1.5 * t)
    est = np.sin(2 * np.pi * 1.5 * (t - 2.5e-3))
    assert be.best_lag(est, truth, None, T) == pytest.approx(2.5e-3, abs=0.1e-3)


def test_zero_estimate_has_the_rms_of_the_truth() -> None:
    truth = _sine()
    assert be.rms_error(np.zeros_like(truth), truth) == pytest.approx(float(np.sqrt(np.mean(truth**2))))


def test_rms_over_a_mask_and_nan_estimates() -> None:
    truth = np.array([0.0, 1.0, 2.0, 3.0])
    est = np.array([0.0, 2.0, 2.0, math.nan])
    assert be.rms_error(est, truth, np.array([True, True, False, False])) == pytest.approx(math.sqrt(0.5))
    assert math.isnan(be.rms_error(est, truth))


def test_classify_by_truth_and_regions_layout() -> None:
    t = np.array([0.5, 2.0, 3.0, 5.5, 7.0, 8.0, 12.0, 17.0])
    w = np.array([0.0, 0.1, 0.0005, 0.002, 5.0, 0.05, 0.2, -3.0])
    got = be.classify(t, w, "regions")
    S, L, H = be.STANDSTILL, be.LOW, be.HIGH
    assert got.tolist() == [S, L, S, L, H, H, L, H]
    # without the layout, 1 rad/s splits low from high
    got = be.classify(t, w, None)
    assert got.tolist() == [S, L, S, L, H, L, L, H]


def test_settle_time_after_a_stop() -> None:
    n = 1000
    still = np.zeros(n, dtype=bool)
    still[400:] = True  # truth stops at tick 400
    v = np.ones(n)
    v[430:] = 0.0  # estimate reaches zero 30 ticks later
    assert be.settle_time(v, still, T) == pytest.approx(30 * T)
    v[-1] = 1e-3  # never settles for good
    assert math.isnan(be.settle_time(v, still, T))


def test_runs() -> None:
    assert be.runs(np.array([0, 1, 1, 0, 1])) == [(1, 3), (4, 5)]


def test_unknown_estimator_is_refused() -> None:
    with pytest.raises(be.BenchError, match="nope"):
        be.select(["lpp", "nope"])
    assert be.select(None) == be.registry.names()
