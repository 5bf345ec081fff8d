"""``hbox estimate``: run one motion estimator over a trace file.

Reads a trace in the public format (:mod:`hapticbox.common.trace`), runs the
estimator chosen by name and ``--set key=value`` settings over every row, and
writes ``t,position,velocity,acceleration`` (rad, rad/s, rad/s² at the knob;
empty where the method gives no value). Ground-truth columns are not needed.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from typing import Any

from hapticbox.common import trace as trace_format
from hapticbox.common.errors import EstimatorError
from hapticbox.host.cli import output
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.base import SettingValue
from hapticbox.target.estimation.replay import replay, spec_of


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "estimate",
        help="run a motion estimator over a trace",
        description="Run one estimator over TRACE.csv and write t,position,velocity,acceleration. "
        "A trace that is not UTF-8 CSV text, or an output that cannot be written (a full disk), ends "
        "in a one-line error naming the file, exit code 2, and no partial output file.",
    )
    p.add_argument("trace", metavar="TRACE.csv", help="trace in the hapticbox trace v1 format")
    p.add_argument("--estimator", "-e", required=True, metavar="NAME", help="see `hbox estimators`")
    p.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an estimator setting (repeatable); values parse as bool, int, float or string",
    )
    p.add_argument("-o", "--output", required=True, metavar="OUT.csv", help="output CSV ('-': stdout)")
    p.set_defaults(func=run)


def parse_value(text: str) -> SettingValue:
    """``true``/``false`` → bool, then int, then float, else the string itself."""
    low = text.strip().lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def parse_settings(name: str, items: list[str]) -> dict[str, SettingValue]:
    info = registry.info(name)
    kinds = {s.name: s.kind for s in info.settings}
    out: dict[str, SettingValue] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise EstimatorError(
                [(f"estimator.{key or 'setting'}", f"{item!r} is not KEY=VALUE: write --set key=value")]
            )
        # a string setting takes the text as given ("5" stays a string)
        out[key] = raw.strip() if kinds.get(key) == "str" else parse_value(raw)
    return out


def _cell(x: float) -> str:
    return "" if math.isnan(x) else repr(float(x))


def run(args: argparse.Namespace) -> int:
    name: str = args.estimator
    output.check_file(args.output, stdout=True)  # before the replay, not after it
    output.check_not_input(args.output, [args.trace])
    settings = parse_settings(name, args.settings)
    tr = trace_format.read(args.trace)
    est = registry.make(name, spec_of(tr), settings)
    out = replay(est, tr)
    if args.output == "-":
        _write(sys.stdout, out.t, out.position, out.velocity, out.acceleration)
    else:  # a failed write names the file (TraceError) and leaves no partial file
        with trace_format.output(args.output) as f:
            _write(f, out.t, out.position, out.velocity, out.acceleration)
    return 0


def _write(f: Any, *cols: Any) -> None:
    w = csv.writer(f, lineterminator="\n")
    w.writerow(["t", "position", "velocity", "acceleration"])
    for row in zip(*cols, strict=True):
        w.writerow([_cell(float(x)) for x in row])
