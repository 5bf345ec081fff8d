"""The decay-based Z-width criterion: the envelope's decay rate, creep versus oscillation, the worst
of several excitations, and limits that do not move with the run length."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.host.zwidth import cases, criterion, limits, sweep
from hapticbox.target.batch.script import PiecewiseScript, ScriptSet

T = 1e-3


def _feed(omega: np.ndarray, end: float = 0.2) -> criterion.Metrics:
    """Metrics of velocity traces ``omega`` (ticks × runs), no torque, no trip."""
    ticks, n = omega.shape
    acc = criterion.Accumulator(n, ticks * T, T, 2.5, ends=end)
    zero = np.zeros(n)
    no = np.zeros(n, dtype=bool)
    for i in range(ticks):
        acc.observe((i + 1) * T, omega[i], zero, no)
    return acc.metrics()


@pytest.mark.parametrize("seconds", [2.0, 4.0])
def test_decay_rate_is_the_envelopes_exponent_whatever_the_run_length(seconds: float) -> None:
    t = np.arange(1, round(seconds / T) + 1)[:, None] * T
    rates = np.array([-1.5, -0.8, 0.0, 1.0])  # all above the log's floor over 4 s
    omega = 0.5 * np.exp(rates[None, :] * t) * np.sin(2 * np.pi * 40.0 * t)
    m = _feed(omega)
    np.testing.assert_allclose(m.decay_rate, rates, atol=0.15)
    np.testing.assert_array_equal(m.stable, [True, True, False, False])


def test_a_creep_that_never_reverses_is_not_an_oscillation() -> None:
    """A held knob dragged through a heavy damper: slow exponential creep with quantisation jitter,
    never reversing (stable); the same jitter about rest (a sub-count limit cycle) is unstable."""
    t = np.arange(1, 2001)[:, None] * T
    rng = np.random.default_rng(0)
    jitter = 0.03 * rng.uniform(-1.0, 1.0, size=(t.size, 1))
    creep = 0.2 * np.exp(-0.3 * t) + 0.05 + jitter  # ≥ 0.02 rad/s: no reversal
    ring = 0.1 * np.sign(np.sin(2 * np.pi * 60.0 * t))  # ±0.1 rad/s at 60 Hz about rest
    m = _feed(np.hstack([creep, ring]))
    assert (creep > 0).all()
    np.testing.assert_array_equal(m.at_rest, [True, False])
    np.testing.assert_array_equal(m.stable, [True, False])
    assert m.tail_rms[0] > 0.05  # the old rule 3 (tail RMS ≥ 0.05 rad/s) would have called it unstable


def test_the_worst_excitation_decides() -> None:
    """k = 100 N·m/rad, firm hand: stable after the flick (friction holds the knob), not after the
    hard push (≈ 1 N·m); the cell is unstable and reports the hard push."""
    cells = {"k": np.array([100.0]), "b": np.zeros(1), "I": np.zeros(1)}
    cfg = sweep.Config(mode="impedance", estimator="kf_ca_thesis", case="firm", seconds=1.0)
    flick = sweep.run(dataclasses.replace(cfg, excitation="flick"), cells, workers=1)
    every = sweep.run(cfg, cells, workers=1)
    assert bool(flick.stable[0])
    assert not bool(every.stable[0])
    names = [e.name for e in cfg.excitations()]
    assert names[int(every.metrics.excitation[0])] == "hard-push"


def test_excitations_and_their_refusals() -> None:
    firm = cases.get("firm")
    assert [e.name for e in firm.excitations()] == ["flick", "push", "hard-push"]
    released = cases.get("released")
    assert [e.release() for e in released.excitations()] == [0.15, 0.15, 0.5]
    assert firm.script().rows() == firm.excitation("flick").script().rows()  # the old flick, kept
    with pytest.raises(ParameterError, match=r"--excitation: 'deflect' is not an excitation of case 'firm'"):
        firm.excitation("deflect")
    a = released.excitation("flick").script()
    b = released.excitation("deflect").script()
    with pytest.raises(ValueError, match="grasp schedule"):
        ScriptSet([a, b], [0, 1])
    held = [PiecewiseScript([(0.0, 0.0, True), (0.1, x, True)]) for x in (0.1, 0.3)]
    s = ScriptSet(held, [1, 0, 1])
    th, om, g = s(0.05)
    np.testing.assert_allclose(th, [0.15, 0.05, 0.15])
    np.testing.assert_allclose(om, [3.0, 1.0, 3.0])
    assert g
    assert s(0.2) is s(0.3)  # held: the same intent object (the plant compares by identity first)


@pytest.mark.parametrize("axis", ["k", "I"])
def test_limits_do_not_move_with_the_run_length(axis: str) -> None:
    """Thesis configuration, firm hand, every excitation: k_max and I_max of 2, 3 and 4 s runs agree
    within one grid step (a small grid around the limits of BENCHMARKS.md)."""
    values = {"k": np.arange(40.0, 90.0, 10.0), "I": np.arange(0.003, 0.0046, 0.00025)}[axis]
    step = float(values[1] - values[0])
    found = []
    for seconds in (2.0, 3.0, 4.0):
        cfg = sweep.Config(mode="impedance", estimator="kf_ca_thesis", case="firm", seconds=seconds)
        z = np.zeros(values.size)
        cells = {"k": z.copy(), "b": z.copy(), "I": z.copy()}
        cells[axis] = values
        found.append(limits.limit_of(values, sweep.run(cfg, cells, workers=1).stable))
    assert all(np.isfinite(found))  # the boundary is inside the grid
    assert min(found) > values[0]
    assert max(found) - min(found) <= step + 1e-12, found
