"""The simulator is replayable bit for bit: long runs hash to digests pinned from the code.

The digests were computed on the plant before ``step`` was split into named pieces
(issue 10); any change to the physics' arithmetic, its order of operations or the
noise stream changes them. A deliberate physics change re-pins them and says so.
"""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import replace
from typing import Any

import pytest
from hapticbox.target.device import plant
from hapticbox.target.device.plant import PlantModel, SimCommand, SimState

from .conftest import sim_params

TICKS = 5000
DT = 1e-3

FAULTS: list[dict[str, Any]] = [
    {"kind": "encoder-glitch", "at": 0.7, "counts": 12},
    {"kind": "stuck-encoder", "at": 1.2, "duration": 0.3},
    {"kind": "amp-fault", "at": 2.0, "duration": 0.2},
    {"kind": "transducer-disconnect", "at": 2.6, "duration": 0.4},
    {"kind": "estop", "at": 3.5, "duration": 0.1},
    {"kind": "encoder-glitch", "at": 4.1, "counts": -5},
]

# (plant overrides, operator, period) → sha256 of every SimState field of every tick
CASES: dict[str, tuple[dict[str, Any], dict[str, Any], float]] = {
    "rigid-demo": ({}, {"script": "demo"}, DT),
    "rigid-regions-stiction": ({"stiction_ratio": 1.5}, {"script": "regions"}, DT),
    "chain-fast-sweep": ({"chain_compliance": True}, {"script": "fast-sweep"}, DT),
    "chain-transducer-flick": (
        {"chain_compliance": True, "transducer_compliance": True},
        {"script": "flick-release"},
        DT,
    ),
    "rigid-no-lag-250hz": ({"current_lag": 0.0}, {"script": "high-velocity"}, 4e-3),
}

PINNED = {
    "rigid-demo": "fc46e8fa102a6e1f019598cbee60ff2a973ec94ca48234392d043fe68f2d83db",
    "rigid-regions-stiction": "3b1bc06dcf299f05a62c61d8b8928b3fef37c6f345ddf8e6ffbe7423fea70e46",
    "chain-fast-sweep": "1bcb699a7206877ea6fbdaa47e806344735e92838e446866fa5753c9b780ed04",
    "chain-transducer-flick": "672c59d82c094285d9181aebc878bb1edf767b4a58a0a25c1e878871ff2e7b77",
    "rigid-no-lag-250hz": "09bf4371bf0872d7e33675ee18d16e248d6d5a336d14b94a0d012bb7ca4e77a3",
}


def _pack(h: Any, s: SimState) -> None:
    h.update(struct.pack("<qd", s.k, s.t))
    h.update(struct.pack("<7d", *s.theta, *s.omega, s.alpha))
    h.update(struct.pack("<2d", s.current, s.i2t))
    h.update(
        struct.pack(
            "<?6q", s.grasped, s.offset, s.count, s.edge_ticks, s.edge_count, s.monitor_count, s.faults
        )
    )
    h.update(struct.pack("<d2?", s.transducer_v, s.amp_fault, s.estop))
    h.update(struct.pack("<4d", s.tau_motor, s.tau_hand, s.tau_transducer, s.theta_i))


def run_digest(name: str, ticks: int = TICKS) -> str:
    """sha256 over the states of a run: a reference that sweeps the DAC range, the enable
    toggling, scheduled faults and runtime injections (``with_faults``)."""
    over, op, dt = CASES[name]
    m = PlantModel(sim_params(over, op, seed=11, faults=FAULTS))
    s = m.initial_state()
    h = hashlib.sha256()
    for k in range(ticks):
        t = k * dt
        ref = 12.0 * math.sin(2.0 * math.pi * 0.7 * t) + 0.3 * math.sin(2.0 * math.pi * 37.0 * t)
        enable = (k // 700) % 4 != 3
        if k == 1500:
            s = plant.with_faults(s, set_bits=plant.AMP_FAULT, glitch=3)
        elif k == 1600:
            s = plant.with_faults(s, clear_bits=plant.AMP_FAULT)
        s = plant.step(s, SimCommand(reference=ref, enable=enable), m, dt)
        _pack(h, s)
    return h.hexdigest()


@pytest.mark.parametrize("name", sorted(CASES))
def test_long_run_is_bit_identical_to_the_pinned_digest(name: str) -> None:
    got = run_digest(name)
    assert got == PINNED[name], f"{name}: the simulator's states changed (digest now {got})"


def test_the_digest_sees_a_one_ulp_change() -> None:
    """The hash covers the state: one tick's velocity moved by one ulp changes it."""
    m = PlantModel(sim_params({}, {"script": "hold"}))
    s = plant.step(m.initial_state(), SimCommand(reference=1.0, enable=True), m, DT)
    a, b = hashlib.sha256(), hashlib.sha256()
    _pack(a, s)
    bumped = s.omega[0] if s.omega[0] != 0.0 else 1.0
    _pack(b, replace(s, omega=(math.nextafter(bumped, math.inf), s.omega[1], s.omega[2])))
    assert a.hexdigest() != b.hexdigest()
