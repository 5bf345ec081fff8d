"""``hbox trace``: encoder traces of the simulated Haptic Box, in the public CSV format."""

from __future__ import annotations

import argparse
import sys

from hapticbox.common import trace as tr
from hapticbox.common.params import OPERATOR_SCRIPTS, ParameterSet, parse_assignments
from hapticbox.host.cli import output
from hapticbox.host.cli.connect import add_set_option
from hapticbox.target.device.simtrace import profile_set, simulate


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "trace",
        help="simulate the knob moved by the operator (no control torque) and write a trace CSV",
        description=(
            "Run the simulated Haptic Box with the amplifier disabled while the simulated "
            "operator moves the knob along PROFILE, and write every tick in the public trace "
            "format: t, count, edge_time, edge_count, monitor_count, theta_true, omega_true, "
            "alpha_true (s, counts, rad, rad/s, rad/s² at the knob)."
        ),
    )
    p.add_argument(
        "--profile",
        default="regions",
        choices=OPERATOR_SCRIPTS,
        help="operator script (default: regions = standstill, low and high velocity)",
    )
    p.add_argument("--seconds", type=float, default=10.0, help="duration, s (default 10)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--params", metavar="FILE", help="parameter set (TOML) for plant and rate")
    add_set_option(p, "sim.plant.chain_compliance=true")
    p.add_argument("-o", "--output", required=True, metavar="TRACE.csv", help="output file ('-': stdout)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    output.check_file(args.output, stdout=True)  # before the simulation, not after it
    base = ParameterSet.load(args.params) if args.params else ParameterSet.default()
    if args.overrides:
        base = base.with_values(parse_assignments(args.overrides))
    pset = profile_set(args.profile, args.seed, base)
    trace = simulate(pset, args.seconds)
    tr.write(trace, sys.stdout if args.output == output.STDOUT else args.output)
    moved = (trace.count.max() - trace.count.min()) if len(trace) else 0
    where = "stdout" if args.output == output.STDOUT else args.output
    print(
        f"wrote {where}: {len(trace)} samples at {pset.loop.rate:g} Hz, profile "
        f"{args.profile}, seed {args.seed}, {moved} counts of travel",
        file=sys.stderr,
    )
    return 0
