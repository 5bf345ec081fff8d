"""``hbox router``: a Zenoh router session, for setups across machines.

SIGINT (Ctrl-C: exit code 130) and SIGTERM (a clean stop: 0) end it once the session is
closed. Their handler only notes the signal (a list append: no lock, nothing raised) and the
main thread looks at the note every :data:`POLL` s. The handler used to set a
``threading.Event`` the main thread waited on, and could deadlock: ``Event.wait`` holds the
event's (non-reentrant) lock for a moment, and a signal handled in that moment waited for it
forever.
"""

from __future__ import annotations

import argparse
import math
import signal
import threading
import time
from types import FrameType

import zenoh
from hapticbox.common.errors import NetworkError
from hapticbox.common.netconfig import _reason, endpoints_of, router_config
from hapticbox.host.cli.connect import check_positive

#: how often the main thread looks for a stop signal, s (the clean-up starts within this)
POLL = 0.1


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "router",
        help="run a Zenoh router that targets and hosts connect to",
        description="Run a Zenoh router session listening on --listen, for setups across machines "
        "(deploy/zenoh/README.md); Ctrl-C (exit 130) or SIGTERM (exit 0) stops it.",
    )
    p.add_argument(
        "--listen",
        action="append",
        required=True,
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    p.add_argument("--seconds", type=float, help="stop after this long (default: until Ctrl-C)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_positive("--seconds", args.seconds)  # None: until Ctrl-C
    config = router_config(args.listen)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as e:
        raise NetworkError(f"cannot start the router on {', '.join(args.listen)}: {_reason(e)}") from None
    signals: list[int] = []  # the stop signals seen: the handler appends, the main thread reads

    def on_signal(signum: int, frame: FrameType | None) -> None:
        signals.append(signum)  # no lock, nothing raised: see the module's docstring

    main_thread = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)} if main_thread else {}
    try:
        listen, _ = endpoints_of(config)
        print(f"hbox router: listening on {', '.join(listen)}; Ctrl-C to stop", flush=True)
        end = math.inf if args.seconds is None else time.monotonic() + args.seconds
        while not signals and (left := end - time.monotonic()) > 0:
            time.sleep(min(POLL, left))  # a signal's handler runs in here
    finally:
        session.close()  # type: ignore[no-untyped-call]
        for s_, h in old.items():
            signal.signal(s_, h)
    return 130 if signal.SIGINT in signals else 0  # Ctrl-C: 130, as every hbox command; SIGTERM: a clean stop
