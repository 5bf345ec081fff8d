"""The loop's own Python work per tick, with the plant out of the process (issue 11).

    .venv/bin/python benchmarks/tick/bench.py [--ticks 5000] [--repeats 5] [--serial] [-o DIR]

What is timed is :meth:`hapticbox.target.loop.loop.Loop.tick` and everything it calls (take
the commands, read, estimate, the transducer filter, control, the passivity controller,
safety, write, the telemetry row, the teleoperation slot), never the simulator's physics.
Two devices stand in for the hardware:

* ``replay`` (in this process, every figure of the tables): a :class:`ReplayDevice` that
  returns, tick after tick, the readings the simulated Haptic Box gave in a closed-loop run
  (thesis disk set, operator ``regions``, seed 0), recorded once before timing starts: a read
  is five list look-ups stored into the reading, a write stores a float. That is the cost of
  a backend whose registers are a memory-mapped card (the PCI-6602 of the thesis), the floor
  any backend adds; the device's own share is measured alone in the same run (``device``
  row). The clock is the virtual one (no wait), so the time around ``tick()`` is the body.
  The estimators see real motion (edges, standstills, flicks); the torques the loop computes
  do not move the knob (open loop), which costs the same arithmetic.
* ``serial`` (``--serial``): the ``serial`` backend over a pty to ``hbox emulate`` (the
  firmware's C core with the plant, in its own process, paced at 1 kHz); here the figure is
  the telemetry's ``body`` channel (from the tick's wake-up, after the blocking wait for the
  sample, to its telemetry row: read the line, decode, estimate, control, safety, encode and
  write the COMMAND), and the device's read and commit are timed alone as well.

Noise: this VM is shared. Each repeat runs every configuration once, in a rotated order,
with two same-run baselines beside it: ``empty`` (the timer and one empty method call: the
floor of the measurement) and ``ref`` (a fixed pure-Python workload of 64 float
multiply-adds that no project code changes: ``tick/ref`` is the tick's cost in units of the
machine's speed at that moment). Figures are medians over the repeats of each repeat's
p50 / p99 / max. As in the loop process (target/loop/process.py): one BLAS thread, the
garbage collector frozen and disabled while timing.

Writes DIR/results.md and DIR/results.json when ``-o DIR`` is given; prints the table.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the loop process: before numpy loads

import argparse
import gc
import json
import math
import platform
import subprocess
import sys
import tempfile
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import INDEX
from hapticbox.target.device.base import Device, DeviceReading
from hapticbox.target.device.sim import SimDevice
from hapticbox.target.loop.loop import Loop

ROOT = Path(__file__).resolve().parents[2]
THESIS_SET = ROOT / "deploy/params/thesis-disk-impedance.toml"

#: every configuration timed: name → overrides of the thesis disk set (None: ParameterSet.default())
CONFIGS: dict[str, dict[str, Any] | None] = {
    "default set (impedance, kf_ca, no environment)": None,
    "impedance, kf_ca (thesis disk)": {},
    "impedance-ff, kf_ca": {"controller.mode": "impedance-ff"},
    "admittance, kf_ca": {"controller.mode": "admittance"},
    "impedance, kf_ca, passivity (motor)": {"passivity.enabled": True},
    "impedance, kf_ca, passivity (transducer)": {"passivity.enabled": True, "passivity.port": "transducer"},
    "teleop-position-position (no peer)": {
        "controller.mode": "teleop-position-position",
        "teleop.peer": "peer",
    },
    "impedance, kf_ca_thesis": {"estimator.name": "kf_ca_thesis"},
    "impedance, kf_cv": {"estimator.name": "kf_cv", "environment.inertia": 0.0},
    "impedance, kf_ca_ss": {"estimator.name": "kf_ca_ss"},
    "impedance, kf_edge": {"estimator.name": "kf_edge"},
    "impedance, edge_fit": {"estimator.name": "edge_fit"},
    "impedance, lpp (fixed time)": {"estimator.name": "lpp", "environment.inertia": 0.0},
    "impedance, lsf order 2 (fixed time)": {"estimator.name": "lsf", "estimator.settings.order": 2},
    "impedance, fixed_position": {"estimator.name": "fixed_position", "environment.inertia": 0.0},
    "impedance, adaptive": {"estimator.name": "adaptive", "environment.inertia": 0.0},
}

#: every set timed runs stand-alone for the bench: the heartbeat is bumped by the bench every
#: 50 ticks anyway (the watchdog's code runs), with room for a loaded machine
COMMON = {"sim.operator.script": "regions", "sim.seed": 0, "safety.heartbeat_timeout": 2.0}


def base_set(overrides: dict[str, Any] | None) -> ParameterSet:
    if overrides is None:
        return ParameterSet.default().with_values(COMMON)
    return ParameterSet.load(THESIS_SET).with_values({**COMMON, **overrides})


# --- the in-process device --------------------------------------------------------------
@dataclass
class Trace:
    """The simulated Haptic Box's readings of a closed-loop run, one list per field."""

    t: list[float] = field(default_factory=list)
    count: list[int] = field(default_factory=list)
    edge_ticks: list[int] = field(default_factory=list)
    edge_count: list[int] = field(default_factory=list)
    transducer_v: list[float] = field(default_factory=list)
    figures: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __len__(self) -> int:
        return len(self.t)


