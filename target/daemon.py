"""``hbox-target``: the target daemon.

It owns the device and the real-time loop (in its own process, see
:mod:`hapticbox.target.loop.process`) and serves them on Zenoh: a
liveliness token, queryables for the parameter set, deploys and commands,
and publications of telemetry, status and events (see
:mod:`hapticbox.target.net.node`). It runs until SIGINT or SIGTERM, then
stops the loop with the outputs safe and withdraws its token.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence

from hapticbox.common import __version__
from hapticbox.common.errors import HapticBoxError
from hapticbox.common.params import ParameterSet


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hbox-target",
        description="hapticbox target daemon: owns the device and the real-time loop, serves them on Zenoh.",
    )
    p.add_argument("--version", action="version", version=f"hbox-target (hapticbox) {__version__}")
    p.add_argument("--id", default="sim", help="device id (default: sim)")
    p.add_argument(
        "--device",
        metavar="NAME[:ARG]",
        help="device backend and its argument, e.g. sim or serial:/dev/ttyACM0 "
        "(default: the set's [device] table, else sim); `hbox devices` lists them",
    )
    p.add_argument("--set", dest="params", metavar="FILE", help="parameter set (TOML) to start with")
    p.add_argument("--rate", type=float, help="loop rate, Hz (default: the set's loop.rate)")
    p.add_argument(
        "--clock",
        choices=["realtime", "virtual"],
        default="realtime",
        help="realtime (default) or virtual: as fast as possible, deterministic",
    )
    p.add_argument(
        "--zenoh",
        metavar="FILE",
        help="Zenoh JSON5 config (default: $HBOX_ZENOH_CONFIG, else listen on tcp/127.0.0.1:7447 only)",
    )
    p.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except HapticBoxError as e:
        print(f"hbox-target: error: {e}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    from hapticbox.common.keys import DeviceKeys
    from hapticbox.common.netconfig import endpoints_of, target_config
    from hapticbox.target.net.node import TargetNode
    from hapticbox.target.service import TargetDaemon

    DeviceKeys(args.id)  # validates the id before anything starts
    pset = ParameterSet.load(args.params) if args.params else ParameterSet.default()
    from hapticbox.target.device import registry

    if args.device is not None:
        pset = registry.apply(pset, args.device)
    registry.check(pset)  # the backend, its ARG and settings, before any process starts
    if args.rate is not None:  # keep the simulator at ≥ 10 kHz whatever the rate
        import math

        substeps = pset.sim.plant.substeps
        if math.isfinite(args.rate) and args.rate > 0:
            substeps = max(substeps, math.ceil(10000.0 / args.rate))
        pset = pset.with_values({"loop.rate": args.rate, "sim.plant.substeps": substeps})
    config = target_config(args.zenoh, listen=args.listen)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    daemon = TargetDaemon(args.id, pset, realtime=args.clock == "realtime")
    daemon.start()
    try:
        node = TargetNode(config, args.id, daemon)
    except BaseException:
        daemon.close()
        raise
    daemon.publish_telemetry = node.publish_telemetry
    daemon.publish_event = node.publish_event
    listen, _ = endpoints_of(config)
    print(
        f"hbox-target {args.id}: ready at {pset.loop.rate:g} Hz, {args.clock} clock, "
        f"listening on {', '.join(listen) or '(nothing)'}; set {pset.name or '(default)'} "
        f"{pset.hash[:12]}",
        flush=True,
    )
    info = daemon.loop.device_info
    if info is not None:
        print(
            f"hbox-target {args.id}: device {info.backend}"
            f"{':' + pset.device.arg if pset.device.arg else ''}: {info.counts_per_rev:.6g} counts/rev, "
            f"timebase {info.timebase_hz:g} Hz, {info.torque_per_volt:.6g} N·m/V, "
            f"±{info.reference_limit:g} V (≤ {info.torque_limit:.4g} N·m)"
            f"{', paces the loop' if info.paced else ''}",
            flush=True,
        )
    for line in daemon.report:
        print(f"hbox-target {args.id}: {line}", flush=True)
    try:
        while not stop.wait(0.5):
            if not daemon.loop.alive():
                why = (
                    f"stalled (no tick for {daemon.stall_timeout:g} s) and was killed"
                    if daemon.stalled
                    else "died"
                )
                print(f"hbox-target {args.id}: error: the loop process {why}", file=sys.stderr)
                return 1
    finally:
        node.close()
        daemon.close()
        print(f"hbox-target {args.id}: stopped", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
