"""``hbox foxglove [ID]``: a target's live telemetry, status, events and parameters in Foxglove.

Serves a Foxglove WebSocket (``hapticbox.host.foxglove.FoxgloveBridge``) on
``ws://127.0.0.1:8765`` by default until Ctrl-C (exit 130, after the server is stopped),
SIGTERM or ``--seconds`` (exit 0), and ends 1 when the target goes away. The server has no
authentication and a client may change the parameter set, so an address that is not loopback
is refused unless ``--listen-any`` says it is meant.
"""

from __future__ import annotations

import argparse
import ipaddress
import signal
import sys
import threading
from collections.abc import Callable

from hapticbox.common.errors import ParameterError
from hapticbox.host.cli.connect import add_network_options, check_positive, client, int_in, target_of
from hapticbox.host.foxglove import DEFAULT_HOST, DEFAULT_PORT, FoxgloveBridge

LAYOUT = "deploy/foxglove/hapticbox-layout.json"


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "foxglove",
        help="serve a target's live telemetry, status, events and parameters to Foxglove (WebSocket)",
        description="Serve a Foxglove WebSocket for one target: /telemetry (one message per tick, every "
        "channel a typed field with its unit), /status and /events, and the active parameter set in "
        "Foxglove's Parameters panel; an edit there goes through exactly what `hbox set` does, and a "
        "refused one is shown with the field and the reason. In Foxglove: Open connection → Foxglove "
        f"WebSocket → the URL printed; import the layout {LAYOUT}. Loopback only unless --listen-any.",
    )
    add_network_options(p)
    p.add_argument(
        "--host",
        default=DEFAULT_HOST,
        metavar="ADDR",
        help=f"address the WebSocket server binds (default {DEFAULT_HOST}: this machine only)",
    )
    p.add_argument(
        "--port",
        type=int_in(0, 65535),
        default=DEFAULT_PORT,
        metavar="N",
        help=f"TCP port (default {DEFAULT_PORT}, Foxglove's; 0: any free port)",
    )
    p.add_argument(
        "--listen-any",
        action="store_true",
        help="allow --host to be an address other machines reach: anyone who can connect may then "
        "read the telemetry and change the parameter set (the server has no authentication)",
    )
    p.add_argument(
        "--every",
        type=int_in(1, 1000),
        default=1,
        metavar="N",
        help="send every N-th tick of telemetry (default 1: every tick)",
    )
    p.add_argument("--seconds", type=float, help="serve this long, then end (default: until Ctrl-C)")
    p.set_defaults(func=run)


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and the loopback addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:  # a name other than localhost: it may resolve anywhere
        return False


def check_bind(host: str, listen_any: bool) -> None:
    """Refuse a bind beyond loopback unless ``listen_any``, and say why."""
    if not host:
        raise ParameterError([("--host", "empty: give an address, e.g. 127.0.0.1")])
    if not listen_any and not is_loopback(host):
        raise ParameterError(
            [
                (
                    "--host",
                    f"{host!r} is not a loopback address: the Foxglove WebSocket has no authentication, "
                    "and whoever reaches it may read the telemetry and change the parameter set; "
                    "add --listen-any to serve it there anyway",
                )
            ]
        )


def run(args: argparse.Namespace) -> int:
    check_positive("--seconds", args.seconds)
    check_bind(args.host, args.listen_any)
    if args.listen_any and not is_loopback(args.host):
        print(
            f"hbox foxglove: warning: serving on {args.host} without authentication: anyone who "
            "reaches it may change the parameter set",
            file=sys.stderr,
        )
    with client(args) as c:
        target = target_of(c, args)
        stop, gone = threading.Event(), threading.Event()
        interrupted: list[int] = []

        def on_gone(_id: str) -> None:
            gone.set()
            stop.set()

        c.watch_liveliness(target, on_gone)
        with FoxgloveBridge(c, target, host=args.host, port=args.port, every=args.every) as bridge:
            print(f"{target}: Foxglove WebSocket on {bridge.url} (Ctrl-C to end)", flush=True)
            link = bridge.app_url()
            if link:
                print(f"  open in Foxglove: {link}", flush=True)
            print(f"  layout: {LAYOUT}", flush=True)
            restore = _stop_on_signals(stop, interrupted)
            try:
                stop.wait(args.seconds)
            finally:
                restore()
            applied, refused = bridge.sets_applied, bridge.sets_refused
    if gone.is_set():
        print(f"{target}: error: the target is gone (its liveliness token was withdrawn)", file=sys.stderr)
        return 1
    print(f"{target}: Foxglove server stopped ({applied} edits applied, {refused} refused)")
    return 130 if interrupted else 0  # Ctrl-C: 130, as every hbox command; SIGTERM: a clean stop


def _stop_on_signals(stop: threading.Event, interrupted: list[int]) -> Callable[[], None]:
    """SIGINT and SIGTERM set ``stop`` (SIGINT noted in ``interrupted``); the function returned
    puts the old handlers back. Only the main thread may set handlers: elsewhere, nothing."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def on_signal(signum: int, _frame: object) -> None:
        if signum == signal.SIGINT:
            interrupted.append(signum)
        stop.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}

    def restore() -> None:
        for sig, handler in old.items():
            signal.signal(sig, handler)

    return restore
