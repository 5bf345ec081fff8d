"""``hbox-target``: the target daemon's command line.

The daemon (real-time loop, Zenoh queryables and telemetry) arrives with the
target-daemon issue; today this entry point parses its documented options,
answers ``--help`` and ``--version``, and refuses to run.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hapticbox.common import __version__


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hbox-target",
        description="hapticbox target daemon: owns the device and the real-time loop.",
    )
    p.add_argument("--version", action="version", version=f"hbox-target (hapticbox) {__version__}")
    p.add_argument("--id", default="sim", help="device id (default: sim)")
    p.add_argument("--device", default="sim", choices=["sim"], help="device backend")
    p.add_argument("--set", dest="params", metavar="FILE", help="parameter set (TOML)")
    p.add_argument("--rate", type=float, help="loop rate, Hz (default: the set's loop.rate)")
    p.add_argument("--clock", choices=["realtime", "virtual"], default="realtime")
    p.add_argument("--zenoh", metavar="FILE", help="Zenoh JSON5 config")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    build_parser().parse_args(argv)
    print(
        "hbox-target: the daemon is not available in this version yet (only --help and --version)",
        file=sys.stderr,
    )
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
