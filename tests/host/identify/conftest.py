"""Shared by the identification tests. Random plants: every identified field drawn within a plausible
range around the Haptic Box's figures (never the defaults), seeded so a failure reproduces."""

from __future__ import annotations

import random

import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.host.identify import session


def random_plant(seed: int, chain: bool) -> ParameterSet:
    """A set whose simulated plant differs from the default in every identified field.

    Ranges: inertias ×0.7–1.4, Coulomb frictions ×0.6–1.5, viscous 0.5–3 mN·m·s/rad, stiction
    1–1.6, amplifier gain ×0.85–1.15, current lag 0.15–0.6 ms; chain (when on) 200–600 N·m/rad
    and 0.01–0.04 N·m·s/rad, which puts its mode at ≈ 170–330 Hz, below the 1 kHz loop's
    Nyquist frequency.
    """
    rng = random.Random(1000 * seed + (1 if chain else 0))
    d = ParameterSet.default().sim.plant
    v: dict[str, float | int | bool] = {
        "sim.seed": seed,
        "sim.plant.rotor_inertia": d.rotor_inertia * rng.uniform(0.7, 1.4),
        "sim.plant.sprocket_inertia": d.sprocket_inertia * rng.uniform(0.7, 1.4),
        "sim.plant.knob_inertia": d.knob_inertia * rng.uniform(0.7, 1.4),
        "sim.plant.motor_friction": d.motor_friction * rng.uniform(0.6, 1.5),
        "sim.plant.chain_friction": d.chain_friction * rng.uniform(0.6, 1.5),
        "sim.plant.viscous_friction": rng.uniform(0.5e-3, 3e-3),
        "sim.plant.stiction_ratio": rng.uniform(1.0, 1.6),
        "sim.plant.amp_gain": d.amp_gain * rng.uniform(0.85, 1.15),
        "sim.plant.current_lag": rng.uniform(0.15e-3, 0.6e-3),
    }
    if chain:
        v["sim.plant.chain_compliance"] = True
        v["sim.plant.chain_stiffness"] = rng.uniform(200.0, 600.0)
        v["sim.plant.chain_damping"] = rng.uniform(0.01, 0.04)
    return ParameterSet.default().with_values(v)


class _Cache:
    """One identification per (seed, chain): the plays and fits are shared by the tests."""

    def __init__(self) -> None:
        self.runs: dict[tuple[int, bool], tuple[ParameterSet, session.Outcome]] = {}

    def get(self, seed: int, chain: bool) -> tuple[ParameterSet, session.Outcome]:
        key = (seed, chain)
        if key not in self.runs:
            pset = random_plant(seed, chain)
            self.runs[key] = (pset, session.identify_sim(pset))
        return self.runs[key]


@pytest.fixture(scope="session")
def identified() -> _Cache:
    return _Cache()


@pytest.fixture(scope="session")
def plants() -> object:
    """:func:`random_plant`, for test modules (conftest is not importable by name here)."""
    return random_plant
