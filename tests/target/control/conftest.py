"""Build loops on the simulated device from parameter overrides."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hapticbox.common.params import ParameterSet
from hapticbox.target.device.sim import SimDevice
from hapticbox.target.loop.loop import Loop


def hold_csv(tmp: Path, angle: float) -> str:
    """An operator script that holds the knob at ``angle`` rad."""
    path = tmp / f"hold_{angle}.csv"
    path.write_text(f"t,theta\n0,{angle}\n1000,{angle}\n")
    return str(path)


def make_loop(overrides: dict[str, Any] | None = None, **kw: Any) -> Loop:
    base = {"safety.watchdog": False}
    base.update(overrides or {})
    pset = ParameterSet.default().with_values(base)
    dev = SimDevice(pset.sim, period=1.0 / pset.loop.rate)
    return Loop(dev, pset, **kw)
