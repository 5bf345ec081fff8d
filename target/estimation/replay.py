"""Run an estimator over a recorded :class:`~hapticbox.common.trace.Trace`.

For the CLI (``hbox estimate``) and benchmarks: each row of the trace becomes
one :class:`~hapticbox.target.device.base.DeviceReading` (one object, refilled
per row, as on the target), each ``update`` may be timed with
``time.perf_counter_ns`` (cost per update), and the estimates are collected in
arrays.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from hapticbox.common.errors import EstimatorError
from hapticbox.common.trace import FloatArray, IntArray, Trace
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation.base import EncoderSpec, Estimator


def spec_of(trace: Trace) -> EncoderSpec:
    """The encoder and loop a trace was recorded with."""
    return EncoderSpec(
        counts_per_rev=trace.counts_per_rev, timebase_hz=trace.timebase_hz, period=trace.period
    )


def check_fits(estimator: Estimator, trace: Trace) -> None:
    """Refuse an estimator that needs edge time stamps on a trace without them."""
    if estimator.needs_edges and not trace.has_edges:
        raise EstimatorError(
            [
                (
                    "estimator.name",
                    f"{estimator.name!r} needs edge time stamps, but the trace has no "
                    "edge_time/edge_count columns; choose an estimator that does not need edges "
                    "(see `hbox estimators`)",
                )
            ]
        )


def readings(trace: Trace) -> Iterator[DeviceReading]:
    """The trace's rows as readings; the same object is refilled and yielded each time."""
    r = DeviceReading()
    t = trace.t.tolist()
    count = trace.count.tolist()
    if trace.has_edges and trace.edge_count is not None:
        ticks = trace.edge_ticks().tolist()
        ecount = trace.edge_count.tolist()
    else:
        ticks = [-1] * len(t)
        ecount = count
    for i in range(len(t)):
        r.t = t[i]
        r.count = count[i]
        r.edge_ticks = ticks[i]
        r.edge_count = ecount[i]
        yield r


@dataclass
class Replay:
    """Estimates for every row (NaN where the method gives none), and update costs in ns."""

    t: FloatArray
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    update_ns: IntArray | None = None

    def ns_per_update(self) -> float:
        """Mean cost of one ``update`` call, ns (NaN if not timed)."""
        if self.update_ns is None or len(self.update_ns) == 0:
            return float("nan")
        return float(np.mean(self.update_ns))


def replay(estimator: Estimator, trace: Trace, *, timed: bool = False, reset: bool = True) -> Replay:
    """Reset ``estimator`` (unless ``reset=False``), feed it every row, collect the estimates."""
    check_fits(estimator, trace)
    if reset:
        estimator.reset()
    n = len(trace)
    pos = np.empty(n)
    vel = np.empty(n)
    acc = np.empty(n)
    cost = np.empty(n, dtype=np.int64) if timed else None
    update = estimator.update
    clock = time.perf_counter_ns
    for i, r in enumerate(readings(trace)):
        if cost is not None:
            t0 = clock()
            e = update(r)
            cost[i] = clock() - t0
        else:
            e = update(r)
        pos[i] = e.position
        vel[i] = e.velocity
        acc[i] = e.acceleration
    return Replay(t=trace.t.copy(), position=pos, velocity=vel, acceleration=acc, update_ns=cost)
