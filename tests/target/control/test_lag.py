"""The current-lag compensator (``controller.lag_compensation``): the lead, in the tick and the batch."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.host.zwidth import sweep, theory
from hapticbox.target.batch.loop import BatchLoop
from hapticbox.target.control.lag import LagCompensator
from hapticbox.target.loop.telemetry import INDEX
from hbox_bytecode import builds

LAG = 3e-4  # s, the simulated amplifier's current lag ([assumed], sim.plant.current_lag)


def bits(x: float) -> bytes:
    return struct.pack("<d", float(x))


def _lag(period: float, lag: float) -> tuple[float, float]:
    a = math.exp(-period / lag)
    return a, 1.0 - a


@pytest.mark.parametrize("rate", [1000.0, 10000.0])
def test_the_lag_delivers_the_command_one_period_later(rate: float) -> None:
    """A first-order lag driven by what the compensator writes reaches the command at the end of
    each period (deadbeat), where without it it reaches only (1 − a) of a step."""
    T = 1.0 / rate
    a, b = _lag(T, LAG)
    lc = LagCompensator(T, LAG)
    rng = np.random.default_rng(0)
    m = 0.0  # the true delivered torque
    err_on = err_off = 0.0
    m_off = 0.0
    for _ in range(2000):
        tau = float(rng.uniform(-1.0, 1.0))
        u = lc.apply(tau)
        lc.written(u)
        m = a * m + b * u
        err_on = max(err_on, abs(m - tau))
        m_off = a * m_off + b * tau
        err_off = max(err_off, abs(m_off - tau))
    assert err_on < 1e-9
    assert err_off > 0.05  # the lag is there: the comparison can fail


def test_the_model_follows_what_was_written_not_what_was_asked() -> None:
    """Saturated writes (and zeros while stopped): the model tracks the true lag's output."""
    T = 1e-4
    a, b = _lag(T, LAG)
    lc = LagCompensator(T, LAG)
    m = 0.0
    for n in range(500):
        u = lc.apply(2.0 if (n // 50) % 2 else -2.0)
        w = max(-2.5, min(2.5, u)) if n < 400 else 0.0  # the safety layer: the limit, then a stop
        lc.written(w)
        m = a * m + b * w
        assert lc.m == pytest.approx(m, abs=1e-12)
    assert abs(lc.m) < 1e-6  # after the stop the model decays with the amplifier


def test_the_lead_is_the_filter_it_says_it_is() -> None:
    """Unsaturated, u = (τ(n) − a·τ(n−1))/(1 − a): L(z) = (1 − a·z⁻¹)/(1 − a), and response() is it."""
    T = 1e-4
    a, b = _lag(T, LAG)
    lc = LagCompensator(T, LAG)
    taus = np.sin(2 * np.pi * 700.0 * T * np.arange(400))
    out = []
    for t in taus:
        u = lc.apply(float(t))
        lc.written(u)
        out.append(u)
    want = (taus - a * np.concatenate([[0.0], taus[:-1]])) / b
    np.testing.assert_allclose(out, want, atol=1e-12)
    w = np.array([0.0, math.pi / T])
    L = lc.response(w)
    assert L[0] == pytest.approx(1.0)
    assert L[1] == pytest.approx((1 + a) / (1 - a))


def test_floats_and_arrays_give_the_same_bits() -> None:
    rng = np.random.default_rng(4)
    f, g = LagCompensator(1e-4, LAG), LagCompensator(1e-4, LAG)
    for _ in range(300):
        tau = float(rng.normal())
        u = f.apply(tau)
        v = g.apply(np.array([tau, -tau]))
        assert bits(u) == bits(v[0])
        w = max(-1.0, min(1.0, u))
        f.written(w)
        g.written(np.array([w, -w]))
        assert bits(f.m) == bits(g.m[0])


def test_carry_over_starts_from_the_delivered_torque() -> None:
    old = LagCompensator(1e-4, LAG)
    old.written(1.0)
    new = LagCompensator(1e-4, LAG)
    new.carry_over(old, 0.3)
    assert new.m == old.m
    new.carry_over(None, 0.3)  # the old set had none: the amplifier holds the last written torque
    assert new.m == 0.3
    assert new.apply(0.3) == pytest.approx(0.3)  # no bump: holding what it delivers
    new.reset()
    assert new.m == 0.0


@pytest.mark.parametrize("bad", [0.0, -1e-4, math.nan, math.inf])
def test_a_lag_that_is_no_time_is_refused(bad: float) -> None:
    with pytest.raises(ParameterError, match=r"controller\.lag_compensation"):
        LagCompensator(1e-3, bad)


@pytest.mark.parametrize("bad", [-1e-4, 0.5])
def test_the_set_refuses_a_negative_or_absurd_lag(bad: float) -> None:
    with pytest.raises(ParameterError, match=r"controller\.lag_compensation"):
        ParameterSet.default().with_values({"controller.lag_compensation": bad})


def test_off_by_default() -> None:
    assert ParameterSet.default().controller.lag_compensation == 0.0
    assert BatchLoop(ParameterSet.default().with_values({"safety.watchdog": False}), 1).lag is None


@pytest.mark.parametrize("fn", [LagCompensator.apply, LagCompensator.written, LagCompensator.reset])
def test_on_the_tick_it_builds_nothing(fn: object) -> None:
    code = fn.__code__  # type: ignore[attr-defined]
    assert builds(code) == []


@pytest.mark.parametrize("mode", ["impedance", "impedance-ff"])
def test_batch_follows_the_sequential_loop_with_the_lead(mode: str) -> None:
    """10 kHz, a stiff spring, the lead on: written torque tick by tick in the tick and the batch,
    and the lead acts (the written torque differs from the mode's without it)."""
    cfg = sweep.Config(
        mode=mode,
        estimator="kf_ca_thesis",
        seconds=0.3,
        rate=10000.0,
        overrides={"controller.lag_compensation": LAG},
    )
    cell = {"k": 60.0, "b": 0.5, "I": 0.0}
    _, rows = sweep.run_sequential(cfg, cell, record=True)
    assert rows is not None
    case = cfg.operator()
    kw = {
        "stiffness": cell["k"],
        "damping": cell["b"],
        "inertia": cell["I"],
        "hand_inertia": case.hand_inertia,
        "grasp_damping": case.grasp_damping,
        "grasp_stiffness": case.grasp_stiffness,
        "script": case.script(),
        "record": ("tau_out", "tau_cmd"),
    }
    loop = BatchLoop(cfg.pset(), 1, **kw)  # type: ignore[arg-type]
    loop.run(rows.shape[0])
    tr = loop.traces()
    np.testing.assert_allclose(tr["tau_out"][:, 0], rows[:, INDEX["tau_out"]], atol=1e-9)
    off = BatchLoop(cfg.pset().with_values({"controller.lag_compensation": 0.0}), 1, **kw)  # type: ignore[arg-type]
    off.run(rows.shape[0])
    assert np.abs(off.traces()["tau_out"][:, 0] - tr["tau_out"][:, 0]).max() > 1e-3


def test_the_lead_raises_the_stiffness_limit_at_10_khz_as_the_model_says() -> None:
    """Friction-free plant, 10 kHz, thesis filter, firm hand: the model with the lead puts k_max far
    above the model without it; a spring at 1.2× the uncompensated model's k_max grows without the
    lead and decays with it, and one at 1.2× the compensated model's grows with it."""
    base = sweep.Config(
        mode="impedance", estimator="kf_ca_thesis", overrides=dict(theory.FRICTION_FREE), rate=10000.0
    )
    lead = sweep.Config(
        mode="impedance",
        estimator="kf_ca_thesis",
        overrides={**theory.FRICTION_FREE, "controller.lag_compensation": LAG},
        rate=10000.0,
    )
    k_off = theory.model_limits(base).k_max
    k_on = theory.model_limits(lead).k_max
    assert k_on > 1.5 * k_off
    z = np.zeros(2)
    cells = {"k": np.array([1.2 * k_off, 1.2 * k_on]), "b": z, "I": z}
    g_off, _ = theory.growth(base, {**cells, "k": cells["k"][:1], "b": z[:1], "I": z[:1]}, seconds=2.0)
    g_on, _ = theory.growth(lead, cells, seconds=2.0)
    assert g_off[0] > 1.0  # without the lead 1.2 × k_off grows
    assert g_on[0] < 1.0  # with it, the same spring decays
    assert g_on[1] > 1.0  # and the compensated model's own boundary holds too
