"""``hbox zwidth``: sweep rendered (k, b, I) on the batch loop and map where the rendering is stable.

The computation is in :mod:`hapticbox.host.zwidth`; this module parses and
validates the command line, runs the sweep and writes DIR/zwidth.csv and
DIR/zwidth.png.
"""

from __future__ import annotations

import argparse
import csv
import shlex
import sys
import time
from pathlib import Path

from hapticbox.common.errors import ParameterError
from hapticbox.common.params import parse_assignments
from hapticbox.host.cli import output
from hapticbox.host.cli.connect import int_in
from hapticbox.host.zwidth import cases, criterion, grid, plot, sweep, theory
from hapticbox.target.batch.estimators import NAMES as BATCH_ESTIMATORS
from hapticbox.target.control import registry as modes


def batch_modes_text() -> str:
    """The modes the batch loop runs, and those it cannot, by name (for help texts)."""
    on = modes.batch_names()
    off = [n for n in modes.names() if n not in on]
    return ", ".join(on) + (f" (no batch-loop version, so not here: {', '.join(off)})" if off else "")


def batch_mode(name: str, option: str = "--mode") -> str:
    """``name`` if the batch loop can run that mode; else ParameterError naming the option and
    saying why (an unknown mode, or one without a batch-loop version)."""
    cls = modes.get(name, field=option)
    if not cls.batch:
        raise ParameterError(
            [
                (
                    option,
                    f"{name!r} has no batch-loop version (the batch loop runs "
                    f"{', '.join(modes.batch_names())}): run it on the real-time loop (hbox-target)",
                )
            ]
        )
    return name


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    lo = criterion.min_seconds()
    if not (lo <= v <= 60.0):
        raise argparse.ArgumentTypeError(f"{text!r} is out of range: must be ≥ {lo:g} and ≤ 60 s")
    return v


_workers = int_in(1, 256)


