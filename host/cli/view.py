"""``hbox view``: the case-study scene in a browser (meshcat), live or as a replay page;
``hbox view LEADER FOLLOWER``: a teleoperation's two knobs side by side and the follower's wall.

Ctrl-C (SIGINT) is noted by a handler and the command's wait polls the note, rather than raising
KeyboardInterrupt wherever the main thread happens to be (one that lands in a finalizer or a
weakref callback is swallowed by Python, and ``hbox record`` once never ended that way): the
scene, its server and (``--local``) the loop are closed, and the command exits 130.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Any

from hapticbox.common.errors import HapticBoxError, ParameterError
from hapticbox.host.cli.connect import add_zenoh_options, check_positive, client, int_in


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "view",
        help="show the virtual environment (knob, rack and pinion, mass, spring, damper) in meshcat",
        description=(
            "Draw the thesis' case-study scene (fig. 6.15) with meshcat. --local runs the simulated "
            "Haptic Box in this process (real-time loop, watchdog off, the set's operator script) and "
            "drives the live scene from its telemetry; the URL is printed. --replay writes a "
            "self-contained HTML animation of a recording, which opens offline. ID FOLLOWER (two "
            "targets: a teleoperation's leader and follower) draws both knobs side by side, each "
            "with its needle and torque bar, and the follower's simulated wall (sim.wall) at its "
            "angle. The meshcat server "
            "listens on 127.0.0.1 only unless --listen says otherwise, and dies with this command."
        ),
    )
    what = p.add_mutually_exclusive_group()
    what.add_argument(
        "device",
        nargs="?",
        metavar="ID",
        help="a target over Zenoh (may be omitted when exactly one is on the network)",
    )
    p.add_argument(
        "follower",
        nargs="?",
        metavar="FOLLOWER",
        help="a second target (a teleoperation's follower, ID its leader): both knobs side by side, "
        "the follower's simulated wall drawn at its angle",
    )
    what.add_argument("--local", action="store_true", help="simulate the device in this process")
    what.add_argument("--replay", metavar="RUN.h5", help="write an HTML animation of a recording")
    p.add_argument("-o", "--output", metavar="run.html", help="--replay: output page (default RUN.html)")
    p.add_argument("--fps", type=float, default=30.0, help="--replay: animation frames per second (30)")
    p.add_argument("--repeat", type=int, default=1, help="--replay: times the animation plays (1)")
    p.add_argument("--seconds", type=float, default=None, help="--local: run this long (default: until ^C)")
    p.add_argument("--params", metavar="FILE", help="--local: parameter set (default: the case study)")
    p.add_argument("--listen", default="127.0.0.1", metavar="HOST", help="web server address (127.0.0.1)")
    p.add_argument(
        "--port", type=int_in(1, 65535), default=None, help="web server port (default 7000 or next free)"
    )
    p.add_argument("--rate", type=float, default=60.0, help="scene refresh rate, Hz, ≥ 30 (default 60)")
    p.add_argument("--target", dest="target_flag", metavar="ID", help="the target id, as ID above")
    add_zenoh_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.replay:
        return _replay(args)
    if args.local:
        return _local(args)
    return _remote(args)


def _check_rate_and_seconds(args: argparse.Namespace) -> None:
    """--local and a target: a finite --rate ≥ 30 Hz, a finite --seconds > 0 when given."""
    if not (math.isfinite(args.rate) and args.rate >= 30):
        raise ParameterError(
            [("--rate", f"{args.rate!r} must be a finite number ≥ 30 (the scene refreshes at 30 Hz or more)")]
        )
    check_positive("--seconds", args.seconds)


class _CtrlC:
    """SIGINT is noted (a list append) while this is entered (main thread only; restored on
    exit); the command's wait polls :attr:`pressed`. The handler sets no threading.Event: one
    that lands while the main thread is inside that event's wait deadlocks on its lock (seen in
    ``hbox router``)."""

    def __init__(self) -> None:
        self._notes: list[int] = []
        self._previous: Any = None
        self._main = False

    @property
    def pressed(self) -> bool:
        return bool(self._notes)

    def __enter__(self) -> _CtrlC:
        self._main = threading.current_thread() is threading.main_thread()
        if self._main:
            self._previous = signal.signal(signal.SIGINT, lambda signum, _: self._notes.append(signum))
        return self

    def __exit__(self, *exc: object) -> None:
        if self._main:
            signal.signal(signal.SIGINT, self._previous)


def _remote(args: argparse.Namespace) -> int:
    import time

    from hapticbox.host.scene.live import LiveView, PairView

    _check_rate_and_seconds(args)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)
    with _CtrlC() as ctrl_c, client(args) as c:
        if args.device is not None and args.target_flag not in (None, args.device):
            raise ParameterError(
                [("--target", f"{args.target_flag!r} disagrees with the id {args.device!r}")]
            )
        target = c.resolve(args.device or args.target_flag, timeout=min(args.timeout, 2.0))
        view: LiveView | PairView
        if args.follower is not None:
            if args.follower == target:
                raise ParameterError([("FOLLOWER", f"{args.follower!r} is the leader too: name two targets")])
            follower = c.resolve(args.follower, timeout=min(args.timeout, 2.0))
            view = PairView(c, target, follower, listen=args.listen, port=args.port, rate=args.rate)
        else:
            view = LiveView(c, target, listen=args.listen, port=args.port, rate=args.rate)
        try:
            print(f"meshcat: {view.url}", flush=True)
            print(f"hbox view: {view.describe()}; Ctrl-C to stop", file=sys.stderr, flush=True)
            end = None if args.seconds is None else time.monotonic() + args.seconds
            shown = 0
            while (end is None or time.monotonic() < end) and not ctrl_c.pressed:
                time.sleep(0.1)
                if view.rebuilds != shown:
                    shown = view.rebuilds
                    print(
                        f"hbox view: revision {view.revision} applied to the scene",
                        file=sys.stderr,
                        flush=True,
                    )
                if view.error is not None:
                    raise HapticBoxError(f"scene update failed: {view.error!r}")
        finally:
            frames = view.frames
            view.close()
        interrupted = ctrl_c.pressed
    print(f"hbox view: {frames} scene frames, {view.rebuilds} rebuilds after deploys", file=sys.stderr)
    return 130 if interrupted else 0  # Ctrl-C: 130, as every hbox command


def _replay(args: argparse.Namespace) -> int:
    from hapticbox.host.scene.builder import write_static_html

    if not (math.isfinite(args.fps) and 0 < args.fps <= 240):
        raise ParameterError([("--fps", f"{args.fps!r} must be a finite number > 0 and ≤ 240")])
    if args.repeat < 1:
        raise ParameterError([("--repeat", f"{args.repeat!r} must be ≥ 1")])
    out = Path(args.output) if args.output else Path(args.replay).with_suffix(".html")
    from hapticbox.host.cli import output

    output.check_file(out)
    output.check_not_input(out, [args.replay])
    write_static_html(args.replay, out, fps=args.fps, repetitions=args.repeat)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def _terminate(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)


def _local(args: argparse.Namespace) -> int:
    from hapticbox.common.params import ParameterSet
    from hapticbox.host.scene.builder import Scene, case_study_set
    from hapticbox.host.scene.driver import RingFeeder, SceneDriver
    from hapticbox.host.scene.server import MeshcatServer
    from hapticbox.target.device.sim import SimDevice
    from hapticbox.target.loop.loop import Loop

    _check_rate_and_seconds(args)
    pset = ParameterSet.load(args.params) if args.params else case_study_set()
    pset = pset.with_values({"safety.watchdog": False})
    device = SimDevice(pset.sim, 1.0 / pset.loop.rate)
    loop = Loop(device, pset, realtime=True)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)  # finally-blocks run: the server is stopped
    sys.setswitchinterval(0.001)  # the host threads hand the GIL back to the loop quickly
    server = MeshcatServer(listen=args.listen, port=args.port).start()
    feeder: RingFeeder | None = None
    driver: SceneDriver | None = None
    failure: list[BaseException] = []

    def body() -> None:
        try:
            loop.run(seconds=args.seconds)
        except BaseException as e:
            failure.append(e)

    thread = threading.Thread(target=body, name="loop", daemon=True)
    ctrl_c = _CtrlC().__enter__()
    try:
        scene = Scene(server.visualizer(), pset)
        scene.build()
        print(f"meshcat: {server.web_url}", flush=True)
        print(
            f"hbox view: {pset.name or 'unnamed set'} ({pset.hash[:8]}), {pset.environment.kind}, "
            f"operator {pset.sim.operator.script}, listening on {args.listen} (server pid {server.pid})",
            file=sys.stderr,
            flush=True,
        )
        driver = SceneDriver(scene, rate=args.rate).start()
        feeder = RingFeeder(loop.ring, driver, rate=args.rate).start()
        loop.start()
        thread.start()
        while thread.is_alive() and not ctrl_c.pressed:
            thread.join(0.2)
            if driver.error is not None:
                raise HapticBoxError(f"scene update failed: {driver.error!r}")
        if failure:
            raise failure[0]
    finally:
        ctrl_c.__exit__()
        loop.request_exit()
        if thread.is_alive():
            thread.join(2.0)
        loop.shutdown()
        if feeder is not None:
            feeder.stop()
        if driver is not None:
            driver.stop()
        server.close()
        stats = loop.stats()
        frames = driver.frames if driver is not None else 0
        print(
            f"hbox view: {loop.ticks} ticks, {loop.misses} deadline misses, "
            f"max lateness {stats.get('lateness_max', 0.0) * 1e6:.0f} µs, {frames} scene frames",
            file=sys.stderr,
        )
    return 130 if ctrl_c.pressed else 0  # Ctrl-C: 130, as every hbox command
