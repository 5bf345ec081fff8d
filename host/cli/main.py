"""``hbox``: the host command line.

Each command lives in its own module of this package and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable
``(args) -> int`` (the exit code). Expected errors are :class:`HapticBoxError`
and end in a one-line message and exit code 2; argparse's own usage errors
also exit 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from types import ModuleType

from hapticbox.common import __version__
from hapticbox.common.errors import HapticBoxError
from hapticbox.host.cli import (
    bench,
    certs,
    check,
    completion,
    connect,
    demo,
    devices,
    emulate,
    estimate,
    estimators,
    export,
    foxglove,
    identify,
    plot,
    record,
    router,
    scope,
    stability,
    targets,
    teleop,
    trace,
    view,
    zwidth,
)


def _commands() -> list[ModuleType]:
    return [
        demo,
        trace,
        estimate,
        estimators,
        devices,
        bench,
        zwidth,
        stability,
        identify,
        check,
        targets,
        teleop,
        record,
        scope,
        plot,
        export,
        foxglove,
        view,
        router,
        certs,
        emulate,
        completion,
    ]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hbox",
        description="hapticbox host: simulate, estimate, deploy, record and view a 1-DOF haptic device.",
    )
    parser.add_argument("--version", action="version", version=f"hbox (hapticbox) {__version__}")
    connect.add_global_network_options(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in _commands():
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        connect.merge_global_network_options(args, args.command)
        code: int = args.func(args)
        sys.stdout.flush()  # here, so that a reader gone is caught below, not at exit
    except HapticBoxError as e:
        print(f"hbox {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hbox {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `hbox estimators | head`: the reader left; not an error of ours
        _silence_stdout()
        return 141  # what a shell reports for SIGPIPE
    return code


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's final flush raises nothing either."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
