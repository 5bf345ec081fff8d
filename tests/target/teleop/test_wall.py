"""The simulated wall on the plant: the motor pushes the knob into it; it holds near its angle
and the transducer reads its push; off, it is not there."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.target.device.plant import PlantModel, SimCommand, step, wall_torque

PUSH = 0.5  # N·m at the knob, towards +θ
VOLTS = PUSH / -0.274  # the amplifier's gain is negative (README: −0.274 N·m/V)


def _run(wall: dict[str, Any], ticks: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    sim = ParameterSet.from_dict({"sim": {"operator": {"script": "release"}, "wall": wall}}).sim
    model = PlantModel(sim)
    s = model.initial_state()
    theta, tau_t = [], []
    for _ in range(ticks):
        s = step(s, SimCommand(VOLTS, True), model, 1e-3)
        theta.append(s.theta[2])
        tau_t.append(s.tau_transducer)
    return np.array(theta), np.array(tau_t)


def test_the_knob_stops_at_the_wall_and_the_transducer_reads_its_push() -> None:
    theta, tau_t = _run({"enabled": True, "angle": 0.3, "stiffness": 50.0})
    rest = theta[-500:]
    # K_w·p = τ_m − friction (10 + 29.6 mN·m at most): p between (0.5 − 0.04)/50 and 0.5/50
    assert 0.3 + 0.44 / 50 < rest.mean() < 0.3 + PUSH / 50 + 1e-4
    assert np.ptp(rest) < 1e-3
    # the wall pushes the knob back (towards −θ): the transducer reads it negative
    assert -PUSH - 0.01 < tau_t[-500:].mean() < -PUSH + 0.05


def test_without_the_wall_the_knob_runs_on() -> None:
    theta, _tau_t = _run({"enabled": False, "angle": 0.3})
    assert theta[-1] > 5.0


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_the_wall_only_pushes_out(side: float) -> None:
    sim = ParameterSet.from_dict(
        {"sim": {"wall": {"enabled": True, "angle": 0.0, "side": "above" if side > 0 else "below"}}}
    ).sim
    m = PlantModel(sim)
    assert wall_torque(m, -side * 0.1, 0.0) == 0.0  # free side
    assert wall_torque(m, side * 0.01, 0.0) * side < 0.0  # pushed out
    # leaving the wall fast: the damper would pull, the wall does not
    assert wall_torque(m, side * 0.001, -side * 10.0) == 0.0
