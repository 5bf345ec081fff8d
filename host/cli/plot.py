"""``hbox plot``: figures of a recording (PNG, PDF or SVG)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "plot",
        help="draw a recording's figures (motion, torques, safety, timing) as PNG, PDF or SVG",
        description=(
            "Read a telemetry recording (HDF5, also one cut short by a killed writer) and write "
            "four figures into DIR: position/velocity/acceleration estimated vs truth (or the monitor "
            "encoder), reference/commanded/output/measured torque, safety state and passivity "
            "energy/damping, and the loop-timing histograms with deadline misses marked (a recording of two "
            "targets, from `hbox record LEADER FOLLOWER`: first leader vs follower position, torques and "
            "tracking error on shared axes, then each target's four). Time is "
            "device time from the first sample; every new parameter-set revision (a deploy or a live "
            "`hbox set`) is marked on the time axes and the caption says what it changed. A damaged "
            "recording (cut short by a copy, a crash or a full disk; bytes changed) is refused within a "
            "second with a one-line error naming the damage: `hbox export --salvage` recovers the "
            "samples that are intact. A figure that cannot be written is an error naming the folder."
        ),
    )
    p.add_argument("recording", metavar="RUN.h5", help="recording to plot")
    p.add_argument("-o", "--output", default=".", metavar="DIR", help="output folder (default: .)")
    p.add_argument(
        "--format",
        choices=("png", "pdf", "svg"),
        default="png",
        help="file format of the figures (default png)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hapticbox.common.errors import RecordingError
    from hapticbox.host.cli import output
    from hapticbox.host.plots import plot_groups, plot_recording
    from hapticbox.host.recording import load, load_groups, recording_groups

    output.check_folder(args.output)
    groups = recording_groups(args.recording)
    recs = load_groups(args.recording) if groups else {"": load(args.recording)}
    try:
        if groups:
            paths = plot_groups(recs, Path(args.output), args.format)
        else:
            paths = plot_recording(recs[""], Path(args.output), args.format)
    except OSError as e:
        where = e.filename or args.output
        raise RecordingError(f"cannot write figures to {str(where)!r}: {e.strerror or e}") from None
    for group, rec in recs.items():
        note = "" if rec.complete else " (recording incomplete: writer did not close it)"
        if rec.damage:
            note += f" ({rec.damage})"
        who = f" {group}:" if group else ""
        print(
            f"{args.recording}:{who} {rec.n} samples, {rec.lost} lost in {len(rec.gaps)} gaps{note}",
            file=sys.stderr,
        )
    for path in paths:
        print(path)
    return 0
