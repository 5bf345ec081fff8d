"""``hbox stability``: the thesis' stability table beside the simulator's b_max, I_max and k_max.

``--operator all`` measures every configuration in the firm, light and released
cases and prints them side by side, the weakest case of each marked. The
computation is in :mod:`hapticbox.host.zwidth.table`.
"""

from __future__ import annotations

import argparse
import sys
import time

from hapticbox.host.cli.zwidth import batch_modes_text, rate_hz
from hapticbox.host.zwidth import cases, chatter, criterion, table


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "stability",
        help="the thesis' stability table (sec. 6.4) beside the simulator's limits",
        description=(
            "Print the thesis' results for open-loop impedance, impedance with force feedback and "
            "admittance beside the simulator's b_max, I_max and k_max for the same modes, with and without "
            "the passivity controller, for the thesis settings (kf_ca_thesis, K_p = -0.2) and for our best "
            "estimator. " + table.SETTINGS_TEXT + " Criterion: " + criterion.CRITERION_TEXT + ". "
            "Chatter detector: " + chatter.CRITERIA_TEXT + ". With --operator all: every configuration "
            "in the firm, light and released cases side by side. " + table.WEAKEST_TEXT + " Modes on the "
            "batch loop: " + batch_modes_text() + "."
        ),
    )
    p.add_argument(
        "--operator",
        default="firm",
        metavar="CASE",
        help=f"operator case: {', '.join(cases.cases())}, or all (every case side by side)",
    )
    p.add_argument(
        "--rate",
        type=rate_hz,
        default=None,
        metavar="HZ",
        help="loop rate (default: the set's, 1000 Hz); the estimators' per-sample tunings are re-derived "
        "for the period (hapticbox.host.zwidth.sweep.at_rate), the controllers and the passivity "
        "controller use 1/HZ",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    def progress(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    if args.operator == "all":
        multi = table.compute_all(progress=progress, rate=args.rate)
        print(table.render_all(multi))
        print()
        print(table.WEAKEST_TEXT)
        print(table.SETTINGS_TEXT.replace("operator case 'firm'", "operator cases firm, light, released"))
        print("Cases: " + "; ".join(f"{c.name}: {c.description}" for c in cases.cases().values()) + ".")
    else:
        cases.get(args.operator)
        rows = table.compute(case=args.operator, progress=progress, rate=args.rate)
        print(table.render(rows))
        print()
        print(table.SETTINGS_TEXT.replace("'firm'", repr(args.operator)))
    if args.rate is not None:
        print(f"Loop rate {args.rate:g} Hz (not 1 kHz as above), estimators re-derived for the period.")
    print(f"({time.perf_counter() - t0:.1f} s)")
    return 0
