"""The excitation stays inside the set's torque and velocity limits, by design and at run time."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hapticbox.common.errors import IdentificationError
from hapticbox.common.params import ParameterSet
from hapticbox.host.identify import signals
from hapticbox.host.identify.driver import SimPlayer


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_design_meets_random_limits(seed: int) -> None:
    rng = random.Random(seed)
    tau_lim = rng.uniform(0.5, 2.7)
    v_lim = rng.uniform(8.0, 40.0)
    j_min = rng.uniform(2e-4, 6e-4)
    for held in (False, True):
        x = signals.design(torque_limit=tau_lim, velocity_limit=v_lim, inertia_min=j_min, held=held)
        t = np.arange(0.0, x.duration, 1e-4)
        tau = x.torque(t)
        assert np.max(np.abs(tau)) <= tau_lim
        # frictionless knob of the least inertia: ω = (1/J_min)∫τ (the multisine part)
        m = x.multisine
        sel = (t >= m.start) & (t < m.end)
        omega = np.cumsum(tau[sel]) * 1e-4 / j_min
        assert np.max(np.abs(omega)) <= 0.75 * v_lim * 1.01
        # a kick's Δω on that knob
        if not held:
            assert x.kick_torque * x.kick_time / j_min == pytest.approx(0.75 * v_lim)
        assert np.max(np.abs(tau)) > 0.1 * tau_lim  # and it does excite


def test_guard_trips_on_speed_and_ramps_to_zero() -> None:
    x = signals.design(torque_limit=2.0, velocity_limit=10.0)
    g = signals.Guard(x, counts_per_rev=14222.2, period=1e-3, stop_ramp=0.1)
    per_tick = 0.9 * 10.0 * 1e-3 * 14222.2 / (2 * math.pi)  # 9 rad/s: beyond 0.8 × 10
    out = []
    t0 = x.multisine.start
    for k in range(400):
        out.append(g.apply(t0 + k * 1e-3, 1.0, int(k * per_tick)))
    assert g.tripped
    k_trip = round((g.tripped_at - t0) / 1e-3)
    assert 5 <= k_trip <= 7
    assert out[k_trip + 50] == pytest.approx(0.5, abs=0.02)
    assert all(v == 0.0 for v in out[k_trip + 101 :])


def test_guard_clips_to_the_limit_and_releases_a_ramp_once_moved() -> None:
    x = signals.design(torque_limit=0.5, velocity_limit=30.0)
    g = signals.Guard(x, counts_per_rev=14222.2, period=1e-3, release_counts=3)
    assert g.apply(0.5, 7.0, 0) == 0.5
    ramp = next(s for s in x.segments if s.kind == "ramp")
    assert g.apply(ramp.start + 0.5, 0.02, 100) == 0.02
    assert g.apply(ramp.start + 0.501, 0.02, 102) == 0.02
    assert g.apply(ramp.start + 0.502, 0.02, 103) == 0.0  # moved 3 counts: released
    assert g.apply(ramp.start + 0.6, 0.03, 103) == 0.0


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"torque_limit": 0.0}, "torque_limit"),
        ({"velocity_limit": float("nan")}, "velocity_limit"),
        ({"inertia_min": -1.0}, "inertia_min"),
        ({"periods": 1}, "periods"),
        ({"rate": 100.0}, "rate"),
    ],
)
def test_bad_design_inputs_name_the_field(kw: dict[str, float], field: str) -> None:
    args = {"torque_limit": 2.5, "velocity_limit": 30.0, **kw}
    with pytest.raises(IdentificationError, match=f"excitation: {field}: "):
        signals.design(**args)  # type: ignore[arg-type]


def test_the_played_excitation_respects_the_limits(identified) -> None:
    for seed, chain in ((1, False), (2, True)):
        pset, out = identified.get(seed, chain)
        for rec in (out.free, out.held):
            assert rec is not None
            assert rec.tripped_at < 0.0
            assert np.max(np.abs(rec.tau_cmd)) <= pset.safety.torque_limit
            assert rec.omega_true is not None
            assert np.max(np.abs(rec.omega_true)) < pset.safety.velocity_limit
            assert np.max(np.abs(rec.omega_true)) > 2.0  # it moved


def test_ctrl_c_stops_at_zero_torque() -> None:
    pset = ParameterSet.default()
    x = signals.design(torque_limit=2.5, velocity_limit=30.0)

    def interrupt(_msg: str) -> None:
        raise KeyboardInterrupt

    with pytest.raises(IdentificationError, match="excitation stopped at zero torque"):
        SimPlayer(pset.sim).play(x, progress=interrupt)
