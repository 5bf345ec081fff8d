"""Virtual environments give eq. 6.11's τ_ref."""

from __future__ import annotations

import math

import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.target.control.environment import from_params


def _env(**kw: object):  # type: ignore[no-untyped-def]
    return from_params(ParameterSet.from_dict({"environment": kw}).environment)


def test_disk_is_inertia_damper_spring() -> None:
    e = _env(kind="disk", inertia=0.002, damping=0.3, stiffness=4.0, rest_angle=0.1)
    assert e.reference(0.6, 2.0, 10.0) == pytest.approx(0.002 * 10 + 0.3 * 2 + 4.0 * 0.5)
    assert _env(stiffness=1.0).reference(0.5, 0.0, math.nan) == 0.5  # no inertia: α unused


def test_rack_reflects_through_the_pinion() -> None:
    e = _env(kind="rack", pinion_radius=0.05, mass=2.0, linear_damping=10.0, linear_stiffness=800.0)
    r2 = 0.05**2
    assert (e.I, e.b, e.k) == pytest.approx((2.0 * r2, 10.0 * r2, 800.0 * r2))
    assert e.reference(0.1, 0.0, 0.0) == pytest.approx(800.0 * r2 * 0.1)  # = r·(K·r·θ)


@pytest.mark.parametrize(("side", "inside", "outside"), [("above", 0.6, 0.4), ("below", 0.4, 0.6)])
def test_wall_is_one_sided(side: str, inside: float, outside: float) -> None:
    e = _env(kind="wall", wall_angle=0.5, wall_side=side, stiffness=10.0, damping=0.0)
    assert e.reference(outside, 1.0, 0.0) == 0.0
    assert e.reference(inside, 0.0, 0.0) == pytest.approx(10.0 * (inside - 0.5))


@pytest.mark.parametrize("side", ["above", "below"])
def test_a_wall_pushes_out_and_never_pulls_the_knob_in(side: str) -> None:
    e = _env(kind="wall", wall_angle=0.5, wall_side=side, stiffness=100.0, damping=0.5)
    s = 1.0 if side == "above" else -1.0
    inside = 0.5 + s * 1e-3  # 1 mrad in
    # entering: spring and damper both push back
    assert s * e.reference(inside, s * 1.0, 0.0) == pytest.approx(100.0 * 1e-3 + 0.5)
    # leaving slowly: the damper reduces the push
    assert s * e.reference(inside, -s * 0.1, 0.0) == pytest.approx(100.0 * 1e-3 - 0.05)
    # leaving fast: b·θ̇ would exceed k·p and pull the knob in; the wall lets go instead
    assert e.reference(inside, -s * 1.0, 0.0) == 0.0
