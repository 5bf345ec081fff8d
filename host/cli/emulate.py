"""``hbox emulate``: the simulated Haptic Box behind the real firmware core, on a pseudo-terminal.

Software-in-the-loop, not hardware: the firmware's C core runs natively
against the simulated plant, and a host opens ``--link`` as it would open a
serial port (e.g. ``hbox-target --device serial:PATH``).
"""

from __future__ import annotations

import argparse
import signal
import statistics
import threading
from pathlib import Path
from types import FrameType

from hapticbox.common.params import ParameterSet, parse_assignments
from hapticbox.host.cli.connect import add_set_option, float_in
from hapticbox.target.device.emulator import Emulator


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "emulate",
        help="run the simulated Haptic Box behind the real firmware core on a pty (software-in-the-loop)",
        description=(
            "Software-in-the-loop, not hardware: the firmware's C core (compiled natively) "
            "drives the simulated plant ([sim] of the parameter set: plant, operator script, "
            "faults, seed) and speaks the device protocol on a pseudo-terminal. LINK is made a "
            "symlink to it; open LINK as a serial port. Every device event is printed as it "
            "happens, with its device-clock time. Runs until Ctrl-C, SIGTERM or --seconds."
        ),
    )
    p.add_argument(
        "--link", required=True, metavar="PATH", help="symlink to the pty (a stale link is replaced)"
    )
    p.add_argument("--params", metavar="FILE", help="parameter set (TOML): [sim] and loop.rate")
    add_set_option(p, "sim.operator.script=release")
    p.add_argument(
        "--seconds",
        type=float_in(0.0, 1e7, unit="s"),
        metavar="S",
        help="stop after S seconds of wall time (default: run until Ctrl-C or SIGTERM)",
    )
    p.add_argument(
        "--truth", metavar="FILE", help="write the ground truth of every device period (trace CSV)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    base = ParameterSet.load(args.params) if args.params else ParameterSet.default()
    pset = base.with_values(parse_assignments(args.overrides)) if args.overrides else base
    stop = threading.Event()
    interrupted: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        if signum == signal.SIGINT:
            interrupted.append(signum)
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    def say(text: str) -> None:
        print(f"hbox emulate: {text}", flush=True)

    try:
        emu = Emulator(pset, Path(args.link), truth_file=args.truth, on_event=say, freeze_gc=True)
        with emu:
            say(f"{args.link} -> {emu.port}")
            b = emu.board
            say(
                f"software-in-the-loop device ({b['name']}): {b['counts_num']}/{b['counts_den']} counts/rev, "
                f"timer {b['timer_hz']} Hz, {emu.period * 1e3:g} ms own period, "
                f"{int(b['torque_unm_per_v']) * 1e-6:g} N·m/V, script {pset.sim.operator.script}"
            )
            emu.start()
            stop.wait(args.seconds)
            c = emu.counters()
            s = emu.stats()
            ticks, steps = emu.tick_costs()
        dropped = sum(
            c[k] for k in ("rx_bad_cobs", "rx_bad_crc", "rx_truncated", "rx_oversize", "rx_unknown_type")
        )
        say(
            f"closed after {s['ticks']} device periods ({s['late_wakes']} late wakes): "
            f"{c['samples']} samples, {c['rx_frames']} frames received, "
            f"{dropped} dropped, {c['watchdog_trips']} watchdog trips; {args.link} removed"
        )
        if ticks:
            own = sorted(t - p for t, p in zip(ticks, steps, strict=True))
            say(
                f"tick {statistics.median(ticks):.0f} µs median, of which plant.step "
                f"{statistics.median(steps):.0f} µs and the emulator's own work {own[len(own) // 2]:.0f} µs "
                f"(last {len(ticks)} ticks)"
            )
    finally:
        for s_, h in old.items():
            signal.signal(s_, h)
    return 130 if interrupted else 0  # Ctrl-C: 130, as every hbox command; SIGTERM: a clean stop
