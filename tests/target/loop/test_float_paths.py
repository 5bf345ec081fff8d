"""The tick's float paths compute what the shared (float-or-array) code computes, bit for bit.

The tick runs :meth:`LimitCycle.observe1`, :meth:`PassivityController.apply1` and
:meth:`TransducerFilter.update1` in place of the elementwise versions the batch loop shares
(benchmarks/tick/: a call to a primitive costs more than the test it makes). Here both run
side by side on random inputs that hit every branch: the thresholds, reversals within,
exactly at and beyond the gap, saturation (exactly at its time too), NaN readings, a knob at
rest; every output and every state is
compared bit for bit (NaN equal to NaN, the sign of a zero counted).
"""

from __future__ import annotations

import math
import random
import struct

import pytest
from hapticbox.common.telemetry import Fault
from hapticbox.target.control.passivity import PassivityController
from hapticbox.target.estimation.transducer import TransducerFilter
from hapticbox.target.safety.limits import LimitCycle


def bits(x: float) -> bytes:
    return struct.pack("<d", float(x))


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("hold", [0.0, 4 * 2.0**-10])
def test_limit_cycle_observe1_is_observe_cycling_held(seed: int, hold: float) -> None:
    rng = random.Random(seed)
    kw = {"enabled": True, "level": 0.95, "reversals": 4, "gap": 0.003, "saturation_time": hold}
    a, b = LimitCycle(2.5, **kw), LimitCycle(2.5, **kw)
    seen: set[Fault] = set()
    # ticks of 2⁻¹⁰ s and a gap of 3 ticks: every difference of times is exact, so reversals
    # exactly one gap apart (≤, not <) and a saturation exactly t_s long (≥) happen
    tick = 2.0**-10
    a._gap = b._gap = 3 * tick
    for n in range(4000):
        now = n * tick
        tau = rng.choice([2.5, -2.5, 2.375, -2.375, 2.374, rng.uniform(-2.5, 2.5), math.nan])
        a.observe(now, tau)
        want = Fault.LIMIT_CYCLE if a.cycling() else Fault.SATURATION if a.held(now) else Fault.NONE
        got = b.observe1(now, tau)
        assert got is want, n
        seen.add(got)
        for name in ("sign", "chain", "last", "since"):
            assert bits(getattr(a, name)) == bits(getattr(b, name)), (n, name)
        if got is not Fault.NONE and rng.random() < 0.5:  # a restart, as START does
            a.reset(now)
            b.reset(now)
    assert Fault.LIMIT_CYCLE in seen
    assert Fault.NONE in seen
    assert (Fault.SATURATION in seen) == (hold > 0.0)


@pytest.mark.parametrize("port", ["motor", "transducer"])
@pytest.mark.parametrize("seed", range(3))
def test_passivity_apply1_is_apply(port: str, seed: int) -> None:
    rng = random.Random(seed)
    a, b = (PassivityController(1e-3, 2.0, 2 * math.pi / 14222, port) for _ in range(2))
    count = 0
    damped = 0
    for n in range(5000):
        if n == 2500:
            a.reset()
            b.reset()
        count += rng.choice([0, 0, 1, -1, 3, -3])
        tau = rng.uniform(-2.0, 2.0)
        raw = math.nan if rng.random() < 0.05 else rng.uniform(-2.0, 2.0)
        out_a = a.apply(tau, count, raw)
        out_b = b.apply1(tau, count, raw)
        assert bits(out_a) == bits(out_b), n
        for name in ("energy", "alpha", "_count", "_meas", "_tau_out"):
            assert bits(getattr(a, name)) == bits(getattr(b, name)), (n, name)
        damped += b.alpha > 0.0
        written = rng.uniform(-2.5, 2.5)
        a.written(written)
        b.written(written)
    assert damped > 0  # the controller acted


def test_transducer_update1_is_update() -> None:
    rng = random.Random(7)
    a, b = TransducerFilter(), TransducerFilter()
    for n in range(3000):
        v = math.nan if rng.random() < 0.01 else rng.gauss(0.0, 1.0)
        assert bits(a.update(v)) == bits(b.update1(v)), n
        for name in ("x", "P", "gain"):
            assert bits(getattr(a, name)) == bits(getattr(b, name)), (n, name)
