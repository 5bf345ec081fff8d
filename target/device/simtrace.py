"""Encoder traces from the simulated Haptic Box, with no control torque.

The operator moves the knob along a script; every tick's reading and the
ground truth become one row of a :class:`~hapticbox.common.trace.Trace` in
the public format. Used by ``hbox trace`` and the estimator bench.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hapticbox.common import trace as tr
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.target.device.sim import SimDevice


def simulate(pset: ParameterSet, seconds: float) -> tr.Trace:
    """Run ``pset``'s simulated device for ``seconds`` at its loop rate, amplifier disabled."""
    if not (math.isfinite(seconds) and 0.0 < seconds <= 3600.0):
        raise ParameterError([("seconds", f"{seconds!r} is out of range: must be > 0 and ≤ 3600")])
    period = 1.0 / pset.loop.rate
    dev = SimDevice(pset.sim, period=period)
    n = round(seconds / period)
    t = np.empty(n)
    count = np.empty(n, dtype=np.int64)
    edge_time = np.empty(n)
    edge_count = np.empty(n, dtype=np.int64)
    monitor = np.empty(n, dtype=np.int64)
    theta = np.empty(n)
    omega = np.empty(n)
    alpha = np.empty(n)
    tb = dev.timebase_hz
    for k in range(n):
        r = dev.read()
        s = dev.truth()
        t[k] = r.t
        count[k] = r.count
        edge_time[k] = r.edge_ticks / tb if r.edge_ticks >= 0 else math.nan
        edge_count[k] = r.edge_count
        monitor[k] = s.monitor_count
        theta[k] = s.theta[2]
        omega[k] = s.omega[2]
        alpha[k] = s.alpha
    sim = pset.sim
    meta = {
        "source": "hapticbox simulator (hbox trace)",
        "script": sim.operator.script,
        "scale": str(sim.operator.scale),
        "seed": str(sim.seed),
        "seconds": str(seconds),
        "monitor_counts_per_rev": repr(dev.monitor_counts_per_rev),
        "set_hash": pset.hash,
    }
    meta.update({f"plant.{f.name}": str(getattr(sim.plant, f.name)) for f in dataclasses.fields(sim.plant)})
    return tr.Trace(
        t=t,
        count=count,
        counts_per_rev=dev.counts_per_rev,
        timebase_hz=tb,
        period=period,
        edge_time=edge_time,
        edge_count=edge_count,
        monitor_count=monitor,
        theta_true=theta,
        omega_true=omega,
        alpha_true=alpha,
        meta=meta,
    )


def profile_set(profile: str, seed: int, base: ParameterSet | None = None) -> ParameterSet:
    """``base`` (or the defaults) with the operator script and seed replaced."""
    base = base or ParameterSet.default()
    return base.with_values({"sim.operator.script": profile, "sim.seed": seed})
