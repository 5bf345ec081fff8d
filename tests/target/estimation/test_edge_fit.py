"""edge_fit: polynomial least squares on time-stamped edges (exact synthetic traces)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from estimation_synth import Motion, constant_velocity, make_trace, move_then_stop, sine
from hapticbox.common.errors import EstimatorError
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.edge_fit import EdgeFit
from hapticbox.target.estimation.replay import readings, replay, spec_of


def _accelerating(v0: float, a: float, theta0: float = 0.003) -> Motion:
    return Motion(
        theta=lambda t: theta0 + v0 * t + 0.5 * a * t * t,
        omega=lambda t: v0 + a * t,
        alpha=lambda t: np.full_like(t, a),
        label=f"{v0:g} rad/s + {a:g} rad/s²",
    )


def _start_from_rest(a: float, t0: float) -> Motion:
    """At rest at θ = 0 (the centre of count 0) until t0, then uniform acceleration a."""
    return Motion(
        theta=lambda t: 0.5 * a * np.maximum(t - t0, 0.0) ** 2,
        omega=lambda t: a * np.maximum(t - t0, 0.0),
        alpha=lambda t: np.where(t >= t0, a, 0.0),
        label=f"rest, then {a:g} rad/s² from {t0:g} s",
    )


@pytest.mark.parametrize("omega", [8.0, 1.0, 0.1, 0.03, -0.05, -3.0])
def test_constant_velocity_is_recovered_within_resolution(omega: float) -> None:
    tr = make_trace(constant_velocity(omega, 0.01), 1.0)
    out = replay(registry.make("edge_fit", spec_of(tr)), tr)
    err = out.velocity[300:] - omega
    # edges are exact to the 12.5 ns time stamp: |error| ≈ |ω|·12.5 ns/(edge spacing)
    assert np.max(np.abs(err)) < 1e-5 * max(1.0, abs(omega))
    assert np.max(np.abs(out.acceleration[300:])) < 3e-3 * max(1.0, abs(omega))
    assert tr.theta_true is not None
    assert np.max(np.abs(out.position[300:] - tr.theta_true[300:])) <= tr.step


@pytest.mark.parametrize(("v0", "a"), [(0.5, 2.0), (-4.0, 30.0), (0.2, -0.15)])
def test_constant_acceleration_is_recovered(v0: float, a: float) -> None:
    tr = make_trace(_accelerating(v0, a), 1.0)
    out = replay(registry.make("edge_fit", spec_of(tr)), tr)
    assert tr.omega_true is not None
    moving = np.abs(tr.omega_true) > 0.05  # leave out the reversal (if any): the knob "sticks" there
    sel = np.zeros(len(tr), dtype=bool)
    sel[300:] = True
    sel &= moving
    assert np.count_nonzero(sel) > 400
    assert np.max(np.abs(out.velocity[sel] - tr.omega_true[sel])) < 1e-4 * max(1.0, abs(a))
    assert np.max(np.abs(out.acceleration[sel] - a)) < 0.01 * max(1.0, abs(a))


def test_standstill_is_exactly_zero_after_the_timeout_and_never_drifts() -> None:
    timeout = 0.05
    tr = make_trace(move_then_stop(0.3, 0.5), 10.5)
    out = replay(registry.make("edge_fit", spec_of(tr), {"timeout": timeout}), tr)
    assert tr.edge_time is not None
    assert tr.theta_true is not None
    assert abs(out.velocity[480] - 0.3) < 1e-4
    last_edge = float(np.nanmax(tr.edge_time))
    after = tr.t >= last_edge + timeout
    assert np.all(out.velocity[after] == 0.0)
    assert np.all(out.acceleration[after] == 0.0)
    # 10 s at rest: the position is held, inside the right count, no drift
    held = out.position[after]
    assert np.all(held == held[0])
    assert abs(held[0] - tr.theta_true[-1]) < tr.step
    # before the timeout: never beyond the bound of "less than one step since the edge"
    between = (tr.t > last_edge) & ~after
    tau = tr.t[between] - last_edge
    assert np.all(np.abs(out.velocity[between]) <= 2 * tr.step / tau + 1e-12)


def test_a_stopping_fit_goes_to_rest_before_the_timeout() -> None:
    # a decelerating knob that stops: the fit reaches zero velocity, the estimate rests at once
    tr = make_trace(sine(0.02, 0.5), 2.0)  # stops (turns) at t = 0.5 s, 1.5 s
    est = registry.make("edge_fit", spec_of(tr), {"timeout": 1.0})
    out = replay(est, tr)
    assert tr.omega_true is not None
    k = int(np.argmin(np.abs(tr.t - 0.52)))  # 20 ms after the turn, well before the 1 s timeout
    assert out.velocity[k] == 0.0 or abs(out.velocity[k] - tr.omega_true[k]) < 0.01


def test_two_edges_from_rest_solve_uniform_acceleration() -> None:
    a = 5.0
    tr = make_trace(_start_from_rest(a, 0.2), 0.4)
    assert tr.edge_time is not None
    assert tr.omega_true is not None
    est = EdgeFit(spec_of(tr))
    out = replay(est, tr)
    before = tr.t < 0.2
    assert np.all(out.velocity[before] == 0.0)  # nothing moves before the first edge
    times = np.unique(tr.edge_time[np.isfinite(tr.edge_time)])
    after_second = tr.t >= times[1]
    # the rest position (count centre) is exact here, so two edges give α and t0 exactly
    sel = after_second & (tr.t < times[1] + 0.05)
    assert np.max(np.abs(out.velocity[sel] - tr.omega_true[sel])) < 1e-3
    assert np.max(np.abs(out.acceleration[sel] - a)) < 0.05


def _ramp_from_rest(j: float, t0: float) -> Motion:
    """At rest at θ = 0 until t0, then α rising at the jerk j (a stick-slip start: θ = j·τ³/6)."""
    return Motion(
        theta=lambda t: j * np.maximum(t - t0, 0.0) ** 3 / 6.0,
        omega=lambda t: 0.5 * j * np.maximum(t - t0, 0.0) ** 2,
        alpha=lambda t: j * np.maximum(t - t0, 0.0),
        label=f"rest, then jerk {j:g} rad/s³ from {t0:g} s",
    )


@pytest.mark.parametrize("j", [400.0, -3000.0])
def test_start_fit_follows_a_start_from_rest_from_the_third_edge(j: float) -> None:
    tr = make_trace(_ramp_from_rest(j, 0.2), 0.3)
    assert tr.edge_time is not None
    assert tr.omega_true is not None
    assert tr.alpha_true is not None
    times = np.unique(tr.edge_time[np.isfinite(tr.edge_time)])
    # from the 3rd to the 8th edge since the rest: the start fit's stretch
    sel = (tr.t >= times[2]) & (tr.t < times[7])
    assert np.count_nonzero(sel) >= 3
    errs = {}
    for anchor in (8, 0):
        est = registry.make("edge_fit", spec_of(tr), {"anchor_edges": anchor})
        stages = []
        vel = np.empty(len(tr))
        for k, r in enumerate(readings(tr)):
            vel[k] = est.update(r).velocity
            stages.append(est.internals()["start_fit"])
        errs[anchor] = np.max(np.abs(vel[sel] - tr.omega_true[sel]) / np.abs(tr.omega_true[sel]))
        assert (max(np.array(stages)[sel]) == 1.0) == (anchor > 0)
    # the rest position (count centre) is exact: the model is the motion, to the 12.5 ns stamps
    assert errs[8] < 1e-3
    # the free polynomial through the same 3–7 edges knows nothing of the rest
    assert errs[0] > 20 * errs[8]


def _stick_slip(seed: int) -> Motion:
    """Random clipped sines: rests at the clip levels, starts with a step in acceleration."""
    rng = np.random.default_rng(seed)
    amp = rng.uniform(0.005, 0.5, 3)
    freq = rng.uniform(0.3, 6.0, 3)
    phase = rng.uniform(0.0, 2 * math.pi, 3)
    clip = 0.7 * float(np.sum(amp))

    def theta(t: np.ndarray) -> np.ndarray:
        raw = np.sum(amp[:, None] * np.sin(2 * math.pi * freq[:, None] * t[None, :] + phase[:, None]), axis=0)
        out: np.ndarray = np.clip(raw, -clip, clip)
        return out

    return Motion(theta=theta, omega=lambda t: np.zeros_like(t), alpha=lambda t: np.zeros_like(t))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("anchor", [8, 0])
def test_stops_and_starts_never_give_a_non_finite_or_runaway_estimate(seed: int, anchor: int) -> None:
    tr = make_trace(_stick_slip(seed), 3.0)
    out = replay(registry.make("edge_fit", spec_of(tr), {"anchor_edges": anchor}), tr)
    assert np.all(np.isfinite(out.position))
    assert np.all(np.isfinite(out.velocity))
    assert np.all(np.isfinite(out.acceleration))
    assert tr.theta_true is not None
    # the position estimate is held inside the count cell: never a step or more off
    assert np.max(np.abs(out.position - tr.theta_true)) < tr.step
    # velocity: never far beyond the motion's peak (the clip stops the knob dead: a brief overshoot)
    peak = float(np.max(np.abs(np.diff(tr.theta_true)))) / tr.period
    assert np.max(np.abs(out.velocity)) <= 1.5 * peak


@pytest.mark.parametrize(("max_edges", "min_edges", "window"), [(16, 3, 0.05), (6, 2, 0.01), (32, 8, 0.2)])
def test_window_bounds_are_respected(max_edges: int, min_edges: int, window: float) -> None:
    tr = make_trace(sine(0.05, 0.5), 2.0)  # 0 … 0.16 rad/s: edges 3 ms … seconds apart
    est = registry.make(
        "edge_fit", spec_of(tr), {"max_edges": max_edges, "min_edges": min_edges, "window": window}
    )
    seen_min = False
    for r in readings(tr):
        est.update(r)
        i = est.internals()
        used = int(i["edges_used"])
        assert used <= max_edges
        if used > min_edges:
            assert i["window"] <= window + 1e-12
        seen_min = seen_min or used == min_edges
    assert seen_min


def test_update_allocates_no_new_buffers() -> None:
    tr = make_trace(sine(1.0, 2.0), 0.3)
    est = EdgeFit(spec_of(tr))
    ring = (est._ts, est._ps, est._A, est._c)
    first = None
    for r in readings(tr):
        e = est.update(r)
        first = first or e
        assert e is first
    for now, before in zip((est._ts, est._ps, est._A, est._c), ring, strict=True):
        assert now is before


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"order": 4}, r"^estimator\.order: 4 is out of range: must be an integer >= 1 and <= 3"),
        ({"order": 1.5}, r"^estimator\.order: 1\.5 is not an integer"),
        ({"max_edges": 2}, r"^estimator\.max_edges: 2 is out of range"),
        ({"min_edges": 1}, r"^estimator\.min_edges: 1 is out of range"),
        (
            {"min_edges": 20, "max_edges": 10},
            r"^estimator\.min_edges: 20 is not allowed: must be <= max_edges",
        ),
        ({"window": 0.0}, r"^estimator\.window: 0\.0 is out of range: must be a finite number > 0"),
        ({"tolerance": math.nan}, r"^estimator\.tolerance: nan is not finite"),
        ({"timeout": -1.0}, r"^estimator\.timeout: -1\.0 is out of range"),
        ({"learn_breakaway": 1}, r"^estimator\.learn_breakaway: 1 is not allowed: must be true or false"),
        ({"q": 1.0}, r"^estimator\.q: 1\.0 is not a setting of 'edge_fit'"),
    ],
)
def test_bad_settings_are_rejected(settings: dict[str, object], match: str) -> None:
    with pytest.raises(EstimatorError, match=match):
        registry.make("edge_fit", None, settings)  # type: ignore[arg-type]