def record_trace(ticks: int) -> Trace:
    """``ticks`` readings of the simulator under the thesis disk set, operator ``regions``."""
    pset = base_set({})
    dev = SimDevice(pset.sim, period=1.0 / pset.loop.rate)
    dev.open()
    loop = Loop(dev, pset)
    loop.start()
    tr = Trace(
        figures=(
            dev.counts_per_rev,
            dev.timebase_hz,
            dev.torque_per_volt,
            dev.transducer_gain,
            dev.reference_limit,
        )
    )
    for k in range(ticks):
        if k % 50 == 0:
            loop.heartbeat()
        loop.tick()
        r = dev._reading
        tr.t.append(r.t)
        tr.count.append(r.count)
        tr.edge_ticks.append(r.edge_ticks)
        tr.edge_count.append(r.edge_count)
        tr.transducer_v.append(r.transducer_v)
    return tr


class ReplayDevice(Device):
    """A device whose read is a recorded sample: five list look-ups, no physics, no I/O."""

    backend = "replay"

    def __init__(self, trace: Trace) -> None:
        super().__init__()
        self.trace = trace
        (
            self.counts_per_rev,
            self.timebase_hz,
            self.torque_per_volt,
            self.transducer_gain,
            self.reference_limit,
        ) = trace.figures
        self._reading = DeviceReading()
        self._i = 0
        self._ref = 0.0
        self._enable = False

    def _read(self) -> DeviceReading:
        i = self._i
        tr = self.trace
        r = self._reading
        r.t = tr.t[i]
        r.count = tr.count[i]
        r.edge_ticks = tr.edge_ticks[i]
        r.edge_count = tr.edge_count[i]
        r.transducer_v = tr.transducer_v[i]
        self._i = i + 1
        return r

    def _write_reference(self, volts: float) -> None:
        self._ref = volts

    def _write_enable(self, enabled: bool) -> None:
        self._enable = enabled

    def _fault_lines_asserted(self) -> bool:
        return False


# --- timing -----------------------------------------------------------------------------
def pcts(ns: array[int] | list[int] | np.ndarray) -> dict[str, float]:
    """p50, p99 and max of nanosecond times, in µs."""
    a = np.asarray(ns, dtype=float) / 1000.0
    if a.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


class _Empty:
    def call(self) -> None:
        return None


def _ref_work() -> float:
    """A fixed pure-Python workload (64 float multiply-adds): the machine's speed right now."""
    x = 0.5
    for _ in range(64):
        x = x * 0.999 + 0.001
    return x


def time_calls(fn: Callable[[], object], n: int) -> array[int]:
    """perf_counter_ns around each of ``n`` calls of ``fn``."""
    out = array("q", bytes(8 * n))
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out


def wait_until(deadline: int, spin: int) -> None:
    """Pace as the real-time clock does: sleep to ``spin`` ns before ``deadline`` (ns on
    ``perf_counter_ns``), then spin to it. Called before the timer starts, so not timed."""
    clock = time.perf_counter_ns
    left = deadline - clock() - spin
    if left > 0:
        time.sleep(left * 1e-9)
    while clock() < deadline:
        pass


