"""One implementation of each law: a float (the tick) and an array (the sweep) give the same bits.

Every law of :mod:`hapticbox.target.control.laws`, the safety bounds of
:mod:`hapticbox.target.safety.limits`, the passivity controller and the
transducer filter are run on Python floats and on 1-element (and G-element)
arrays over the same inputs, NaN and infinities included; the results must be
identical bit for bit. The laws' values are checked against their textbook
formulas (and the admittance's ZOH against an independent integration), so a
law that is wrong the same way on both paths still fails.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hapticbox.target.control import laws
from hapticbox.target.control.passivity import PassivityController
from hapticbox.target.estimation.transducer import TransducerFilter
from hapticbox.target.safety import limits

SPECIAL = [0.0, -0.0, 1.5, -2.25, 1e-300, 3e8, math.inf, -math.inf, math.nan]


def _values(n: int, seed: int) -> list[float]:
    rng = np.random.default_rng(seed)
    return [*SPECIAL, *(float(v) for v in rng.normal(0.0, 3.0, n))]


def _same(a: float, b: float) -> bool:
    """Bit for bit, NaN equal to NaN (the sign of a zero counts)."""
    return (a != a and b != b) or (a == b and math.copysign(1.0, a) == math.copysign(1.0, b))


def _check_float_and_array(fn: Callable[..., object], args: list[tuple[float, ...]]) -> None:
    """fn on floats == fn on 1-element arrays == fn on one G-element array per argument."""
    on_floats = [fn(*a) for a in args]
    columns = [np.array(c) for c in zip(*args, strict=True)]
    on_array = np.asarray(fn(*columns), dtype=float)
    for a, f, g in zip(args, on_floats, on_array, strict=True):
        assert isinstance(f, (float, bool)), f"{fn.__name__}{a} gave {type(f).__name__}"
        one = np.asarray(fn(*(np.array([v]) for v in a)), dtype=float)
        assert one.shape == (1,)
        assert _same(float(f), float(one[0])), f"{fn.__name__}{a}: float {f!r}, 1-array {one[0]!r}"
        assert _same(float(f), float(g)), f"{fn.__name__}{a}: float {f!r}, G-array {g!r}"


def _grid(arity: int, seed: int) -> list[tuple[float, ...]]:
    rng = np.random.default_rng(seed)
    vals = _values(40, seed)
    return [tuple(float(rng.choice(vals)) for _ in range(arity)) for _ in range(400)]


def _first_order_velocity(x: float, tau: float, k: float, b: float) -> float:
    """b = 0 never reaches it (order 1 is b > 0); a float would raise ZeroDivisionError there."""
    return laws.first_order_velocity(x, tau, k, b)


@pytest.mark.parametrize(
    ("fn", "arity"),
    [
        (laws.impedance, 1),
        (lambda r, m: laws.force_feedback(r, m, -0.2), 2),
        (lambda I, b, k, th, om, al: laws.disk_reference(I, b, k, 0.1, th, om, al), 6),
        (laws.zoh2_position, 6),
        (laws.zoh2_velocity, 6),
        (laws.zoh1_position, 4),
        (_first_order_velocity, 4),
        (laws.static_position, 2),
        (lambda a, b, c, d: laws.pd(20.0, 0.2, a, b, c, d), 4),
        (laws.nan_to_zero, 1),
        (lambda x: laws.saturate(x, 2.5), 1),
        (lambda x: laws.minimum(x, 2.0), 1),
        (lambda c, a, b: laws.where(c > 0.0, a, b), 3),
        (lambda v: limits.velocity_trips(v, 30.0), 1),
        (limits.torque_nonfinite, 1),
        (lambda o, p: limits.rate_limited(o, p, 0.05, 2.5), 2),
        (lambda t: limits.volts(t, -0.25, 10.0), 1),
    ],
)
def test_a_kernel_gives_the_same_bits_on_a_float_and_on_an_array(
    fn: Callable[..., object], arity: int
) -> None:
    args = _grid(arity, seed=arity)
    if fn is _first_order_velocity:
        args = [a for a in args if a[3] != 0.0]
    with np.errstate(all="ignore"):  # inf − inf and 0·inf are part of the inputs
        _check_float_and_array(fn, args)


def test_the_laws_are_their_formulas() -> None:
    assert laws.impedance(0.75) == -0.75
    assert laws.force_feedback(1.0, 0.5, -0.2) == pytest.approx(-(1.0 - 0.2 * 0.5))
    assert laws.force_feedback(1.0, 1.0, 7.0) == -1.0  # τ_meas = τ_ref: the feedback term vanishes
    # I·θ̈ + b·θ̇ + k·(θ − θ₀); with I = 0 a NaN θ̈ does not enter
    assert laws.disk_reference(0.01, 0.5, 2.0, 0.1, 0.3, -1.0, 4.0) == pytest.approx(0.04 - 0.5 + 0.4)
    assert laws.disk_reference(0.0, 0.5, 2.0, 0.1, 0.3, -1.0, math.nan) == pytest.approx(-0.5 + 0.4)
    assert laws.pd(20.0, 0.2, 0.5, 0.4, 1.0, 3.0) == pytest.approx(20.0 * 0.1 + 0.2 * -2.0)
    assert laws.first_order_velocity(0.1, 1.0, 2.0, 4.0) == pytest.approx((1.0 - 0.2) / 4.0)
    # the primitives keep the sequential conditionals' NaN behaviour
    assert math.isnan(laws.minimum(math.nan, 1.0))
    assert math.isnan(laws.saturate(math.nan, 1.0))
    assert laws.saturate(-7.0, 2.5) == -2.5
    assert laws.nan_to_zero(math.nan) == 0.0
    assert limits.velocity_trips(math.nan, 30.0)
    assert limits.velocity_trips(-31.0, 30.0)
    assert not limits.velocity_trips(30.0, 30.0)
    assert limits.rate_limited(2.0, 0.0, 0.05, 2.5) == 0.05
    assert limits.rate_limited(0.0, 3.0, 0.05, 2.5) == 2.5  # from above a lowered limit: clipped
    assert limits.torque_limit(5.0, -0.25, 10.0) == 2.5
    assert limits.switch_rate(2.5, 1e-3, 0.05) == pytest.approx(0.05)
    assert limits.switch_rate(2.5, 1e-3, 0.0) == math.inf


def _integrate(I: float, b: float, k: float, T: float, x: float, v: float, tau: float) -> tuple[float, float]:
    """I·ẍ + b·ẋ + k·x = τ over T by RK4 in 20 000 steps (an independent reference)."""
    h = T / 20_000

    def f(x: float, v: float) -> tuple[float, float]:
        return v, (tau - b * v - k * x) / I

    for _ in range(20_000):
        a1, b1 = f(x, v)
        a2, b2 = f(x + h / 2 * a1, v + h / 2 * b1)
        a3, b3 = f(x + h / 2 * a2, v + h / 2 * b2)
        a4, b4 = f(x + h * a3, v + h * b3)
        x += h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        v += h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
    return x, v


def test_admittance_discretisation_is_exact_and_one_point_is_a_batch_point() -> None:
    T = 1e-3
    I = np.array([0.002, 0.0, 0.0, 0.0, 0.0, 1e-4])
    b = np.array([0.3, 0.5, 0.5, 0.0, 0.0, 0.0])
    k = np.array([40.0, 20.0, 0.0, 4.0, 0.0, 300.0])
    z = laws.discretise_admittance(I, b, k, T)
    np.testing.assert_array_equal(z.order, [2, 1, 1, 0, -1, 2])
    for i in range(I.size):  # the sequential mode's one-point call gives the batch point's bits
        one = laws.discretise_admittance(float(I[i]), float(b[i]), float(k[i]), T)
        for name in ("order", "p00", "p01", "p10", "p11", "g0", "g1"):
            assert getattr(one, name)[0] == getattr(z, name)[i], (i, name)
    x, v, tau = 0.01, -0.2, 0.3
    for i in (0, 5):  # order 2 against RK4
        xr, vr = _integrate(float(I[i]), float(b[i]), float(k[i]), T, x, v, tau)
        assert laws.zoh2_position(x, v, tau, z.p00[i], z.p01[i], z.g0[i]) == pytest.approx(xr, rel=1e-9)
        assert laws.zoh2_velocity(x, v, tau, z.p10[i], z.p11[i], z.g1[i]) == pytest.approx(vr, rel=1e-9)
    # order 1: x⁺ = e^{−kT/b}·x + (1 − e^{−kT/b})/k·τ, the float math.exp gives; k = 0: x + T/b·τ
    a = math.exp(-20.0 / 0.5 * T)
    assert z.p00[1] == a
    assert z.g0[1] == (1.0 - a) / 20.0
    assert z.p00[2] == 1.0
    assert z.g0[2] == T / 0.5
    assert z.g0[3] == 0.25  # order 0: τ/k


def _pc_run(port: str, as_array: bool, seed: int) -> list[tuple[float, float, float]]:
    rng = np.random.default_rng(seed)
    pc = PassivityController(1e-3, 0.5, 2 * math.pi / 14_222, port)
    count = 0
    out = []
    for n in range(400):
        count += int(rng.integers(-3, 4))
        tau = float(rng.normal(0.0, 0.5))
        meas = math.nan if n % 37 == 5 else float(rng.normal(0.0, 0.3))
        if as_array:
            t = pc.apply(np.array([tau]), np.array([float(count)]), np.array([meas]))  # type: ignore[arg-type]
            pc.written(np.array([0.9 * float(t[0])]))  # type: ignore[arg-type, index]
            out.append((float(t[0]), float(pc.energy[0]), float(pc.alpha[0])))  # type: ignore[index]
        else:
            t = pc.apply(tau, count, meas)
            pc.written(0.9 * t)
            out.append((t, pc.energy, pc.alpha))
    return out


@pytest.mark.parametrize("port", ["motor", "transducer"])
def test_the_passivity_controller_gives_the_same_bits_on_floats_and_arrays(port: str) -> None:
    floats = _pc_run(port, False, seed=3)
    arrays = _pc_run(port, True, seed=3)
    assert floats == arrays
    assert any(alpha > 0.0 for _, _, alpha in floats)  # the PC acted: the comparison can fail
    assert len({e for _, e, _ in floats}) > 100  # and the observer saw the port


def test_the_transducer_filter_gives_the_same_bits_on_floats_and_arrays() -> None:
    rng = np.random.default_rng(5)
    zs = rng.normal(0.2, 0.3, 300)
    f, g = TransducerFilter(), TransducerFilter()
    for z in zs:
        a = f.update(float(z))
        b = g.update(np.array([z, 2.0 * z]))  # type: ignore[arg-type]
        assert a == b[0]  # type: ignore[index]
        assert f.P == g.P  # one scalar P serves every point
        assert _same(f.gain, g.gain)
    assert f.gain < 0.1  # converged: the filter filtered
    # a NaN reading on a float restarts the filter at the next one (x = z/H, P = R/H²)
    f.update(math.nan)
    assert f.update(0.7) == 0.7
    assert f.P == f.R
