"""``hbox bench``: benchmarks run from the host, one sub-command each.

``hbox bench estimators`` runs every registered motion estimator over
simulated traces (or trace files) and writes a markdown table, a CSV of all
metrics and figures; the computation is in :mod:`hapticbox.host.bench.estimators`.
``hbox bench loop`` runs the daemon's real-time loop (``hbox-target`` as a child,
recorded by ``hbox record`` in another process) against same-run baselines; the
computation is in :mod:`hapticbox.host.bench.loop`.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from hapticbox.common.errors import ParameterError
from hapticbox.common.params import OPERATOR_SCRIPTS, ParameterSet, parse_assignments
from hapticbox.host.cli import output
from hapticbox.host.cli.connect import add_set_option, float_in, int_in


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "bench",
        help="benchmarks: `hbox bench estimators` (motion estimation), `hbox bench loop` (real-time loop)",
        description="Run a benchmark; see `hbox bench BENCH --help`.",
    )
    benches = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    _register_estimators(benches)
    _register_loop(benches)


_positive_float = float_in(0.0, 3600.0)  # seconds
_positive_int = int_in(1, sys.maxsize)


def _register_estimators(benches: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = benches.add_parser(
        "estimators",
        help="every motion estimator per region: RMS error, lag, standstill, cost",
        description=(
            "Run every registered estimator (or --estimators) over simulated traces (--profile, "
            "default 'regions') or trace files (--trace), on the trace as given and on a counts-only "
            "copy, and report per region (standstill, low, high velocity, from the ground truth) the "
            "velocity and acceleration RMS error, lag, false motion at standstill and cost per update. "
            "Writes DIR/results.md, DIR/metrics.csv and PNG figures. Progress goes to stderr."
        ),
    )
    p.add_argument(
        "--profile",
        action="append",
        choices=OPERATOR_SCRIPTS,
        metavar="NAME",
        help=f"operator script to simulate (repeatable; default regions unless --trace): "
        f"{', '.join(OPERATOR_SCRIPTS)}",
    )
    p.add_argument(
        "--trace", action="append", metavar="FILE", help="trace file in the public format (repeatable)"
    )
    p.add_argument("--seconds", type=_positive_float, default=20.0, help="simulated duration, s (default 20)")
    p.add_argument("--seed", type=int, action="append", help="simulator seed (repeatable; default 0)")
    p.add_argument("--params", metavar="FILE", help="parameter set (TOML) for the simulated plant and rate")
    add_set_option(p, "sim.plant.chain_compliance=true")
    p.add_argument(
        "--estimators",
        metavar="A,B,...",
        help="comma-separated subset of estimators (default: all registered)",
    )
    p.add_argument("--repeats", type=_positive_int, default=3, help="timed replays per estimator (default 3)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("-o", "--output", default="bench-estimators", metavar="DIR", help="output directory")
    p.set_defaults(func=run_estimators)


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces this run, rebuilt from the parsed flags."""
    parts = ["hbox", "bench", "estimators"]
    for p in args.profile or []:
        parts += ["--profile", p]
    for f in args.trace or []:
        parts += ["--trace", f]
    parts += ["--seconds", f"{args.seconds:g}"]
    for s in args.seed or [0]:
        parts += ["--seed", str(s)]
    if args.params:
        parts += ["--params", args.params]
    for o in args.overrides:
        parts += ["--set", o]
    if args.estimators:
        parts += ["--estimators", args.estimators]
    parts += ["--repeats", str(args.repeats)]
    if args.no_plots:
        parts.append("--no-plots")
    parts += ["-o", args.output]
    return " ".join(shlex.quote(p) for p in parts)


def run_estimators(args: argparse.Namespace) -> int:
    from hapticbox.host.bench import estimators as be

    t0 = time.perf_counter()
    output.check_folder(args.output)  # before the simulations, not after them
    names = [n.strip() for n in args.estimators.split(",") if n.strip()] if args.estimators else None
    be.select(names)  # refuse unknown names before simulating anything
    profiles: list[str] = list(args.profile or [])
    files: list[str] = list(args.trace or [])
    if not profiles and not files:
        profiles = ["regions"]
    seeds: list[int] = list(args.seed) if args.seed else [0]
    base = ParameterSet.load(args.params) if args.params else ParameterSet.default()
    if args.overrides:
        base = base.with_values(parse_assignments(args.overrides))
    cases = []
    for path in files:
        print(f"reading {path}", file=sys.stderr, flush=True)
        cases.append(be.file_case(path))
    for profile in profiles:
        for seed in seeds:
            print(f"simulating {profile}, seed {seed}, {args.seconds:g} s", file=sys.stderr, flush=True)
            cases.append(be.simulated_case(profile, args.seconds, seed, base))
    bench = be.run_bench(cases, names, repeats=args.repeats, progress=sys.stderr, command=_command(args))
    out = Path(args.output)
    written = be.write_all(bench, out, plots=not args.no_plots, progress=sys.stderr)
    for case in cases:
        if not case.trace.has_truth:
            print(
                f"{case.name}: no ground truth (theta_true/omega_true): RMS error, lag and standstill "
                "metrics are unavailable; estimates and figures only",
                file=sys.stderr,
            )
    print(
        f"wrote {len(written)} files to {out}/ (results.md, metrics.csv, {len(written) - 2} figures) "
        f"in {time.perf_counter() - t0:.1f} s",
        file=sys.stderr,
    )
    return 0


