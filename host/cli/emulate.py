"""``hbox emulate``: the simulated Haptic Box behind the real firmware core, on a pseudo-terminal.

Software-in-the-loop, not hardware: the firmware's C core runs natively
against the simulated plant, and a host opens ``--link`` as it would open a
serial port (e.g. ``hbox-target --device serial:PATH``).

SIGINT (Ctrl-C: exit code 130) and SIGTERM (a clean stop: 0) end it after the clean-up (the
emulator stopped, the link removed, the counters printed). Their handler only notes the signal
(a list append) and the main thread looks at the note every :data:`POLL` s: a handler that
set a ``threading.Event`` could deadlock, for the main thread waiting on that event holds the
event's (non-reentrant) lock for a moment inside ``Event.wait``, and a signal handled in that
moment then waits for it forever.
"""

from __future__ import annotations

import argparse
import math
import signal
import statistics
import time
from pathlib import Path
from types import FrameType

from hapticbox.common.params import ParameterSet, parse_assignments
from hapticbox.host.cli.connect import add_set_option, float_in
from hapticbox.target.device.emulator import Emulator

#: how often the main thread looks for a stop signal, s (a signal's handler runs at once; the
#: clean-up starts within this)
POLL = 0.1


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
    signals: list[int] = []  # the stop signals seen: the handler appends, the main thread reads

    def on_signal(signum: int, frame: FrameType | None) -> None:
        signals.append(signum)  # no lock, nothing raised: see the module's docstring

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
            end = math.inf if args.seconds is None else time.monotonic() + args.seconds
            while not signals and (left := end - time.monotonic()) > 0:
                time.sleep(min(POLL, left))  # a signal's handler runs in here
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
    return 130 if signal.SIGINT in signals else 0  # Ctrl-C: 130, as every hbox command; SIGTERM: a clean stop
