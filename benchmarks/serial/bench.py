"""The serial device path, measured: hbox-target --device serial:LINK against the firmware core in
software-in-the-loop (the Emulator, in this process) behind a real pseudo-terminal.

    .venv/bin/python benchmarks/serial/bench.py [--seconds 100] [--rates 1000,2000,5000] [-o DIR]
        [--watchdog-ms 0|MS[,MS...]] [--rearm] [--watchdog-runs N]

For each rate: the emulator (simulated Haptic Box, operator script ``regions``, seed 0; the
firmware's default 3-period device watchdog) runs in this process, pinned to CPU 0; hbox-target
runs as a child process (its loop pins itself to the last CPU) with the thesis' disk set
(open-loop impedance, kf_ca_thesis), started with heartbeats from this process, for
``--seconds``. Reported, from the firmware's own counters: commands on time, late (answering an
older sample than the newest), missing (a device tick without a new command) per 10^5 ticks, and
device watchdog trips; from the target's telemetry: the loop body per tick (the target's Python
work: read the line, estimate, control, safety, write the COMMAND; the plant is in the other
process), and the lateness on the device's clock (samples queued × T). Then, at 1 kHz only, the
device-side watchdog's zeroing time on the device clock after a SIGKILL and after a SIGSTOP of
the target's loop process (three of each). The emulator also stamps each period's round trip
SAMPLE → COMMAND: from its write of the SAMPLE to the first bytes the target sends back (the
target's wake-up on the line, read, tick and write, and the pty both ways), waiting at most
0.9 T; a period with no answer by then is counted ("no answer in 0.9 T").

``--watchdog-ms 3,5,10,20,50`` runs every rate once per device watchdog (0: the firmware's
default, 3 periods). ``--rearm``: a device watchdog trip during the measured window is answered
by the bench as an operator would (hbox reset, which re-arms the device, then start), so the
window counts every trip instead of ending at the first latch; the trips are then the
firmware's ``watchdog_trips`` over the window. The emulator's device thread also records its
own wake-up lateness (how late after each period boundary the emulated timer "interrupt" ran),
and the load average is read before and after each run (other work on the machine shows there).

Writes DIR/results.md and DIR/results.json. This is not hardware: the line is a pty, the device
is the C core in a Python process; what it shows is the protocol's and the backend's behaviour
and the host's per-tick cost, not a UART's or a microcontroller's timing.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from hapticbox.common.errors import CommandRefusedError
from hapticbox.common.messages import CommandKind, TelemetryBatch
from hapticbox.common.netconfig import host_config
from hapticbox.common.params import ParameterSet
from hapticbox.host.bench.loop import loadavg, machine
from hapticbox.host.client import HostClient
from hapticbox.host.rig import free_port
from hapticbox.target.device.emulator import Emulator

ROOT = Path(__file__).resolve().parents[2]


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(x) for x in text]
    return out


def _emulator_set(rate: float) -> ParameterSet:
    return ParameterSet.default().with_values(
        {
            "loop.rate": rate,
            "sim.operator.script": "regions",
            "sim.plant.substeps": max(1, math.ceil(10000.0 / rate)),
        }
    )


def _target_set(
    rate: float, link: Path, watchdog_ms: float, stall_periods: int = 0, shared: bool = False
) -> ParameterSet:
    base = ParameterSet.load(ROOT / "deploy/params/thesis-disk-impedance.toml")
    if shared:  # a loaded shared machine: the device watchdog, not the loop's overload response
        base = base.with_values({"loop.overrun_storm": 10000, "safety.heartbeat_timeout": 2.0})
    return base.with_values(
        {
            "loop.rate": rate,
            "sim.plant.substeps": max(1, math.ceil(10000.0 / rate)),
            "device.name": "serial",
            "device.arg": str(link),
            "device.settings.watchdog_ms": watchdog_ms,
            # the host's own no-sample check: as long as the device's watchdog (3 periods by
            # default), unless told (--stall-periods)
            "device.settings.stall_periods": stall_periods or max(3, round(watchdog_ms * rate / 1000.0)),
        }
    )


class Target:
    def __init__(self, pset: ParameterSet, tmp: Path) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        f = tmp / "params.toml"
        f.write_text(pset.to_toml())
        exe = Path(sys.executable).parent / "hbox-target"
        self.proc = subprocess.Popen(
            ["taskset", "-c", "0-1", str(exe), "--id", "sb", "--listen", self.endpoint, "--params", str(f)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self.ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()
        if not self.ready.wait(60) or self.proc.poll() is not None:
            raise SystemExit("hbox-target did not start:\n" + "\n".join(self.lines))

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())
            if "ready" in line:
                self.ready.set()
        self.ready.set()

    def loop_pid(self) -> int:
        kids = _children(self.proc.pid)
        if not kids:
            raise SystemExit("no loop process under hbox-target")
        return kids[0]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def _watchdog_event(emu: Emulator, since: int, timeout: float = 10.0) -> float:
    rx = re.compile(r"watchdog tripped: outputs zeroed ([0-9.]+) ms")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for ev in emu.events[since:]:
            m = rx.search(ev.text)
            if m:
                return float(m.group(1))
        time.sleep(0.005)
    return math.nan


def _rearm_on_trip(c: HostClient, tripped: threading.Event, until: float, rearms: list[float]) -> None:
    """Until ``until`` (monotonic): on each device fault (a watchdog trip, or a re-arm that the
    device did not acknowledge because it tripped again), reset (re-arms the device) and start
    again, as an operator would; the monotonic times of the re-arms in ``rearms``."""
    while time.monotonic() < until:
        if not tripped.wait(0.05):
            continue
        tripped.clear()
        rearms.append(time.monotonic())
        _start(c)


def _start(c: HostClient) -> None:
    """Reset (re-arms a latched device) and start; retried while the target refuses the start."""
    c.command("sb", CommandKind.RESET, check=False)
    for _ in range(100):  # the start is refused until the target's view has left the fault
        time.sleep(0.02)
        if c.command("sb", CommandKind.START, check=False).ok:
            return


def run_rate(
    rate: float,
    seconds: float,
    tmp: Path,
    watchdog_runs: int,
    watchdog_ms: float,
    rearm: bool = False,
    stall_periods: int = 0,
    shared: bool = False,
) -> dict[str, Any]:
    link = tmp / f"link{int(rate)}"
    emu = Emulator(_emulator_set(rate), link=link, freeze_gc=False, measure_rtt=True).start()
    target = None
    try:
        for attempt in range(3):  # a loaded machine may not start the loop process in 30 s
            try:
                target = Target(_target_set(rate, link, watchdog_ms, stall_periods, shared), tmp)
                break
            except SystemExit as e:
                print(f"[serial bench] attempt {attempt + 1}: {e}", file=sys.stderr, flush=True)
                if attempt == 2:
                    raise
        if target is None:
            raise SystemExit("hbox-target did not start")
        rows: dict[str, list[np.ndarray]] = {"body": [], "lateness": [], "t": [], "state": []}
        seqs: list[tuple[int, int]] = []

        def on_batch(b: TelemetryBatch) -> None:
            seqs.append((b.seq, b.n))
            rows["body"].append(np.asarray(b.channels["body"]))
            rows["lateness"].append(np.asarray(b.channels["lateness"]))
            rows["t"].append(np.asarray(b.channels["t"]))
            rows["state"].append(np.asarray(b.channels["safety_state"]))

        with HostClient(host_config(connect=[target.endpoint]), timeout=5.0) as c:
            c.resolve("sb", timeout=10)
            c.subscribe_telemetry("sb", on_batch)
            events: list[str] = []
            tripped = threading.Event()

            def on_event(e: Any) -> None:
                events.append(f"{e.t:.3f} s {e.kind} {e.detail}")
                # a trip, a re-arm that failed, or another fault (a trip while already in fault
                # makes no new event: every fault is reset, so that the next trip is seen)
                if e.kind == "fault":
                    tripped.set()

            c.subscribe_events("sb", on_event)
            if rearm:  # a trip before the first start (while idle) is re-armed too
                _start(c)
            else:
                try:
                    c.command("sb", CommandKind.START)
                except CommandRefusedError as e:  # faulted before the window (e.g. a stall at boot)
                    raise SystemExit(f"[serial bench] {rate:g} Hz: {e} (--rearm resets such a fault)") from e
            c.start_heartbeat("sb")
            time.sleep(1.0)  # settle (pacing only)
            c0 = emu.counters()
            rtt0, unanswered0 = len(emu.round_trips()[0]), emu.round_trips()[1]
            late0 = emu._late_n  # wake-ups so far (the ring keeps the last 2^17)
            load0 = loadavg()
            rearms: list[float] = []
            if rearm:
                _rearm_on_trip(c, tripped, time.monotonic() + seconds, rearms)
            else:
                time.sleep(seconds)
            c1 = emu.counters()
            new = emu._late_n - late0
            wake = np.asarray(emu.wake_lateness()[-new:] if new > 0 else [])
            rtt, unanswered1 = emu.round_trips()
            rtt = rtt[rtt0:]
            load1 = loadavg()
            status = None
            wd: dict[str, list[float]] = {"sigkill": [], "sigstop": []}
            c.stop_heartbeat()
        ticks = c1["samples"] - c0["samples"]
        per = 1e5 / ticks if ticks else math.nan
        # the lists as they are now (a batch may still be arriving on zenoh's thread): the rows
        # every channel has
        k = min(len(v) for v in rows.values())
        body = np.concatenate(rows["body"][:k]) * 1e6 if k else np.zeros(0)
        late = np.concatenate(rows["lateness"][:k]) * 1e6 if k else np.zeros(0)
        states = np.concatenate(rows["state"][:k]) if k else np.zeros(0)
        running = states == 1
        gaps = sum(1 for (a, n), (b, _) in itertools.pairwise(seqs) if a + n != b)
        trips = [ev.t for ev in emu.events if "watchdog tripped" in ev.text]
        starts = [ev.t for ev in emu.events if "streaming: first sample" in ev.text]
        out = {
            "rate": rate,
            "watchdog_ms": watchdog_ms or 3e3 / rate,
            "first_trip_after_s": (trips[0] - starts[0]) if trips and starts else None,
            "seconds": seconds,
            "device_ticks": ticks,
            "cmd_on_time_per_1e5": (c1["cmd_on_time"] - c0["cmd_on_time"]) * per,
            "cmd_late_per_1e5": (c1["cmd_late"] - c0["cmd_late"]) * per,
            "cmd_missing_per_1e5": (c1["cmd_missing"] - c0["cmd_missing"]) * per,
            "watchdog_trips": c1["watchdog_trips"] - c0["watchdog_trips"],
            "rx_dropped": sum(c1[k] - c0[k] for k in ("rx_bad_cobs", "rx_bad_crc", "rx_truncated")),
            "body_us": _pcts(body[running]) if running.any() else {},
            "lateness_us": _pcts(late[running]) if running.any() else {},
            "running_share": float(running.mean()) if len(running) else 0.0,
            "telemetry_gaps": gaps,
            "target_events": events[:200],
            "load": [load0, load1],
            "status": repr(status) if status is not None else "",
            "emulator_tick_us": _pcts(np.asarray(emu.tick_costs()[0])),
            "rtt_us": _pcts(np.asarray(rtt)),
            "unanswered_per_1e5": (unanswered1 - unanswered0) * per,
            "emulator_step_us": _pcts(np.asarray(emu.tick_costs()[1])),
            "emulator_wake_late_us": _pcts(wake),
            "emulator_wake_late_over_us": {
                str(x): float(np.mean(wake > x)) * 1e5 if len(wake) else math.nan
                for x in (500, 1000, 2000, 3000, 5000, 10000)
            },
            "rearms": len(rearms),
            "stall_periods": stall_periods,
            "shared_machine_set": shared,
            "cmd_rejected_per_1e5": (c1.get("cmd_rejected", 0) - c0.get("cmd_rejected", 0)) * per,
        }
        if watchdog_runs:
            for kind in ("sigkill", "sigstop"):
                for _ in range(watchdog_runs):
                    target.close()
                    emu.close()
                    emu = Emulator(_emulator_set(rate), link=link).start()
                    target = Target(_target_set(rate, link, 0.0), tmp)
                    with HostClient(host_config(connect=[target.endpoint]), timeout=5.0) as c:
                        c.resolve("sb", timeout=10)
                        c.command("sb", CommandKind.START)
                        c.start_heartbeat("sb")
                        time.sleep(0.5)
                        since = len(emu.events)
                        pid = target.loop_pid()
                        os.kill(pid, signal.SIGKILL if kind == "sigkill" else signal.SIGSTOP)
                        wd[kind].append(_watchdog_event(emu, since))
                        if kind == "sigstop":
                            os.kill(pid, signal.SIGCONT)
                        c.stop_heartbeat()
            out["watchdog_zeroed_ms"] = wd
        return out
    finally:
        if target is not None:
            target.close()
        emu.close()


def _pcts(x: np.ndarray) -> dict[str, float]:
    if len(x) == 0:
        return {}
    return {
        "p50": float(np.percentile(x, 50)),
        "p99": float(np.percentile(x, 99)),
        "p99.9": float(np.percentile(x, 99.9)),
        "max": float(x.max()),
        "n": float(len(x)),
    }


def _wake_cell(w: dict[str, float]) -> str:
    if not w:
        return "—"
    return f"{w['p50']:.0f} / {w['p99']:.0f} / {w['p99.9']:.0f} / {w['max']:.0f}"


def _md(results: list[dict[str, Any]], cmd: str, mach: dict[str, Any]) -> str:
    lines = [
        "# Serial device path (software-in-the-loop on a pty)",
        "",
        f"`{cmd}`, {time.strftime('%Y-%m-%d %H:%M')}, {mach.get('cpus', '?')} CPUs, "
        f"Python {mach.get('python', '?')}.",
        "",
        "Plant: the simulated Haptic Box (default rigid plant), operator `regions`, seed 0, behind "
        "the firmware core (SIL) in `Emulator` (this process, CPU 0); target: hbox-target "
        "--device serial:LINK, thesis disk set (open-loop impedance, kf_ca_thesis), device watchdog "
        "as in the table (3 periods is the default), heartbeats from the bench. Counters are the "
        "firmware's, over the measured window (after 1 s of settling). Not hardware.",
        "",
        "| rate Hz | watchdog ms | ticks | on time /1e5 | late /1e5 | missing /1e5 | "
        "wd trips (first after s) | body p50/p99/max µs | lateness p99/max µs | running | "
        "emulator tick p50/p99 µs | SAMPLE→COMMAND p50/p99/max µs | no answer in 0.9 T /1e5 | "
        "device wake late p50/p99/p99.9/max µs | load 1 min (before, after) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        b, la, et, rt = r["body_us"], r["lateness_us"], r["emulator_tick_us"], r["rtt_us"]
        first = r["first_trip_after_s"]
        trips = f"{r['watchdog_trips']}" + (f" ({first:.2f})" if first is not None else "")
        cells = [
            f"{r['rate']:g}",
            f"{r['watchdog_ms']:g}",
            f"{r['device_ticks']}",
            f"{r['cmd_on_time_per_1e5']:.0f}",
            f"{r['cmd_late_per_1e5']:.1f}",
            f"{r['cmd_missing_per_1e5']:.1f}",
            trips,
            f"{b.get('p50', math.nan):.1f} / {b.get('p99', math.nan):.1f} / {b.get('max', math.nan):.0f}",
            f"{la.get('p99', math.nan):.0f} / {la.get('max', math.nan):.0f}",
            f"{r['running_share']:.3f}",
            f"{et.get('p50', math.nan):.0f} / {et.get('p99', math.nan):.0f}",
            f"{rt.get('p50', math.nan):.0f} / {rt.get('p99', math.nan):.0f} / {rt.get('max', math.nan):.0f}",
            f"{r['unanswered_per_1e5']:.0f}",
            _wake_cell(r.get("emulator_wake_late_us", {})),
            ", ".join(f"{x[0]:.1f}" for x in r["load"]) if r.get("load") else "?",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    for r in results:
        wd = r.get("watchdog_zeroed_ms")
        if wd:
            lines += [
                "",
                f"Device watchdog at {r['rate']:g} Hz, zeroing time on the device clock after the last "
                "valid command (ms): SIGKILL of the loop process "
                + ", ".join(f"{x:.3f}" for x in wd["sigkill"])
                + "; SIGSTOP "
                + ", ".join(f"{x:.3f}" for x in wd["sigstop"])
                + ".",
            ]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=100.0)
    ap.add_argument("--rates", default="1000,2000,5000")
    ap.add_argument("--watchdog-runs", type=int, default=3)
    ap.add_argument(
        "--watchdog-ms", default="0", help="device watchdog(s), comma-separated (0: 3 periods, the default)"
    )
    ap.add_argument(
        "--stall-periods", type=int, default=0, help="the target's no-sample fault (0: as the watchdog)"
    )
    ap.add_argument(
        "--shared-machine",
        action="store_true",
        help="target set with loop.overrun_storm 10000 and safety.heartbeat_timeout 2 (a loaded machine)",
    )
    ap.add_argument(
        "--rearm", action="store_true", help="reset and start again after each device watchdog trip"
    )
    ap.add_argument("-o", "--output", default=str(ROOT / "benchmarks/serial"))
    args = ap.parse_args()
    os.sched_setaffinity(0, {0})  # the emulator here, the target's loop on the other CPU
    sys.setswitchinterval(1e-4)  # the emulator's device thread shares this process's GIL
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        watchdogs = [float(x) for x in str(args.watchdog_ms).split(",")]
        rates = [float(x) for x in args.rates.split(",")]
        for i, (wd_ms, rate) in enumerate(itertools.product(watchdogs, rates)):
            wd_text = f"{wd_ms or 3e3 / rate:g} ms"
            print(
                f"[serial bench] {rate:g} Hz, device watchdog {wd_text}, for {args.seconds:g} s",
                file=sys.stderr,
                flush=True,
            )
            runs = args.watchdog_runs if i == 0 else 0
            stall, shared = args.stall_periods, args.shared_machine
            r = run_rate(rate, args.seconds, Path(tmp), runs, wd_ms, args.rearm, stall, shared)
            print(f"[serial bench] {json.dumps(r)[:400]}", file=sys.stderr, flush=True)
            results.append(r)
            # written after every run: a later run that fails leaves the earlier ones
            partial = {"machine": machine(), "results": results}
            (out / "results.json").write_text(json.dumps(partial, indent=1))
    cmd = "python benchmarks/serial/bench.py " + " ".join(sys.argv[1:])
    mach = machine()
    (out / "results.json").write_text(json.dumps({"machine": mach, "results": results}, indent=1))
    (out / "results.md").write_text(_md(results, cmd.strip(), mach))
    print((out / "results.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