_rate = float_in(0.0, 20_000.0, unit="Hz")  # as loop.rate allows


_BASELINES = {
    "all": ("loop", "clock", "sleep"),
    "loop": ("loop",),
    "clock": ("clock",),
    "sleep": ("sleep",),
    "none": (),
}


def _register_loop(benches: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = benches.add_parser(
        "loop",
        help="the real-time loop as deployed: misses, lateness, body time, lost samples, vs baselines",
        description=(
            "Start hbox-target as a child process on a free loopback port (simulated device, watchdog "
            "on), start it with heartbeats from the bench, record its published telemetry with "
            "`hbox record` in another process, and report deadline misses (late > T/2), wake lateness "
            "p50/p99/p99.9/max, body time, samples lost in the recording, the machine's load and what "
            "the clock could set up. Then, for the same duration each, the baselines: the same loop "
            "process alone (no daemon, no Zenoh, no recorder), the real-time clock alone (no body) and a "
            "plain time.sleep loop, side by side "
            "as ratios. Writes DIR/results.md, DIR/results.json, DIR/lateness.png (and DIR/run.h5). "
            "Progress goes to stderr."
        ),
    )
    p.add_argument("--rate", type=_rate, default=1000.0, help="loop rate, Hz (default 1000)")
    p.add_argument(
        "--seconds", type=_positive_float, default=60.0, help="duration of each phase, s (default 60)"
    )
    p.add_argument(
        "--no-record",
        action="store_true",
        help="no `hbox record` process: the bench subscribes to the telemetry itself",
    )
    p.add_argument(
        "--clock",
        choices=["realtime", "virtual"],
        default="realtime",
        help="the loop's clock (default realtime)",
    )
    p.add_argument(
        "--baseline",
        choices=list(_BASELINES),
        default="all",
        help="same-run baselines: all (default), loop (the loop process alone), clock (the real-time "
        "clock alone, no body), sleep (a time.sleep loop), none",
    )
    p.add_argument(
        "--device",
        metavar="NAME[:ARG]",
        help="device backend of the target and the loop baseline (default sim; `hbox devices`)",
    )
    add_set_option(p, "device.settings.watchdog_ms=20")
    p.add_argument("--no-plots", action="store_true", help="skip the histogram PNG")
    p.add_argument("-o", "--output", default="bench-loop", metavar="DIR", help="output directory")
    p.set_defaults(func=run_loop)


def _loop_command(args: argparse.Namespace) -> str:
    parts = ["hbox", "bench", "loop", "--rate", f"{args.rate:g}", "--seconds", f"{args.seconds:g}"]
    if args.no_record:
        parts.append("--no-record")
    if args.clock != "realtime":
        parts += ["--clock", args.clock]
    if args.baseline != "all":
        parts += ["--baseline", args.baseline]
    if args.device is not None:
        parts += ["--device", args.device]
    for o in args.overrides:
        parts += ["--set", o]
    if args.no_plots:
        parts.append("--no-plots")
    parts += ["-o", args.output]
    return " ".join(shlex.quote(p) for p in parts)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def run_loop(args: argparse.Namespace) -> int:
    import signal

    from hapticbox.host.bench import loop as bl

    if args.clock == "virtual" and args.baseline == "clock":
        raise ParameterError(
            [("--baseline", "clock measures the real-time clock: it needs --clock realtime")]
        )
    if args.device is not None:
        from hapticbox.target.device import registry

        registry.parse(args.device)  # an unknown backend is refused before anything starts
    overrides = parse_assignments(args.overrides)
    bl.bench_params(args.rate, args.device, overrides)  # a bad --set is refused before anything starts
    output.check_folder(args.output)
    signal.signal(signal.SIGTERM, _interrupt)  # stop the children (target, recorder) on the way out
    out = Path(args.output)
    bench = bl.run_bench(
        args.rate,
        args.seconds,
        out,
        record=not args.no_record,
        clock=args.clock,
        baselines=_BASELINES[args.baseline],
        command=_loop_command(args),
        progress=sys.stderr,
        device=args.device,
        overrides=overrides,
    )
    written = bl.write_all(bench, out, plots=not args.no_plots)
    target = bench.phase("target")
    met = target is not None and bl.goal_met(target.stats)
    print(
        f"wrote {', '.join(p.name for p in written)} to {out}/ in {bench.wall:.1f} s; goal (0 misses, "
        f"p99.9 ≤ 50 µs) {'met' if met else 'NOT met'} by the target",
        file=sys.stderr,
    )
    return 0
