"""``hbox router``: a Zenoh router session, for setups across machines."""

from __future__ import annotations

import argparse
import signal
import threading

import zenoh
from hapticbox.common.errors import NetworkError
from hapticbox.common.netconfig import _reason, endpoints_of, router_config
from hapticbox.host.cli.connect import check_positive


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
    stop = threading.Event()
    interrupted: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def on_sigint(*_: object) -> None:
        interrupted.append(signal.SIGINT)
        stop.set()

    signal.signal(signal.SIGINT, on_sigint)
    listen, _ = endpoints_of(config)
    print(f"hbox router: listening on {', '.join(listen)}; Ctrl-C to stop", flush=True)
    try:
        stop.wait(args.seconds)
    finally:
        session.close()  # type: ignore[no-untyped-call]
    return 130 if interrupted else 0  # Ctrl-C: 130, as every hbox command; SIGTERM: a clean stop
