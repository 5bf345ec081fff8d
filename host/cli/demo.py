"""``hbox demo``: the whole system on the simulated device (see :mod:`hapticbox.host.demo`)."""

from __future__ import annotations

import argparse
import signal
from types import FrameType

from hapticbox.common.params import parse_assignments
from hapticbox.host.cli.connect import add_set_option
from hapticbox.host.demo import DEMO_SETS


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "demo",
        help="run the whole system on the simulated Haptic Box: target, scene, recording, plots",
        description="Start a simulated target, deploy the thesis' disk set, let the simulated "
        "operator grasp, turn, flick and release the knob, show the meshcat scene, record the run, "
        "write plots and print a summary: torques, safety faults, loop timing, and stability per operator "
        "phase (grasped, released) from the chatter detector. Exit status 1 if a safety fault occurred "
        "or a phase was unstable (e.g. chattered at the torque limit). Ctrl-C stops everything cleanly.",
    )
    p.add_argument(
        "--mode",
        choices=list(DEMO_SETS),
        default="impedance",
        help="control mode (default impedance): the matching set of deploy/params/",
    )
    p.add_argument("--seconds", type=float, default=30.0, help="how long to run, s (default 30)")
    p.add_argument(
        "-o",
        "--output",
        default="demo-out",
        metavar="DIR",
        help="where the recording and plots go (default demo-out)",
    )
    p.add_argument(
        "--format",
        choices=("png", "pdf", "svg"),
        default="png",
        help="file format of the plots (default png)",
    )
    p.add_argument("--no-browser", action="store_true", help="print the scene's URL, open nothing")
    p.add_argument(
        "--listen",
        default="127.0.0.1",
        metavar="HOST",
        help="the scene's web server address (default 127.0.0.1)",
    )
    p.add_argument(
        "--device",
        metavar="NAME[:ARG]",
        help="device backend for the target (default sim; e.g. serial:PATH for `hbox emulate`)",
    )
    add_set_option(p, "device.settings.watchdog_ms=20")
    p.set_defaults(func=run)


def _terminate(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    from hapticbox.host.cli import output
    from hapticbox.host.demo import run_demo

    overrides = parse_assignments(args.overrides)  # a bad --set is refused before anything starts
    output.check_folder(args.output)  # before the target starts, not after the run
    signal.signal(signal.SIGTERM, _terminate)  # cleanup runs as for Ctrl-C
    result = run_demo(
        args.mode,
        args.seconds,
        args.output,
        open_browser=not args.no_browser,
        listen=args.listen,
        device=args.device,
        fmt=args.format,
        overrides=overrides,
    )
    print(result.summary)
    print("plots: " + ", ".join(str(p) for p in result.plots))
    if result.interrupted:
        return 130  # Ctrl-C, as every hbox command: after the summary and the plots
    return 0 if result.samples and not result.faults and result.stable else 1
