"""``hbox scope``: a live terminal view of chosen telemetry channels.

Ctrl-C (SIGINT) ends it with exit code 130 once its subscription and session are closed. The
SIGINT handler only notes the signal (a list append: no lock, nothing raised) and the refresh
loop checks the note, rather than a KeyboardInterrupt raised wherever the main thread happens
to be: one that lands in a garbage-collector or weakref callback is "ignored" by Python, and
the scope then never ended (the hang ``hbox record`` had).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

import numpy as np
from hapticbox.common.errors import ParameterError
from hapticbox.common.messages import TelemetryBatch
from hapticbox.common.telemetry import CHANNELS, NAMES
from hapticbox.host.cli.connect import add_network_options, check_positive, client, target_of

DEFAULT = "t,position,velocity,tau_ref,tau_out,tau_meas,safety_state"
#: channels whose values are counts or codes (printed without decimals)
_INTEGER = frozenset(c.name for c in CHANNELS if c.dtype == "int64")


def _fmt(name: str, v: float) -> str:
    """A channel's latest value for the terminal: integers as such, time to the ms, others 4 digits."""
    if v != v:
        return "nan"
    if name in _INTEGER:
        return f"{int(v)}"
    if name == "t":
        return f"{v:.3f}"
    return f"{v:+.4g}"


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "scope",
        help="live terminal view of a target's telemetry channels",
        description="Show the latest value of some telemetry channels, refreshed --rate times a second, "
        "until Ctrl-C or --seconds (one line per refresh when stdout is not a terminal).",
    )
    add_network_options(p)
    p.add_argument(
        "--channels",
        default=DEFAULT,
        help=f"comma-separated channels (default {DEFAULT}); any of: {', '.join(NAMES)}",
    )
    p.add_argument("--rate", type=float, default=10.0, help="refreshes per second (default 10)")
    p.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    names = [n.strip() for n in args.channels.split(",") if n.strip()]
    bad = [n for n in names if n not in NAMES]
    if bad or not names:
        raise ParameterError(
            [("--channels", f"unknown channel(s) {', '.join(bad) or '(none)'}; known: {', '.join(NAMES)}")]
        )
    if not (0.5 <= args.rate <= 60.0):
        raise ParameterError([("--rate", f"{args.rate!r} must be between 0.5 and 60")])
    check_positive("--seconds", args.seconds)  # None: until Ctrl-C
    latest: dict[str, float] = {}
    span: dict[str, tuple[float, float]] = {}
    lock = threading.Lock()
    count = [0]

    def on(batch: TelemetryBatch) -> None:
        with lock:
            for n in names:
                col = batch.channels.get(n)
                if col is not None and len(col):
                    latest[n] = float(col[-1])
                    span[n] = (float(np.nanmin(col)), float(np.nanmax(col)))
            count[0] += batch.n

    tty = sys.stdout.isatty()
    ctrl_c: list[int] = []  # SIGINTs seen: the handler appends, the loop reads (no lock taken)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, lambda signum, _: ctrl_c.append(signum)) if main_thread else None
    try:
        with client(args) as c:
            target = target_of(c, args)
            sub = c.subscribe_telemetry(target, on)
            end = None if args.seconds is None else time.monotonic() + args.seconds
            try:
                while not ctrl_c and (end is None or time.monotonic() < end):
                    time.sleep(1.0 / args.rate)  # a SIGINT's handler runs in here; the sleep goes on
                    sub.raise_identity_error()  # two sources publish for this id: say so, stop
                    with lock:
                        line = "  ".join(f"{n}={_fmt(n, latest.get(n, float('nan')))}" for n in names)
                        n = count[0]
                    out = f"{target} [{n} samples] {line}"
                    print(("\r" + out + "\x1b[K") if tty else out, end="" if tty else "\n", flush=True)
            finally:
                sub.close()
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if tty:
        print()
    if ctrl_c:
        return 130  # Ctrl-C, as every hbox command
    return 0 if count[0] else 1