def rate_hz(text: str) -> float:
    """``--rate HZ``: a loop rate within loop.rate's rule (50 to 20 000 Hz)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (50.0 <= v <= 20000.0):
        raise argparse.ArgumentTypeError(f"{text!r} is out of range: must be ≥ 50 and ≤ 20000 Hz")
    return v


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "zwidth",
        help="Z-width sweep: which rendered k, b, I are stable (CSV + PNG map)",
        description=(
            "Sweep the rendered environment (a disk: tau_ref = I*acc + b*vel + k*theta) over a grid on the "
            "batch loop (the real-time loop vectorised over the grid, on the simulated Haptic Box) and "
            "classify every cell. Criterion: "
            + criterion.CRITERION_TEXT
            + ". Operator cases: "
            + "; ".join(f"{c.name}: {c.description}" for c in cases.cases().values())
            + ". Writes DIR/zwidth.csv (one row per cell: parameters, stable flag, metrics) and "
            "DIR/zwidth.png. Progress goes to stderr."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--mode", default="impedance", metavar="MODE", help="control mode: " + batch_modes_text())
    p.add_argument(
        "--estimator",
        choices=BATCH_ESTIMATORS,
        default="kf_ca_thesis",
        help="motion estimator (batch versions)",
    )
    p.add_argument(
        "--estimator-setting",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an estimator setting, e.g. q=1.0 (repeatable)",
    )
    p.add_argument(
        "--operator", default="firm", metavar="CASE", help=f"operator case: {', '.join(cases.cases())}"
    )
    p.add_argument(
        "--grid",
        required=True,
        metavar="SPEC",
        help="NAME=START:STOP:COUNT or NAME=VALUE, comma-separated, NAME in k (N·m/rad), b (N·m·s/rad), "
        "I (N·m·s²/rad); one or two swept, e.g. b=0:3:100,I=0:0.01:100",
    )
    p.add_argument(
        "--excitation",
        default="all",
        metavar="NAME",
        help="the case's excitations to run: all (a cell is stable only if stable for every one) or one "
        "by name (firm, light: flick, push, hard-push; released: flick, hard-flick, deflect)",
    )
    p.add_argument(
        "--seconds", type=_seconds, default=2.0, help="simulated seconds per cell (per excitation)"
    )
    p.add_argument("--passivity", action="store_true", help="enable the passivity controller")
    p.add_argument(
        "--kp", type=float, default=None, help="force-feedback gain K_p (default: the set's, -0.2)"
    )
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument("--workers", type=_workers, default=None, help="processes (default: up to the CPU count)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other parameter, e.g. sim.plant.chain_compliance=true",
    )
    p.add_argument(
        "--rate",
        type=rate_hz,
        default=None,
        metavar="HZ",
        help="loop rate (default: the set's, 1000 Hz); the estimator's per-sample tunings are re-derived "
        "for the period (hapticbox.host.zwidth.sweep.at_rate); --set loop.rate=HZ sets the rate alone",
    )
    p.add_argument(
        "--theory",
        action="store_true",
        help="draw the Colgate-Schenkel passivity boundary b_phys > k*T/2 + |b| (b_phys: the device's "
        "viscous friction, plus the grasp damping while the hand holds) and, for open-loop impedance on "
        "the rigid plant, the stability boundary of the linearised sampled loop (ZOH, current lag, the "
        "estimator's own transfer function; hapticbox.host.zwidth.theory)",
    )
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    batch_mode(args.mode)
    g = grid.parse(args.grid, "--grid")
    case = cases.get(args.operator)
    if args.excitation != "all":
        case.excitation(args.excitation)  # refused here, naming --excitation and the case's names
    settings = parse_assignments(args.estimator_setting)
    overrides = parse_assignments(args.set)
    if args.kp is not None and not -10.0 <= args.kp <= 10.0:
        raise ParameterError([("--kp", f"{args.kp!r} is out of range: must be ≥ -10 and ≤ 10")])
    cfg = sweep.Config(
        mode=args.mode,
        estimator=args.estimator,
        settings=settings,
        kp_force=args.kp,
        passivity=args.passivity,
        case=args.operator,
        seconds=args.seconds,
        seed=args.seed,
        overrides=overrides,
        rate=args.rate,
        excitation=args.excitation,
    )
    cfg.pset()  # refuses a bad set here, naming the field
    output.check_folder(args.output)  # before the sweep, not after it
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    cells = g.cells()

    def progress(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    res = sweep.run(cfg, cells, workers=args.workers, progress=progress)  # errors name their field
    wall = time.perf_counter() - t0
    m = res.metrics
    command = "hbox " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else "hbox zwidth"
    csv_path = out / "zwidth.csv"
    with open(csv_path, "w", newline="") as f:
        f.write("# hapticbox zwidth v1\n")
        f.write(f"# config={cfg.describe()}\n")
        f.write(f"# operator={cases.get(cfg.case).description}\n")
        f.write(f"# seconds={cfg.seconds}\n# criterion={criterion.CRITERION_TEXT}\n")
        f.write("# excitations=" + "; ".join(f"{e.name}: {e.description}" for e in cfg.excitations()) + "\n")
        f.write(f"# wall_s={wall:.3f}\n# command={command}\n")
        w = csv.writer(f)
        w.writerow(
            [
                "k",
                "b",
                "I",
                "stable",
                "valid",
                "excitation_rms",
                "tail_rms",
                "peak_velocity",
                "saturated_s",
                "tripped",
                "chatter_s",
                "decay_rate",
                "tail_peak",
                "excitation",
            ]
        )
        names = [e.name for e in cfg.excitations()]
        for i in range(res.cells["k"].size):
            w.writerow(
                [
                    repr(float(res.cells["k"][i])),
                    repr(float(res.cells["b"][i])),
                    repr(float(res.cells["I"][i])),
                    int(res.stable[i]),
                    int(res.valid[i]),
                    f"{m.excitation_rms[i]:.6g}",
                    f"{m.tail_rms[i]:.6g}",
                    f"{m.peak_velocity[i]:.6g}",
                    f"{m.saturated[i]:.4g}",
                    int(m.tripped[i]),
                    f"{m.chatter[i]:.4g}",
                    f"{m.decay_rate[i]:.4g}",
                    f"{m.tail_peak[i]:.6g}",
                    names[int(m.excitation[i])],
                ]
            )
    overlay = theory.overlay(cfg, g, progress) if args.theory else None
    png = plot.stability_map(res, g, out / "zwidth.png", overlay=overlay)
    n_st = int(res.stable.sum())
    progress(f"{n_st}/{res.stable.size} cells stable; {wall:.2f} s wall; wrote {csv_path} and {png}")
    return 0
