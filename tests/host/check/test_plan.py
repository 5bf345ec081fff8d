"""The check's excitation stays small and short, and its sets are valid sets of the target's."""

from __future__ import annotations

import numpy as np
import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.host.check import plan


@pytest.mark.parametrize("limit", [0.3, 2.5])
@pytest.mark.parametrize("make", [plan.direction, plan.transducer])
def test_every_pulse_is_at_most_a_tenth_of_the_limit_and_half_a_second(limit: float, make: object) -> None:
    active = ParameterSet.default().with_values({"safety.torque_limit": limit})
    p = make(active)  # type: ignore[operator]
    assert np.max(np.abs(p.torque)) == pytest.approx(0.1 * limit)
    assert 0.0 < p.longest_pulse() <= plan.MAX_PULSE
    assert p.torque[0] == 0.0
    assert p.torque[-1] == 0.0
    assert all(b > a for a, b in zip(p.t, p.t[1:], strict=False))


def test_the_longest_pulse_is_measured_not_assumed() -> None:
    p = plan.Play("x", "off", (0.0, 0.1, 0.2, 0.9, 1.0, 1.2), (0.0, 0.0, 1.0, 1.0, 0.0, 0.0), (), 1.0)
    assert p.longest_pulse() == pytest.approx(0.9)  # from 0.1 (leaving zero) to 1.0 (back)


def test_the_step_set_keeps_the_active_set_and_puts_the_simulated_hand_where_the_step_wants_it() -> None:
    active = ParameterSet.default().with_values(
        {"environment.stiffness": 3.0, "safety.velocity_limit": 12.0, "passivity.enabled": True}
    )
    d = plan.step_set(active, plan.direction(active))
    h = plan.step_set(active, plan.transducer(active))
    assert d.controller.mode == h.controller.mode == "excitation"
    assert d.sim.operator.script == "release"
    assert h.sim.operator.script == "hold"
    assert d.controller.excitation.velocity_guard == 6.0  # half the velocity limit, below 10 rad/s
    assert not d.passivity.enabled
    assert d.safety == active.safety  # the default set has the watchdog on already
    assert d.device == active.device
    assert d.sim.plant == active.sim.plant
    assert d.estimator == active.estimator


def test_the_step_set_turns_the_host_watchdog_on() -> None:
    """A table plays open loop: it must end when its host dies, whatever the active set says."""
    active = ParameterSet.default().with_values({"safety.watchdog": False})
    assert plan.step_set(active, plan.direction(active)).safety.watchdog
