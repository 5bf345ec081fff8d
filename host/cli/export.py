"""``hbox export``: a recording in another format (CSV)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hapticbox.common.errors import HapticBoxError


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "export",
        help="convert a recording (HDF5) to CSV",
        description=(
            "Write a telemetry recording as CSV: '#' header comments (run attributes, software "
            "versions, every sequence gap), a header row (seq and the channels), then one row per "
            "sample. NaN is an empty field."
        ),
    )
    p.add_argument("recording", metavar="RUN.h5", help="recording to export")
    p.add_argument("--csv", action="store_true", help="write CSV (the only format so far)")
    p.add_argument("-o", "--output", metavar="OUT.csv", help="output file (default: RUN.csv beside RUN.h5)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hapticbox.host.recording import export_csv

    if not args.csv:
        raise HapticBoxError("choose a format: --csv")
    out = Path(args.output) if args.output else Path(args.recording).with_suffix(".csv")
    export_csv(args.recording, out)
    print(f"wrote {out}", file=sys.stderr)
    return 0
