"""The synthetic-trace helper itself: quantization and edge times are exact."""

from __future__ import annotations

import math

import numpy as np
from estimation_synth import HIGH_SPEED, constant_velocity, make_trace, sine
from hapticbox.target.estimation.base import EncoderSpec


def test_counts_are_floor_of_theta_plus_phase() -> None:
    tr = make_trace(sine(0.3, 1.0), 1.0)
    assert tr.theta_true is not None
    np.testing.assert_array_equal(tr.count, np.floor(tr.theta_true / tr.step + 0.5).astype(np.int64))
    assert tr.count[0] == 0


def test_edge_times_match_analytic_crossings_at_constant_velocity() -> None:
    spec = EncoderSpec()
    w = 0.7
    tr = make_trace(constant_velocity(w), 0.2, spec)
    assert tr.edge_time is not None
    assert tr.edge_count is not None
    ok = np.isfinite(tr.edge_time)
    # moving up into c: θ = (c − 0.5)Δ at t = (c − 0.5)Δ/ω, latched at the next 80 MHz tick
    exact = (tr.edge_count[ok] - 0.5) * spec.step / w
    err = tr.edge_time[ok] - exact
    assert np.all(err >= -1e-12)
    assert np.all(err <= 1.0 / spec.timebase_hz + 1e-12)
    np.testing.assert_array_equal(tr.edge_count, tr.count)
    assert np.all(tr.edge_time[ok] <= tr.t[ok] + 1e-12)


def test_edges_of_downward_motion_and_reversal() -> None:
    spec = EncoderSpec()
    tr = make_trace(HIGH_SPEED, 0.5, spec)
    assert tr.edge_time is not None
    assert tr.theta_true is not None
    ticks = tr.edge_ticks()
    # every new edge lies in (t_{k-1}, t_k]
    new = np.nonzero(np.diff(ticks) != 0)[0] + 1
    et = ticks[new] / spec.timebase_hz
    assert np.all(et <= tr.t[new] + 1e-12)
    assert np.all(et > tr.t[new - 1] - 1e-12)
    moving_down = tr.count[new] < tr.count[new - 1]
    assert moving_down.any()
    bound = np.where(moving_down, tr.count[new] + 0.5, tr.count[new] - 0.5) * spec.step
    theta_at_edge = HIGH_SPEED.theta(et)
    assert np.max(np.abs(theta_at_edge - bound)) < 20 * 2 * math.pi * 1.0 * 2.0 / spec.timebase_hz