def time_calls_paced(fn: Callable[[], object], n: int, period: int, spin: int) -> array[int]:
    """As :func:`time_calls`, each call started one ``period`` (ns) apart the way
    :func:`time_loop` paces the tick (sleep to ``spin`` ns before the deadline, then spin): the
    same work paced, the baseline that tells the machine's slowdown after a wait from the tick's."""
    out = array("q", bytes(8 * n))
    clock = time.perf_counter_ns
    deadline = clock() + period
    for i in range(n):
        wait_until(deadline, spin)
        deadline += period
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out


@dataclass
class Run:
    """One configuration's timing in one repeat."""

    tick: dict[str, float]
    running: float  # share of the timed ticks the safety layer was RUNNING
    faults: list[str]


def time_loop(
    pset: ParameterSet, trace: Trace, warmup: int, ticks: int, pace: float = 0.0, spin_ns: int | None = None
) -> Run:
    """``ticks`` timed ticks of a fresh loop on a :class:`ReplayDevice` (after ``warmup``); with
    ``pace`` (Hz) the ticks start one period apart (sleep to ``spin_ns`` before, then spin; by
    default min(200 µs, T/2), as the real-time clock does), else back to back."""
    dev = ReplayDevice(trace)
    loop = Loop(dev, pset)
    loop.start()
    out = array("q", bytes(8 * ticks))
    state = array("d", bytes(8 * ticks))
    clock = time.perf_counter_ns
    tick = loop.tick
    for k in range(warmup):
        if k % 50 == 0:
            loop.heartbeat()
        tick()
    period = round(1e9 / pace) if pace > 0 else 0
    # as RealtimeClock: sleep to min(200 µs, T/2) before, then spin
    spin = min(200_000, period // 2) if spin_ns is None else min(spin_ns, period)
    deadline = clock() + period
    for i in range(ticks):
        if i % 50 == 0:
            loop.heartbeat()
        if period:
            wait_until(deadline, spin)
            deadline += period
        t0 = clock()
        tick()
        out[i] = clock() - t0
        state[i] = loop.safety.state
    st = np.asarray(state)
    faults = [] if loop.safety.fault == 0 else [loop.safety.fault.name]
    return Run(pcts(out), float(np.mean(st == 1.0)), faults)


STEPS = ("swap", "commands", "read", "estimate", "control", "lateness", "safety+write", "record")


def time_steps(pset: ParameterSet, trace: Trace, warmup: int, ticks: int, pace: float) -> dict[str, Any]:
    """Per step of the tick: the steps :meth:`Loop.tick` calls, called here in its order with a
    timer between them (so the sum is a little more than a tick); p50 and p99 per step, µs."""
    dev = ReplayDevice(trace)
    loop = Loop(dev, pset)
    loop.start()
    for k in range(warmup):
        if k % 50 == 0:
            loop.heartbeat()
        loop.tick()
    out = np.zeros((ticks, len(STEPS)), dtype=np.int64)
    c = time.perf_counter_ns
    period = round(1e9 / pace) if pace > 0 else 0
    spin = min(200_000, period // 2)
    deadline = c() + period
    for i in range(ticks):
        if i % 50 == 0:
            loop.heartbeat()
        if period:
            wait_until(deadline, spin)
            deadline += period
        late = loop.clock.wait()
        t_start = time.perf_counter()
        t0 = c()
        b = loop._swap_pending()
        t1 = c()
        estop = loop._take_commands(b)
        t2 = c()
        r = loop._read()
        t3 = c()
        est = loop._estimate(b, r)
        t4 = c()
        tau = loop._control(b, est, r)
        t5 = c()
        loop._account_lateness(b, late)
        t6 = c()
        w = loop._safety_write(b, tau, est, r, estop)
        t7 = c()
        loop._record(b, late, r, est, tau, w, t_start)
        t8 = c()
        row = out[i]
        row[0], row[1], row[2], row[3] = t1 - t0, t2 - t1, t3 - t2, t4 - t3
        row[4], row[5], row[6], row[7] = t5 - t4, t6 - t5, t7 - t6, t8 - t7
    us = out / 1000.0
    return {
        name: {"p50": float(np.median(us[:, j])), "p99": float(np.percentile(us[:, j], 99))}
        for j, name in enumerate(STEPS)
    } | {"sum": pcts(out.sum(axis=1))}


def device_only(trace: Trace, ticks: int) -> array[int]:
    """The replay device alone: read, write the reference, commit (its share of a tick)."""
    dev = ReplayDevice(trace)
    dev.activate()

    def one() -> None:
        dev.read()
        dev.write_reference(0.1)
        dev.commit()

    return time_calls(one, ticks)


def median_of(runs: list[dict[str, float]]) -> dict[str, float]:
    return {k: float(np.median([r[k] for r in runs])) for k in ("p50", "p99", "max")}


def bench_replay(
    ticks: int, repeats: int, warmup: int, names: list[str], pace: float, spin_ns: int | None = None
) -> dict[str, Any]:
    trace = record_trace(warmup + ticks)
    sets = {name: base_set(CONFIGS[name]) for name in names}
    per: dict[str, list[Run]] = {name: [] for name in names}
    base: dict[str, list[dict[str, float]]] = {"empty": [], "ref": [], "device": []}
    period = round(1e9 / pace) if pace > 0 else 0
    if period:
        base["ref_paced"] = []
    spin = min(200_000, period // 2) if spin_ns is None else min(spin_ns, period)
    empty = _Empty()
    for rep in range(repeats):
        order = names[rep % len(names) :] + names[: rep % len(names)]  # rotated: drift spreads out
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            base["empty"].append(pcts(time_calls(empty.call, ticks)))
            base["ref"].append(pcts(time_calls(_ref_work, ticks)))
            base["device"].append(pcts(device_only(trace, ticks)))
            if period:
                base["ref_paced"].append(pcts(time_calls_paced(_ref_work, ticks, period, spin)))
            for name in order:
                per[name].append(time_loop(sets[name], trace, warmup, ticks, pace, spin_ns))
        finally:
            gc.enable()
            gc.unfreeze()
        print(f"repeat {rep + 1}/{repeats} done", file=sys.stderr, flush=True)
    ref = median_of(base["ref"])
    rows = {}
    for name in names:
        m = median_of([r.tick for r in per[name]])
        rows[name] = {
            **m,
            "ratio_ref_p50": m["p50"] / ref["p50"],
            **({"ratio_ref_paced_p50": m["p50"] / median_of(base["ref_paced"])["p50"]} if period else {}),
            "running": min(r.running for r in per[name]),
            "faults": sorted({f for r in per[name] for f in r.faults}),
            "runs": [r.tick for r in per[name]],
        }
    return {
        "ticks": ticks,
        "repeats": repeats,
        "warmup": warmup,
        "pace_hz": pace,
        "spin_ns": spin_ns,
        "baselines": {k: median_of(v) for k, v in base.items()},
        "configs": rows,
    }


# --- the serial path --------------------------------------------------------------------
def bench_serial(seconds: float, names: list[str], tmp: Path) -> dict[str, Any]:
    """The loop on the ``serial`` backend against ``hbox emulate`` (1 kHz), one set after another
    deployed into the running loop; the ``body`` channel of the telemetry per set."""
    from hapticbox.target.device import registry as devices

    link = tmp / "link"
    emu = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hapticbox.host.cli.main",
            "emulate",
            "--link",
            str(link),
            "--set",
            "sim.operator.script=regions",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    try:
        assert emu.stdout is not None
        for line in emu.stdout:  # the emulator prints "-> LINK" when the pty is there
            if "->" in line:
                break
        serial = {
            "device.name": "serial",
            "device.arg": str(link),
            "device.settings.watchdog_ms": 50.0,
            "device.settings.stall_periods": 200,
            "loop.overrun_storm": 10000,
        }
        first = base_set({**(CONFIGS[names[0]] or {}), **serial})
        dev = devices.create(first)
        dev.open()
        loop = Loop(dev, first, realtime=False)
        rate = first.loop.rate
        n = int(seconds * rate)
        out: dict[str, Any] = {"seconds": seconds, "rate": rate, "configs": {}}
        faults: list[str] = []
        out["restarts"] = faults
        split_read = array("q", bytes(8 * n))
        split_commit = array("q", bytes(8 * n))
        gc.collect()
        gc.freeze()
        gc.disable()
        loop.clock.start()
        loop.start()
        try:
            for rev, name in enumerate(names, start=2):
                if name != names[0]:
                    loop.deploy(base_set({**(CONFIGS[name] or {}), **serial}), rev)
                faults.append(_restart(loop))
                for k in range(200):  # settle after a deploy
                    if k % 50 == 0:
                        loop.heartbeat()
                    loop.tick()
                seq0 = loop.ring.write_seq
                for k in range(n):
                    if k % 50 == 0:
                        loop.heartbeat()
                    loop.tick()
                rows = loop.ring.latest(n)
                body = rows[:, INDEX["body"]] * 1e9  # s → ns
                running = rows[:, INDEX["safety_state"]] == 1.0
                out["configs"][name] = {
                    **pcts(body[running]),  # a faulted tick skips the work: not counted
                    "running": float(np.mean(running)),
                    "ticks": loop.ring.write_seq - seq0,
                    "fault_after": loop.safety.fault.name,
                    "device_fault": dev.fault_reason,
                }
                print(f"serial: {name} done", file=sys.stderr, flush=True)
            # the device's own read and commit, timed alone inside ticks' rhythm
            read, commit = dev.read, dev.commit
            clock = time.perf_counter_ns
            for i in range(n):
                loop.clock.wait()
                t0 = clock()
                read()
                t1 = clock()
                commit()
                split_read[i] = t1 - t0
                split_commit[i] = clock() - t1
            out["device_read"] = pcts(split_read)
            out["device_commit"] = pcts(split_commit)
        finally:
            gc.enable()
            gc.unfreeze()
            loop.shutdown()
            loop.clock.stop()
            dev.close()
        return out
    finally:
        emu.terminate()
        try:
            emu.wait(10)
        except subprocess.TimeoutExpired:
            emu.kill()


def _restart(loop: Loop) -> str:
    """A loop that faulted (a device watchdog trip on a loaded machine) is reset and started
    again before the next set is timed; what it had faulted on ("" if it ran)."""
    safety = loop.safety
    if safety.state == 1:
        return ""
    why = f"{safety.fault.name}: {loop.device.fault_reason}"
    loop.reset()
    loop.tick()
    loop.start()
    loop.tick()
    return why


# --- report -----------------------------------------------------------------------------
def machine_line() -> str:
    load = os.getloadavg()
    return (
        f"{platform.node()}: {os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"1-min load {load[0]:.2f} (5-min {load[1]:.2f}), "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )


def table(result: dict[str, Any]) -> str:
    r = result["replay"]
    b = r["baselines"]
    paced = f"ticks one period apart at {r['pace_hz']:g} Hz" if r["pace_hz"] else "back to back"
    if r["pace_hz"] and r.get("spin_ns") is not None:
        paced += f", spinning the last {r['spin_ns'] / 1e3:g} µs of each period"
    lines = [
        f"in-process replay device, {r['ticks']} ticks × {r['repeats']} repeats ({paced}; "
        "medians of each repeat's figure)",
        "",
        "| configuration | p50 µs | p99 µs | max µs | p50 / ref | p50 / ref paced | running |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, c in r["configs"].items():
        fault = f" ({', '.join(c['faults'])})" if c["faults"] else ""
        paced_ratio = f"{c['ratio_ref_paced_p50']:.2f}" if "ratio_ref_paced_p50" in c else ""
        lines.append(
            f"| {name} | {c['p50']:.1f} | {c['p99']:.1f} | {c['max']:.0f} | {c['ratio_ref_p50']:.2f} | "
            f"{paced_ratio} | {100 * c['running']:.0f} %{fault} |"
        )
    for k, what in (
        ("device", "replay device alone (read, write, commit)"),
        ("ref", "ref: 64 float multiply-adds"),
        ("ref_paced", "ref paced: the same, paced as the ticks"),
        ("empty", "empty: timer + empty call"),
    ):
        if k in b:
            lines.append(f"| *{what}* | {b[k]['p50']:.2f} | {b[k]['p99']:.2f} | {b[k]['max']:.0f} | | | |")
    st = result.get("steps")
    if st:
        lines += [
            "",
            "per step (one run; p50 / p99 µs; a timer between steps, so the sum exceeds a tick)",
            "",
            "| configuration | " + " | ".join(STEPS) + " | sum |",
            "|---|" + "---|" * (len(STEPS) + 1),
        ]
        for name, c in st.items():
            cells = " | ".join(f"{c[k]['p50']:.2f} / {c[k]['p99']:.1f}" for k in STEPS)
            lines.append(f"| {name} | {cells} | {c['sum']['p50']:.1f} / {c['sum']['p99']:.1f} |")
    s = result.get("serial")
    if s:
        lines += [
            "",
            f"serial backend over a pty to hbox emulate, {s['rate']:g} Hz, {s['seconds']:g} s per set "
            "(telemetry body: after the wait for the sample)",
            "",
            "| configuration | p50 µs | p99 µs | max µs | running | fault after |",
            "|---|---|---|---|---|---|",
        ]
        for name, c in s["configs"].items():
            lines.append(
                f"| {name} | {c['p50']:.1f} | {c['p99']:.1f} | {c['max']:.0f} | {100 * c['running']:.0f} % | "
                f"{c['fault_after']} {c['device_fault']} |"
            )
        for k in ("device_read", "device_commit"):
            d = s[k]
            lines.append(
                f"| *{k.replace('_', ' ')} alone* | {d['p50']:.1f} | {d['p99']:.1f} | {d['max']:.0f} | |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=5000, help="timed ticks per configuration and repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument(
        "--pace", type=float, default=0.0, help="start the ticks at this rate, Hz (0: back to back)"
    )
    ap.add_argument(
        "--spin-us",
        type=float,
        default=None,
        help="paced: spin this long before each deadline (default min(200 µs, T/2), the real-time clock's)",
    )
    ap.add_argument("--only", action="append", default=[], help="a configuration name's prefix (repeatable)")
    ap.add_argument("--serial", action="store_true", help="also the serial backend against hbox emulate")
    ap.add_argument("--serial-seconds", type=float, default=5.0)
    ap.add_argument("--cpu", type=int, default=None, help="pin this process to one CPU")
    ap.add_argument("--steps", action="store_true", help="also time each step of the tick (one run)")
    ap.add_argument("--fifo", action="store_true", help="run SCHED_FIFO 80, as the target's loop does")
    ap.add_argument("-o", "--out", type=Path, default=None)
    a = ap.parse_args(argv)
    if a.cpu is not None:
        os.sched_setaffinity(0, {a.cpu})
    if a.fifo:  # as the target's loop: SCHED_FIFO (root or CAP_SYS_NICE), so no other task preempts it
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    names = [n for n in CONFIGS if not a.only or any(n.startswith(p) for p in a.only)]
    if not names:
        ap.error(f"--only: no configuration starts with {a.only}; known: {list(CONFIGS)}")
    result: dict[str, Any] = {"machine_before": machine_line(), "argv": sys.argv[1:], "fifo": a.fifo}
    spin_ns = None if a.spin_us is None else round(a.spin_us * 1e3)
    result["replay"] = bench_replay(a.ticks, a.repeats, a.warmup, names, a.pace, spin_ns)
    if a.steps:
        trace = record_trace(a.warmup + a.ticks)
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            result["steps"] = {
                n: time_steps(base_set(CONFIGS[n]), trace, a.warmup, a.ticks, a.pace) for n in names
            }
        finally:
            gc.enable()
            gc.unfreeze()
    if a.serial:
        with tempfile.TemporaryDirectory() as tmp:
            result["serial"] = bench_serial(a.serial_seconds, names, Path(tmp))
    result["machine_after"] = machine_line()
    text = f"{result['machine_before']}\n\n{table(result)}\n\nafter: {result['machine_after']}\n"
    print(text)
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "results.md").write_text(text)
        (a.out / "results.json").write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
