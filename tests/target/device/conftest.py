"""Helpers for the device tests: build simulated devices from parameter overrides."""

from __future__ import annotations

from typing import Any

import pytest
from hapticbox.common.params import ParameterSet, SimParams
from hapticbox.target.device.sim import SimDevice

FRICTIONLESS = {"motor_friction": 0.0, "chain_friction": 0.0, "viscous_friction": 0.0}


def sim_params(
    plant: dict[str, Any] | None = None, operator: dict[str, Any] | None = None, **sim: Any
) -> SimParams:
    data: dict[str, Any] = {"plant": plant or {}, "operator": operator or {"script": "release"}}
    data.update(sim)
    return ParameterSet.from_dict({"sim": data}).sim


def make_device(
    plant: dict[str, Any] | None = None,
    operator: dict[str, Any] | None = None,
    period: float = 1e-3,
    **sim: Any,
) -> SimDevice:
    return SimDevice(sim_params(plant, operator, **sim), period=period)


@pytest.fixture
def device_factory() -> Any:
    return make_device
