"""``hbox export``: a recording in another format (CSV, or a trace in the public format).

A damaged recording (cut short by a copy, a crash or a full disk; bytes changed) is refused
with a one-line error within a second; ``--salvage`` writes instead the longest prefix of
samples that reads intact and says how many were recovered (see
:func:`hapticbox.host.recording.salvage_load` for how, and why h5py used to hang on such files).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hapticbox.common.errors import HapticBoxError, ParameterError
from hapticbox.host.cli import output
from hapticbox.host.cli.connect import positive_float


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "export",
        help="convert a recording (HDF5) to CSV, MCAP (Foxglove), or a trace for hbox estimate",
        description=(
            "--csv: the telemetry as CSV: '#' header comments (run attributes, units, software "
            "versions, every sequence gap), a header row (seq and the channels), then one row per "
            "sample; NaN is an empty field. --trace: the encoder columns (t, count, edge time "
            "stamps, and the truth of a simulator run) in the public trace format, which "
            "`hbox estimate` and `hbox bench estimators --trace` read; a recording with gaps is refused. "
            "--mcap: the same samples as MCAP, one JSON message per tick on /telemetry with its JSON "
            "Schema (units in it), the gaps on /gaps and the attributes as metadata, for Foxglove. "
            "A damaged recording (cut short, bytes changed) is refused with a one-line error naming "
            "the damage; --salvage recovers what it can. A failed write (a full disk) is an error "
            "naming the output, and leaves no partial file."
        ),
    )
    p.add_argument("recording", metavar="RUN.h5", help="recording to export")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--csv", action="store_true", help="write the telemetry as CSV")
    fmt.add_argument("--trace", action="store_true", help="write a trace in the public format")
    fmt.add_argument("--mcap", action="store_true", help="write MCAP (opens in Foxglove)")
    p.add_argument(
        "--counts-per-rev",
        type=positive_float,
        default=None,
        metavar="N",
        help="--trace: encoder counts per knob revolution (default: a simulator run's plant, else the "
        "Haptic Box's 14 222.2)",
    )
    p.add_argument(
        "--salvage",
        action="store_true",
        help="read what can be read of a damaged recording: the longest prefix of samples whose every "
        "chunk lies inside the file and passes its checksum (a channel with nothing readable is left "
        "out, gaps are recomputed from the sequence); prints how many samples were recovered",
    )
    p.add_argument(
        "-o",
        "--output",
        metavar="OUT.csv",
        help="output file ('-': stdout, for --csv and --trace; default: RUN.csv, or RUN.mcap, beside RUN.h5)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hapticbox.common import trace
    from hapticbox.common.errors import RecordingError
    from hapticbox.host.recording import export_csv, load, to_trace

    if not (args.csv or args.trace or args.mcap):
        raise HapticBoxError("choose a format: --csv or --trace (or --mcap)")
    cpr = args.counts_per_rev
    suffix = ".mcap" if args.mcap else ".csv"
    out = Path(args.output) if args.output else Path(args.recording).with_suffix(suffix)
    to_stdout = args.output == output.STDOUT
    if to_stdout and args.mcap:
        raise ParameterError([("-o", "'-': MCAP is binary: name a file (stdout takes --csv or --trace)")])
    if not to_stdout:
        output.check_file(out)  # before reading the recording, not after
        output.check_not_input(out, [args.recording])
    rec = load(args.recording, salvage=args.salvage)
    if args.salvage:
        if rec.n == 0:
            raise RecordingError(f"nothing could be salvaged from {args.recording!r}: {rec.damage}")
        what = rec.damage or "the file is intact"
        print(f"{args.recording}: salvaged {rec.n} of {rec.stored} samples ({what})", file=sys.stderr)
    if args.trace:
        trace.write(to_trace(rec, cpr), args.output if to_stdout else out)  # a failed write: named
    elif args.mcap:
        from hapticbox.host.mcap_export import export_mcap

        export_mcap(rec, out)  # a failed write: RecordingError naming the file, no partial file
    else:
        export_csv(rec, args.output if to_stdout else out)
    print(f"wrote {'stdout' if to_stdout else out}", file=sys.stderr)
    return 0
