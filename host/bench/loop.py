"""The real-time loop bench: the daemon's 1 kHz loop as deployed, against same-run baselines.

Used by ``hbox bench loop``; the CLI only parses flags. One run has up to three
phases, one after the other, each lasting ``seconds``:

1. **target**: ``hbox-target`` as a child process on a free loopback port
   (simulated device, a parameter set with the watchdog on), started, with
   heartbeats from the bench, its telemetry published on Zenoh and recorded to
   ``DIR/run.h5`` by ``hbox record`` in another process (``record=False``: the
   bench subscribes itself and keeps only ``seq``, ``lateness`` and ``body``).
   Per-tick lateness and body time come from the recording; the daemon's
   status (its own counters) is read at the end.
2. **loop baseline**: the same loop (:class:`~hapticbox.target.loop.process.LoopProcess`,
   same set, same clock) with no daemon, no Zenoh, no telemetry publishing and
   no recorder: the bench drains the ring itself.
3. **clock baseline**: the real-time clock alone
   (:class:`~hapticbox.target.loop.clock.RealtimeClock`: sleep, spin, gc frozen,
   pinned, SCHED_FIFO) in a fresh process with no loop body at all: what the
   machine gives the best pacing the project has. Stalls seen here are not the
   loop's doing.
4. **sleep baseline**: a plain ``time.sleep`` pacing loop in a fresh process
   (no spin, no pinning, no SCHED_FIFO): what the machine gives a naive loop.

The machine is shared and noisy, so the baselines are measured in the same run
and reported beside the target as ratios. A stall is a tick late by more than
:data:`STALL` (0.5 ms); a deadline miss is a tick late by more than T/2 (the
loop's own definition). All statistics are plain functions of the lateness and
body arrays (:func:`lateness_stats`, :func:`body_stats`, :func:`count_misses`,
:func:`count_stalls`, :func:`stall_episodes`).
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import platform
import queue
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import LoopBenchError
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import INDEX, SafetyState
from hapticbox.host.launch import READY_TIMEOUT, TargetProcess, free_port

FloatArray = npt.NDArray[np.float64]

#: a tick later than this is a stall (s), whatever the period
STALL = 0.5e-3
#: lateness thresholds counted in the tables (s)
THRESHOLDS = (50e-6, 100e-6, 0.5e-3, 1e-3, 5e-3)
#: the goal this bench is judged against
GOAL_MISSES = 0
GOAL_P999 = 50e-6


# --------------------------------------------------------------------------- statistics
def percentiles(x: npt.ArrayLike, qs: Sequence[float] = (50.0, 99.0, 99.9)) -> dict[str, float]:
    """``{"p50": ..., "p99": ..., "p99.9": ...}`` of the finite values (NaN if there are none)."""
    a = np.asarray(x, dtype=np.float64)
    a = a[np.isfinite(a)]
    out: dict[str, float] = {}
    for q in qs:
        key = f"p{q:g}"
        out[key] = float(np.percentile(a, q)) if len(a) else math.nan
    return out


def count_misses(late: npt.ArrayLike, period: float) -> int:
    """Ticks late by more than half a period (the loop's deadline miss)."""
    a = np.asarray(late, dtype=np.float64)
    return int(np.count_nonzero(a > 0.5 * period))


def count_stalls(late: npt.ArrayLike, threshold: float = STALL) -> int:
    """Ticks late by more than ``threshold`` s."""
    a = np.asarray(late, dtype=np.float64)
    return int(np.count_nonzero(a > threshold))


def stall_episodes(late: npt.ArrayLike, threshold: float = STALL) -> list[tuple[int, int, float]]:
    """Runs of consecutive stalled ticks: ``(first index, ticks, worst lateness s)`` each."""
    a = np.asarray(late, dtype=np.float64)
    hit = a > threshold
    if not hit.any():
        return []
    edges = np.diff(np.concatenate([[0], hit.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    return [(int(s), int(e - s), float(a[s:e].max())) for s, e in zip(starts, ends, strict=True)]


def lateness_stats(late: npt.ArrayLike, period: float) -> dict[str, Any]:
    """Ticks, misses, stalls (> 0.5 ms, and their episodes), threshold counts, p50/p99/p99.9/max, mean."""
    a = np.asarray(late, dtype=np.float64)
    a = a[np.isfinite(a)]
    n = len(a)
    eps = stall_episodes(a)
    out: dict[str, Any] = {
        "ticks": n,
        "misses": count_misses(a, period),
        "stalls": count_stalls(a),
        "stall_episodes": len(eps),
        "worst_stalls": sorted((e[2] for e in eps), reverse=True)[:10],
        "over": {f"{t * 1e6:g}us": count_stalls(a, t) for t in THRESHOLDS},
        **percentiles(a),
        "max": float(a.max()) if n else math.nan,
        "mean": float(a.mean()) if n else math.nan,
    }
    return out


def body_stats(body: npt.ArrayLike) -> dict[str, float]:
    """p50/p99/p99.9/max and mean of the body times."""
    a = np.asarray(body, dtype=np.float64)
    a = a[np.isfinite(a)]
    return {
        **percentiles(a),
        "max": float(a.max()) if len(a) else math.nan,
        "mean": float(a.mean()) if len(a) else math.nan,
    }


def ratio(a: float, b: float) -> float:
    """``a / b``; inf if only ``b`` is 0, 1 if both are, NaN if either is NaN."""
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if b == 0:
        return 1.0 if a == 0 else math.inf
    return a / b


def goal_met(stats: Mapping[str, Any]) -> bool:
    """0 misses and p99.9 ≤ 50 µs."""
    return int(stats["misses"]) <= GOAL_MISSES and float(stats["p99.9"]) <= GOAL_P999


# --------------------------------------------------------------------------- the machine
def machine() -> dict[str, Any]:
    """CPU model, nproc, the CPUs this process may use, kernel, Python."""
    model = platform.processor() or "unknown"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return {
        "cpu_model": model,
        "nproc": os.cpu_count() or 0,
        "cpus_allowed": cpus,
        "kernel": platform.release(),
        "python": platform.python_version(),
        "hostname": socket.gethostname(),
    }


def cpu_times() -> dict[str, dict[str, float]]:
    """Per CPU (``cpu``, ``cpu0``, ...): steal, irq and softirq time so far, ms (from /proc/stat)."""
    out: dict[str, dict[str, float]] = {}
    with contextlib.suppress(OSError, ValueError):
        hz = float(os.sysconf("SC_CLK_TCK"))
        for line in Path("/proc/stat").read_text().splitlines():
            if not line.startswith("cpu"):
                continue
            f = line.split()
            v = [float(x) * 1e3 / hz for x in f[1:]]
            if len(v) >= 8:
                out[f[0]] = {"irq": v[5], "softirq": v[6], "steal": v[7]}
    return out


def cpu_delta(
    before: Mapping[str, Mapping[str, float]], after: Mapping[str, Mapping[str, float]]
) -> dict[str, dict[str, float]]:
    """``after − before`` of :func:`cpu_times`, per CPU and kind, ms."""
    return {
        c: {k: round(after[c][k] - before[c].get(k, 0.0), 1) for k in after[c]} for c in after if c in before
    }


def loadavg() -> list[float]:
    with contextlib.suppress(OSError, AttributeError):
        return [round(x, 2) for x in os.getloadavg()]
    return [math.nan] * 3


# --------------------------------------------------------------------------- results
@dataclass
class Phase:
    """One measured phase: its per-tick arrays, statistics and what the clock reported."""

    name: str
    description: str
    period: float
    seconds: float
    late: FloatArray = field(repr=False)
    body: FloatArray | None = field(default=None, repr=False)
    clock_report: list[str] = field(default_factory=list)
    load_before: list[float] = field(default_factory=list)
    load_after: list[float] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def stats(self) -> dict[str, Any]:
        return lateness_stats(self.late, self.period)

    @property
    def body_stats(self) -> dict[str, float] | None:
        return body_stats(self.body) if self.body is not None else None

    def summary(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "seconds": self.seconds,
            "lateness": self.stats,
            "body": self.body_stats,
            "clock_report": self.clock_report,
            "load_before": self.load_before,
            "load_after": self.load_after,
            **self.extra,
        }


@dataclass
class LoopBench:
    rate: float
    seconds: float
    clock: str
    command: str
    machine: dict[str, Any]
    phases: list[Phase]
    started: str = ""
    wall: float = 0.0

    def phase(self, name: str) -> Phase | None:
        return next((p for p in self.phases if p.name == name), None)

    def ratios(self) -> dict[str, dict[str, float]]:
        """The target phase over each baseline: misses, stalls, p50/p99/p99.9/max."""
        t = self.phase("target")
        out: dict[str, dict[str, float]] = {}
        if t is None:
            return out
        ts = t.stats
        for p in self.phases:
            if p is t:
                continue
            bs = p.stats
            out[f"target/{p.name}"] = {
                k: ratio(float(ts[k]), float(bs[k]))
                for k in ("misses", "stalls", "p50", "p99", "p99.9", "max")
            }
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "bench": "loop",
            "command": self.command,
            "started": self.started,
            "wall_s": round(self.wall, 1),
            "rate_hz": self.rate,
            "seconds": self.seconds,
            "clock": self.clock,
            "machine": self.machine,
            "goal": {"misses": GOAL_MISSES, "p99.9_s": GOAL_P999},
            "goal_met": {p.name: goal_met(p.stats) for p in self.phases},
            "phases": [p.summary() for p in self.phases],
            "ratios": self.ratios(),
        }


# --------------------------------------------------------------------------- running: helpers
def bench_params(
    rate: float, device: str | None = None, overrides: Mapping[str, Any] | None = None
) -> ParameterSet:
    """The default set at ``rate`` Hz, watchdog on, the operator moving the knob (``regions``),
    on ``device`` (``NAME[:ARG]``, default the simulator), then ``overrides`` (``--set``)."""
    values: dict[str, Any] = {"loop.rate": rate, "safety.watchdog": True, "sim.operator.script": "regions"}
    if device is not None:
        from hapticbox.target.device import registry

        values["device.name"], values["device.arg"] = registry.parse(device)
    pset = ParameterSet.default().with_values(values)
    return pset.with_values(dict(overrides)) if overrides else pset


def _say(progress: TextIO | None, text: str) -> None:
    if progress is not None:
        print(text, file=progress, flush=True)


def _reports_clock(line: str) -> bool:
    """A line of hbox-target's start report that says how its clock was set up."""
    return "scheduler:" in line or "virtual clock" in line


class _TargetProcess(TargetProcess):
    """``hbox-target`` as a child (:class:`~hapticbox.host.launch.TargetProcess`), with its clock report."""

    def __init__(self, device_id: str, endpoint: str, params_file: Path, clock: str) -> None:
        super().__init__(
            ["--id", device_id, "--listen", endpoint, "--params", str(params_file), "--clock", clock],
            error=LoopBenchError,
        )

    def wait_ready(self, timeout: float = READY_TIMEOUT) -> None:
        """Ready (see :meth:`TargetProcess.wait_ready`), then up to 5 s for its clock report."""
        super().wait_ready(timeout)
        self.wait_for(_reports_clock, 5.0)

    @property
    def clock_report(self) -> list[str]:
        out = []
        for line in self.lines:
            _, sep, rest = line.partition(": ")
            if (
                sep and rest.split(":", 1)[0] in ("gc", "cpu", "scheduler", "memory", "switch interval")
            ) or "virtual clock" in line:
                out.append(rest)
        return out


def _status(client: Any, target: str, timeout: float = 3.0) -> Any:
    """One Status from the target's status publication (None if none came)."""
    got: queue.SimpleQueue[Any] = queue.SimpleQueue()
    sub = client.subscribe_status(target, got.put)
    try:
        return got.get(timeout=timeout)
    except queue.Empty:
        return None
    finally:
        sub.close()


class _Collector:
    """Keeps ``seq``, ``lateness`` and ``body`` of every telemetry batch (the ``--no-record`` path)."""

    def __init__(self) -> None:
        self.parts: list[tuple[int, FloatArray, FloatArray]] = []

    def __call__(self, batch: Any) -> None:
        self.parts.append(
            (int(batch.seq), np.array(batch.channels["lateness"]), np.array(batch.channels["body"]))
        )

    def arrays(self) -> tuple[npt.NDArray[np.int64], FloatArray, FloatArray]:
        if not self.parts:
            return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
        seq = np.concatenate([s + np.arange(len(la), dtype=np.int64) for s, la, _ in self.parts])
        return seq, np.concatenate([p[1] for p in self.parts]), np.concatenate([p[2] for p in self.parts])


def lost_in(seq: npt.ArrayLike) -> tuple[int, int]:
    """``(samples lost, gaps)`` from forward jumps in a sequence of tick numbers."""
    s = np.asarray(seq, dtype=np.int64)
    if len(s) < 2:
        return 0, 0
    d = np.diff(s)
    jumps = d[d > 1] - 1
    return int(jumps.sum()), len(jumps)


# --------------------------------------------------------------------------- phase 1: the target
def run_target_phase(
    rate: float,
    seconds: float,
    out: Path,
    *,
    record: bool = True,
    clock: str = "realtime",
    progress: TextIO | None = None,
    device: str | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Phase:
    """The deployed loop: hbox-target, started, heartbeats, telemetry, ``hbox record`` in another process."""
    from hapticbox.common.messages import CommandKind
    from hapticbox.common.netconfig import host_config
    from hapticbox.host.client import HostClient
    from hapticbox.host.recording import load

    out.mkdir(parents=True, exist_ok=True)
    pset = bench_params(rate, device, overrides)
    params_file = out / "params.toml"
    params_file.write_text(pset.to_toml())
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    device_id = "bench"
    load_before = loadavg()
    cpu0 = cpu_times()
    _say(progress, f"[target] starting hbox-target on {endpoint} ({rate:g} Hz, {clock} clock)")
    target = _TargetProcess(device_id, endpoint, params_file, clock)
    extra: dict[str, Any] = {"endpoint": endpoint, "params_file": params_file.name}
    try:
        target.wait_ready()
        _say(progress, "[target] " + "; ".join(target.clock_report))
        with HostClient(host_config(None, connect=[endpoint]), timeout=5.0) as c:
            c.resolve(device_id, timeout=5.0)
            c.command(device_id, CommandKind.START)
            c.start_heartbeat(device_id)
            collector = _Collector()
            run_file = out / "run.h5"
            if record:
                cmd = [
                    sys.executable,
                    "-m",
                    "hapticbox.host.cli.main",
                    "record",
                    device_id,
                    "--connect",
                    endpoint,
                    "--seconds",
                    f"{seconds:g}",
                    "-o",
                    str(run_file),
                ]
                _say(progress, f"[target] recording {seconds:g} s with `hbox record` into {run_file}")
                rec = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 120)
                extra["recorder"] = {"returncode": rec.returncode, "output": rec.stdout.strip()}
                if rec.returncode != 0:
                    raise LoopBenchError(f"hbox record failed ({rec.returncode}): {rec.stderr.strip()}")
            else:
                _say(progress, f"[target] collecting {seconds:g} s of telemetry in the bench (no recorder)")
                sub = c.subscribe_telemetry(device_id, collector)
                time.sleep(seconds)
                sub.close()
            status = _status(c, device_id)
            hb = {"sent": c.heartbeats_sent, "failures": c.heartbeat_failures}
            c.stop_heartbeat()
            c.command(device_id, CommandKind.STOP, check=False)
    finally:
        code = target.stop()
    load_after = loadavg()
    extra["cpu_ms"] = cpu_delta(cpu0, cpu_times())
    extra["target_exit"] = code
    extra["heartbeats"] = hb
    if status is not None:
        extra["status"] = {
            "state": status.state,
            "faults": list(status.faults),
            "ticks": status.loop.ticks,
            "misses": status.loop.misses,
            "lateness_p50": status.loop.lateness_p50,
            "lateness_p99": status.loop.lateness_p99,
            "lateness_max": status.loop.lateness_max,
            "body_p50": status.loop.body_p50,
            "body_max": status.loop.body_max,
        }
    if record:
        r = load(run_file)
        late, body = r.channels["lateness"], r.channels["body"]
        states = r.channels["safety_state"]
        extra["recording"] = {
            "file": run_file.name,
            "samples": r.n,
            "lost": r.lost,
            "gaps": len(r.gaps),
            "complete": r.complete,
        }
    else:
        seq, late, body = collector.arrays()
        lost, gaps = lost_in(seq)
        states = np.zeros(0)
        extra["recording"] = {"file": None, "samples": len(seq), "lost": lost, "gaps": gaps, "complete": True}
    if len(late) == 0:
        raise LoopBenchError("no telemetry arrived from the target")
    if len(states):
        extra["running_fraction"] = float(np.mean(states == float(SafetyState.RUNNING)))
    return Phase(
        "target",
        "hbox-target (daemon, Zenoh, telemetry published) started with heartbeats, "
        + ("recorded by `hbox record` in another process" if record else "telemetry collected by the bench"),
        1.0 / rate,
        seconds,
        late,
        body,
        target.clock_report,
        load_before,
        load_after,
        extra,
    )


# --------------------------------------------------------------------------- phase 2: the loop alone
def run_loop_phase(
    rate: float,
    seconds: float,
    *,
    clock: str = "realtime",
    progress: TextIO | None = None,
    device: str | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Phase:
    """The same loop process, no daemon, no Zenoh, no publishing, no recorder: the bench drains the ring."""
    from hapticbox.target.loop.process import LoopProcess

    pset = bench_params(rate, device, overrides)
    n = round(seconds * rate)
    late = np.full(n, np.nan)
    body = np.full(n, np.nan)
    i_late, i_body = INDEX["lateness"], INDEX["body"]
    load_before = loadavg()
    cpu0 = cpu_times()
    _say(progress, f"[loop] the loop process alone for {seconds:g} s (no telemetry, no recorder)")
    lp = LoopProcess(pset, realtime=clock == "realtime")
    k = 0
    lost = 0
    try:
        lp.start()
        lp.control.start()
        first: int | None = None
        end = time.monotonic() + seconds + 5.0
        while k < n and time.monotonic() < end:
            time.sleep(0.01)
            lp.control.heartbeat()
            start, rows = lp.ring.drain()
            if first is None:
                first = start
            m = min(len(rows), n - k)
            late[k : k + m] = rows[:m, i_late]
            body[k : k + m] = rows[:m, i_body]
            k += m
        lost = lp.ring.lost
        report = list(lp.report)
    finally:
        lp.close()
    return Phase(
        "loop",
        "the same loop process (same set, same clock), no daemon, no Zenoh, no recorder",
        1.0 / rate,
        seconds,
        late[:k],
        body[:k],
        report,
        load_before,
        loadavg(),
        {"ring_lost": lost, "cpu_ms": cpu_delta(cpu0, cpu_times())},
    )


# --------------------------------------------------------------------------- phase 3: the clock alone
def _clock_child(period: float, n: int, conn: multiprocessing.connection.Connection) -> None:
    from hapticbox.target.loop.clock import RealtimeClock

    late = np.empty(n)
    clock = RealtimeClock(period)
    clock.start()
    try:
        for i in range(n):
            late[i] = clock.wait()
    finally:
        clock.stop()
    conn.send((list(clock.report), late.tobytes()))
    conn.close()


def run_clock_phase(rate: float, seconds: float, *, progress: TextIO | None = None) -> Phase:
    """The real-time clock with no loop body, in a fresh process: the machine's floor."""
    n = round(seconds * rate)
    load_before = loadavg()
    cpu0 = cpu_times()
    _say(progress, f"[clock] the real-time clock alone (no body) for {seconds:g} s")
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_clock_child, args=(1.0 / rate, n, child), name="hbox-bench-clock", daemon=True)
    proc.start()
    child.close()
    try:
        if not parent.poll(seconds + 60.0):
            raise LoopBenchError("the clock baseline did not finish")
        report, data = parent.recv()
        late = np.frombuffer(data, dtype=np.float64).copy()
    finally:
        proc.join(5.0)
        if proc.is_alive():
            proc.terminate()
    return Phase(
        "clock",
        "the real-time clock alone (sleep + spin, gc frozen, pinned, FIFO) in its own process, no loop body",
        1.0 / rate,
        seconds,
        late,
        None,
        report,
        load_before,
        loadavg(),
        {"cpu_ms": cpu_delta(cpu0, cpu_times())},
    )


# --------------------------------------------------------------------------- phase 4: a plain sleep loop
def _sleep_child(period: float, n: int, conn: multiprocessing.connection.Connection) -> None:
    late = np.empty(n)
    perf = time.perf_counter
    sleep = time.sleep
    deadline = perf() + period
    for i in range(n):
        d = deadline - perf()
        if d > 0:
            sleep(d)
        now = perf()
        late[i] = now - deadline
        deadline += period
        if now - deadline > period:
            deadline = now + period  # re-anchor, as the real-time clock does
    conn.send_bytes(late.tobytes())
    conn.close()


def run_sleep_phase(rate: float, seconds: float, *, progress: TextIO | None = None) -> Phase:
    """``time.sleep`` pacing in a fresh process: no spin, no pinning, no SCHED_FIFO, gc on."""
    n = round(seconds * rate)
    load_before = loadavg()
    cpu0 = cpu_times()
    _say(progress, f"[sleep] a plain time.sleep loop for {seconds:g} s")
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_sleep_child, args=(1.0 / rate, n, child), name="hbox-bench-sleep", daemon=True)
    proc.start()
    child.close()
    try:
        if not parent.poll(seconds + 60.0):
            raise LoopBenchError("the sleep baseline did not finish")
        late = np.frombuffer(parent.recv_bytes(), dtype=np.float64).copy()
    finally:
        proc.join(5.0)
        if proc.is_alive():
            proc.terminate()
    return Phase(
        "sleep",
        "a plain time.sleep pacing loop in its own process (no spin, no pin, no FIFO, gc on)",
        1.0 / rate,
        seconds,
        late,
        None,
        ["time.sleep only: normal scheduling, not pinned, gc enabled"],
        load_before,
        loadavg(),
        {"cpu_ms": cpu_delta(cpu0, cpu_times())},
    )


# --------------------------------------------------------------------------- the whole bench
def run_bench(
    rate: float,
    seconds: float,
    out: Path,
    *,
    record: bool = True,
    clock: str = "realtime",
    baselines: Sequence[str] = ("loop", "clock", "sleep"),
    command: str = "",
    progress: TextIO | None = None,
    device: str | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> LoopBench:
    t0 = time.perf_counter()
    started = time.strftime("%Y-%m-%d %H:%M:%S %z")
    phases = [
        run_target_phase(
            rate,
            seconds,
            out,
            record=record,
            clock=clock,
            progress=progress,
            device=device,
            overrides=overrides,
        )
    ]
    _say(progress, "[target] " + _one_line(phases[-1]))
    if "loop" in baselines:
        phases.append(
            run_loop_phase(rate, seconds, clock=clock, progress=progress, device=device, overrides=overrides)
        )
        _say(progress, "[loop] " + _one_line(phases[-1]))
    if "clock" in baselines and clock == "realtime":
        phases.append(run_clock_phase(rate, seconds, progress=progress))
        _say(progress, "[clock] " + _one_line(phases[-1]))
    if "sleep" in baselines:
        phases.append(run_sleep_phase(rate, seconds, progress=progress))
        _say(progress, "[sleep] " + _one_line(phases[-1]))
    return LoopBench(
        rate, seconds, clock, command, machine(), phases, started=started, wall=time.perf_counter() - t0
    )


def _us(x: float) -> str:
    if math.isnan(x):
        return "—"
    return f"{x * 1e6:.1f}"


def _one_line(p: Phase) -> str:
    s = p.stats
    return (
        f"{s['ticks']} ticks, {s['misses']} misses, {s['stalls']} stalls > 0.5 ms; lateness p50 "
        f"{_us(s['p50'])} p99 {_us(s['p99'])} p99.9 {_us(s['p99.9'])} max {_us(s['max'])} µs"
    )


def _x(r: float) -> str:
    if math.isnan(r):
        return "—"
    if math.isinf(r):
        return "∞"
    return f"{r:.2f}×"


def markdown(bench: LoopBench, figures: Sequence[str] = ()) -> str:
    m = bench.machine
    lines = [
        "# Real-time loop bench",
        "",
        f"`{bench.command}`" if bench.command else "",
        "",
        f"Started {bench.started}, {bench.wall:.0f} s wall. {bench.rate:g} Hz, "
        f"{bench.seconds:g} s per phase, "
        f"{bench.clock} clock. Machine: `{m['cpu_model']}`, nproc {m['nproc']}, kernel {m['kernel']}, "
        f"Python {m['python']}.",
        "",
        f"Goal: {GOAL_MISSES} misses (late > T/2) and lateness p99.9 ≤ {GOAL_P999 * 1e6:g} µs.",
        "",
        "## Lateness (µs)",
        "",
        "| phase | ticks | misses | stalls > 0.5 ms (episodes) | > 50 µs | > 100 µs | p50 | p99 | p99.9 "
        "| max | load 1-min before → after | goal |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in bench.phases:
        s = p.stats
        lines.append(
            f"| {p.name} | {s['ticks']} | {s['misses']} | {s['stalls']} ({s['stall_episodes']}) | "
            f"{s['over']['50us']} | {s['over']['100us']} | {_us(s['p50'])} | {_us(s['p99'])} | "
            f"{_us(s['p99.9'])} | {_us(s['max'])} | {p.load_before[0]:.2f} → {p.load_after[0]:.2f} | "
            f"{'met' if goal_met(s) else 'not met'} |"
        )
    lines += [
        "",
        "## Body time (µs)",
        "",
        "| phase | p50 | p99 | p99.9 | max | mean |",
        "|---|---|---|---|---|---|",
    ]
    for p in bench.phases:
        b = p.body_stats
        if b is not None:
            lines.append(
                f"| {p.name} | {_us(b['p50'])} | {_us(b['p99'])} | {_us(b['p99.9'])} | {_us(b['max'])} | "
                f"{_us(b['mean'])} |"
            )
    ratios = bench.ratios()
    if ratios:
        lines += [
            "",
            "## Target over baselines (same run)",
            "",
            "| ratio | misses | stalls | p50 | p99 | p99.9 | max |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, r in ratios.items():
            lines.append(
                f"| {name} | {_x(r['misses'])} | {_x(r['stalls'])} | {_x(r['p50'])} | {_x(r['p99'])} | "
                f"{_x(r['p99.9'])} | {_x(r['max'])} |"
            )
    lines += ["", "## Phases", ""]
    for p in bench.phases:
        s = p.stats
        lines.append(f"- **{p.name}**: {p.description}. Clock: {'; '.join(p.clock_report) or '—'}.")
        if s["worst_stalls"]:
            lines.append(
                "  Worst stalls (ms): " + ", ".join(f"{w * 1e3:.2f}" for w in s["worst_stalls"]) + "."
            )
        rec = p.extra.get("recording")
        if rec:
            lines.append(
                f"  Recording: {rec['samples']} samples, {rec['lost']} lost in {rec['gaps']} gaps"
                + (f" ({rec['file']})" if rec.get("file") else " (collected by the bench)")
                + "."
            )
        st = p.extra.get("status")
        if st:
            lines.append(
                f"  Daemon status at the end: {st['state']}, {st['ticks']} ticks since start, "
                f"{st['misses']} misses, lateness max {_us(st['lateness_max'])} µs, body max "
                f"{_us(st['body_max'])} µs (last 10 000 ticks)"
                + (f", faults {', '.join(st['faults'])}" if st["faults"] else "")
                + "."
            )
        if "running_fraction" in p.extra:
            lines.append(f"  Ticks recorded in RUNNING: {100 * p.extra['running_fraction']:.1f} %.")
        if "heartbeats" in p.extra:
            hb = p.extra["heartbeats"]
            lines.append(f"  Heartbeats: {hb['sent']} sent, {hb['failures']} failed.")
        cpu = p.extra.get("cpu_ms")
        if cpu:
            lines.append(
                "  CPU time stolen by the hypervisor / in IRQs+softIRQs during the phase (ms): "
                + ", ".join(
                    f"{c} {v['steal']:g} / {v['irq'] + v['softirq']:g}" for c, v in cpu.items() if c != "cpu"
                )
                + "."
            )
        if "ring_lost" in p.extra:
            lines.append(f"  Ring rows lost: {p.extra['ring_lost']}.")
    for f in figures:
        lines += ["", f"![lateness histogram]({f})"]
    return "\n".join(lines).replace("\n\n\n", "\n\n") + "\n"


def histogram(bench: LoopBench, path: Path) -> Path:
    """Lateness histograms of every phase on log axes (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    allv = np.concatenate([p.late[np.isfinite(p.late)] for p in bench.phases])
    lo = max(float(np.min(allv[allv > 0])) if (allv > 0).any() else 1e-7, 1e-7)
    hi = max(float(np.max(allv)), 2 * lo)
    bins = np.logspace(math.log10(lo), math.log10(hi * 1.01), 120)
    for p in bench.phases:
        v = p.late[np.isfinite(p.late)]
        v = np.clip(v, lo, None)
        ax.hist(
            v * 1e6, bins=list(bins * 1e6), histtype="step", label=f"{p.name}: {_one_line(p)}", linewidth=1.2
        )
    ax.axvline(GOAL_P999 * 1e6, color="k", linestyle="--", linewidth=0.8, label="goal p99.9 50 µs")
    ax.axvline(0.5 / bench.rate * 1e6, color="r", linestyle=":", linewidth=0.8, label="deadline miss T/2")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wake lateness, µs")
    ax.set_ylabel("ticks")
    ax.set_title(f"{bench.rate:g} Hz, {bench.seconds:g} s per phase, {bench.clock} clock")
    ax.legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_all(bench: LoopBench, out: Path, *, plots: bool = True) -> list[Path]:
    """results.md, results.json and lateness.png into ``out``; the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    figs: list[str] = []
    if plots:
        written.append(histogram(bench, out / "lateness.png"))
        figs.append("lateness.png")
    (out / "results.json").write_text(json.dumps(_jsonable(bench.to_json()), indent=2) + "\n")
    (out / "results.md").write_text(markdown(bench, figs))
    return [out / "results.md", out / "results.json", *written]


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    return x


__all__ = [
    "LoopBench",
    "LoopBenchError",
    "Phase",
    "body_stats",
    "count_misses",
    "count_stalls",
    "goal_met",
    "lateness_stats",
    "lost_in",
    "machine",
    "markdown",
    "percentiles",
    "ratio",
    "run_bench",
    "stall_episodes",
    "write_all",
]
