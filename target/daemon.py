"""``hbox-target``: the target daemon.

It owns the device and the real-time loop (in its own process, see
:mod:`hapticbox.target.loop.process`) and serves them on Zenoh: a
liveliness token, queryables for the parameter set, deploys and commands,
and publications of telemetry, status and events (see
:mod:`hapticbox.target.net.node`). It runs until SIGINT or SIGTERM, then
stops the loop with the outputs safe and withdraws its token.

Shutdown is bounded. SIGTERM, SIGINT and SIGHUP end the daemon within
:data:`SHUTDOWN_DEADLINE` seconds whatever it is doing: the loop is stopped first
(zero torque), then the network face; if that has not finished by the deadline
(or on a second signal), the loop process is terminated (it zeroes its
outputs on SIGTERM), killed if need be, and the daemon exits at once. Output
that cannot be written (a closed pipe on stdout) is dropped, never a reason to
stop or to hang; and once the safe shutdown is done, the process does not wait
for threads the Zenoh runtime may have left behind.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any, TextIO

from hapticbox.common import __version__
from hapticbox.common.errors import HapticBoxError, ParameterError
from hapticbox.common.params import ParameterSet

#: seconds from a stop signal to the end of the process, at most (issue 14: 2 s)
SHUTDOWN_DEADLINE = 1.8
#: the signals that stop the daemon
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


def _say(text: str, stream: TextIO | None = None) -> None:
    """Print a line; a stream that cannot take it (a reader gone) is dropped, not raised."""
    out = stream if stream is not None else sys.stdout
    try:
        print(text, file=out, flush=True)
    except (OSError, ValueError):
        with contextlib.suppress(OSError):
            devnull = open(os.devnull, "w")  # noqa: SIM115 - lives as long as the process
            if out is sys.stderr:
                sys.stderr = devnull
            else:
                sys.stdout = devnull


class _Shutdown:
    """A stop signal's deadline: past it (or on a second signal) the loop is forced down and the
    process exits, whatever the rest of the shutdown is waiting for.

    The signal handler only stores numbers (no lock: a handler that took one the interrupted
    code holds would deadlock); a watcher thread, running from the start, acts on them, and
    stands down once the safe shutdown is done.
    """

    def __init__(self, deadline: float = SHUTDOWN_DEADLINE) -> None:
        self.deadline = deadline
        self.signals = 0
        self.signalled_at: float | None = None  # monotonic time of the first stop signal
        self.done = False  # the safe shutdown finished: nothing to force
        self.loop: Any = None  # the LoopProcess (its pid and segment are read when forcing)
        threading.Thread(target=self._watch, name="hbox-shutdown-deadline", daemon=True).start()

    @property
    def requested(self) -> bool:
        return self.signalled_at is not None

    def on_signal(self, signum: int, _frame: Any) -> None:
        self.signals += 1
        if self.signalled_at is None:
            self.signalled_at = time.monotonic()

    def _watch(self) -> None:
        while not self.done:
            time.sleep(0.02)  # a poll of two numbers, off every real-time path
            at = self.signalled_at
            if at is None or self.done:
                continue
            if self.signals >= 2:
                self.force("a second stop signal")
            if time.monotonic() - at > self.deadline:
                self.force(f"shutdown took over {self.deadline:g} s")

    def force(self, why: str) -> None:
        try:
            loop = self.loop
            pid = getattr(loop, "pid", None)
            if pid is not None and loop.alive():
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGTERM)  # the loop zeroes its outputs and exits
                for _ in range(100):
                    if not loop.alive():
                        break
                    time.sleep(0.001)
                else:
                    with contextlib.suppress(OSError):
                        os.kill(pid, signal.SIGKILL)
            segment = getattr(loop, "segment", "")
            if segment:
                from hapticbox.target.loop.process import SHM_DIR

                with contextlib.suppress(OSError):
                    (SHM_DIR / segment).unlink()
            _say(f"hbox-target: {why}: loop process ended, exiting now", sys.stderr)
        finally:
            os._exit(3)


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
    p.add_argument("--params", metavar="FILE", help="parameter set (TOML) to start with")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a field of the set, e.g. environment.stiffness=2 (repeatable); as in hbox. "
        "The old spelling --set FILE still loads a parameter file, with a deprecation note",
    )
    p.add_argument(
        "--data-dir",
        metavar="DIR",
        help="the only folder a deployed set may name files in (an operator script's csv, "
        "relative to DIR); without it a deployed set names no file at all",
    )
    p.add_argument(
        "--cpu",
        type=int,
        metavar="N",
        help="run the loop on CPU N (refused if another target's loop has it); default: the "
        "last CPU no other target's loop has",
    )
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
        "--tls",
        metavar="DIR",
        help="mutual TLS with access control from a certificate folder made by `hbox certs` "
        "(this target's id must have a certificate there); see deploy/zenoh/README.md",
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="allow listening on a non-loopback endpoint without --tls: anyone who can reach "
        "it can then move the motor",
    )
    p.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    return p


def main(argv: Sequence[str] | None = None, *, exit_guard: bool = True) -> int:
    """Run the daemon until a stop signal; its exit status.

    With ``exit_guard`` (the console script), once the safe shutdown is done the process ends
    within :data:`SHUTDOWN_DEADLINE` s even if a thread of the Zenoh runtime would keep the
    interpreter waiting (seen: the main thread stuck in ``threading._shutdown``).
    """
    args = build_parser().parse_args(argv)
    served = threading.Event()
    try:
        rc = _run(args, served)
    except HapticBoxError as e:
        _say(f"hbox-target: error: {e}", sys.stderr)
        rc = 2
    if exit_guard and served.is_set():
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        guard = threading.Timer(SHUTDOWN_DEADLINE, os._exit, args=(rc,))
        guard.daemon = True
        guard.start()
    return rc


def _initial_set(args: argparse.Namespace) -> ParameterSet:
    """``--params FILE`` (or the default set), then the ``--set KEY=VALUE`` overrides. A ``--set``
    without ``=`` is the old spelling of ``--params FILE``: taken, with a note."""
    from hapticbox.common.params import parse_assignments

    files = [o for o in args.overrides if "=" not in o]
    fields = [o for o in args.overrides if "=" in o]
    if files:
        if args.params is not None or len(files) > 1:
            raise ParameterError(
                [("--set", f"{files[-1]!r} is not KEY=VALUE (the set file is --params FILE)")]
            )
        _say(f"hbox-target: --set FILE is deprecated: use --params {files[0]}", sys.stderr)
        args.params = files[0]
    pset = ParameterSet.load(args.params) if args.params else ParameterSet.default()
    return pset.with_values(parse_assignments(fields)) if fields else pset


def _run(args: argparse.Namespace, served: threading.Event) -> int:
    from hapticbox.common.keys import DeviceKeys
    from hapticbox.target.net.node import TargetNode
    from hapticbox.target.service import TargetDaemon

    DeviceKeys(args.id)  # validates the id before anything starts
    data_dir = None
    if args.data_dir is not None:
        from pathlib import Path

        data_dir = Path(args.data_dir).resolve()
        if not data_dir.is_dir():
            raise ParameterError([("--data-dir", f"{args.data_dir!r} is not a folder")])
    pset = _initial_set(args)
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
    config = _network_config(args)
    shutdown = _Shutdown()
    for sig in STOP_SIGNALS:
        signal.signal(sig, shutdown.on_signal)
    daemon = TargetDaemon(args.id, pset, realtime=args.clock == "realtime", data_dir=data_dir, cpu=args.cpu)
    node = None
    shutdown.loop = daemon.loop  # from here a forced shutdown can end the loop process
    try:
        daemon.start()
        served.set()  # from here on a zenoh runtime exists: the exit guard applies
        node = TargetNode(config, args.id, daemon)
        daemon.publish_telemetry = node.publish_telemetry
        daemon.publish_event = node.publish_event
        _announce(args, pset, config, daemon)
        while not shutdown.requested:
            time.sleep(0.1)  # a signal's handler runs here; the watcher enforces the deadline
            if not shutdown.requested and not daemon.loop.alive():
                why = (
                    f"stalled (no tick for {daemon.stall_timeout:g} s) and was killed"
                    if daemon.stalled
                    else "died"
                )
                _say(f"hbox-target {args.id}: error: the loop process {why}", sys.stderr)
                return 1
    finally:
        daemon.close()  # the loop first: zero torque before anything else
        if node is not None:
            node.close(timeout=0.5)
        shutdown.done = True
        _say(f"hbox-target {args.id}: stopped")
    return 0


def _network_config(args: argparse.Namespace) -> Any:
    """The target's zenoh config: mutual TLS with ``--tls``; else plain, and then loopback only
    unless ``--insecure`` (said loudly)."""
    from hapticbox.common.netconfig import endpoints_of, is_loopback_endpoint, target_config

    if args.tls is not None:
        if args.zenoh is not None:
            raise ParameterError([("--tls", "cannot be used with --zenoh (--tls makes the whole config)")])
        from hapticbox.common.security import secure_config

        return secure_config("target", args.tls, args.id, listen=args.listen)
    config = target_config(args.zenoh, listen=args.listen)
    listen, connect = endpoints_of(config)
    # a plain link beyond loopback, listening or connecting (to a router): reachable by others.
    # A tls/ or quic/ endpoint of the user's own --zenoh file is taken as the user's choice.
    exposed = [
        ep
        for ep in [*listen, *connect]
        if not is_loopback_endpoint(ep) and not ep.startswith(("tls/", "quic/"))
    ]
    if exposed and not args.insecure:
        raise ParameterError(
            [
                (
                    "--listen",
                    f"{', '.join(exposed)} is a plain link beyond loopback, and without --tls "
                    "anyone there could move the motor: use --tls DIR (see `hbox certs`), or "
                    "--insecure to accept that",
                )
            ]
        )
    if exposed:
        _say(
            f"hbox-target {args.id}: WARNING: plain links on {', '.join(exposed)} without TLS "
            "(--insecure): anyone who can reach it can deploy sets and move the motor",
            sys.stderr,
        )
    return config


def _announce(args: argparse.Namespace, pset: ParameterSet, config: Any, daemon: Any) -> None:
    from hapticbox.common.netconfig import endpoints_of

    listen, _ = endpoints_of(config)
    _say(
        f"hbox-target {args.id}: ready at {pset.loop.rate:g} Hz, {args.clock} clock, "
        f"listening on {', '.join(listen) or '(nothing)'}; set {pset.name or '(default)'} "
        f"{pset.hash[:12]}"
    )
    info = daemon.loop.device_info
    if info is not None:
        _say(
            f"hbox-target {args.id}: device {info.backend}"
            f"{':' + pset.device.arg if pset.device.arg else ''}: {info.counts_per_rev:.6g} counts/rev, "
            f"timebase {info.timebase_hz:g} Hz, {info.torque_per_volt:.6g} N·m/V, "
            f"±{info.reference_limit:g} V (≤ {info.torque_limit:.4g} N·m)"
            f"{', paces the loop' if info.paced else ''}"
        )
    for line in daemon.report:
        _say(f"hbox-target {args.id}: {line}")
    stale = getattr(daemon.loop, "removed_segments", [])
    if stale:
        _say(f"hbox-target {args.id}: removed {len(stale)} shared-memory segment(s) of dead targets")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
