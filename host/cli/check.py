"""``hbox check [ID]``: the guided self-test of the connected device (:mod:`hapticbox.host.check`).

Progress on stderr; the table (or ``--json``) on stdout; exit 0 only if no step failed.
"""

from __future__ import annotations

import argparse
import sys

from hapticbox.host.cli.connect import add_network_options, client, float_in, target_of


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "check",
        help="self-test the connected device: direction, counts/rev, transducer, lines, watchdog, timing",
        description=(
            "A guided self-test of a target's device with small, bounded excitation (±10 %% of "
            "safety.torque_limit, pulses of at most 0.5 s, the safety layer active throughout), played "
            "by the target's excitation mode. Checks the encoder's direction against the commanded "
            "torque (a swapped amplifier or encoder is a positive-feedback loop: it says which setting "
            "to flip), counts per revolution, the transducer's offset, sign and gain (held knob; the "
            "simulated hand holds it on the simulator), the e-stop and amplifier-fault lines (asks you "
            "to press them; --no-interactive skips), the device watchdog and the loop's timing. Keep "
            "your hand off the knob unless a step asks for it. The target must be idle; its parameter "
            "set is deployed back at the end (and on Ctrl-C, after a STOP). Exit 0 only if no step failed."
        ),
    )
    add_network_options(p)
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument(
        "--no-interactive",
        action="store_true",
        help="skip the steps that need the operator (e-stop and fault lines; the held knob on hardware)",
    )
    p.add_argument(
        "--no-transducer", action="store_true", help="the device has no torque transducer: skip its step"
    )
    p.add_argument(
        "--press-timeout",
        type=float_in(0.0, 600.0, unit="s"),
        default=20.0,
        metavar="S",
        help="how long an interactive step waits for you, s (default 20)",
    )
    p.add_argument(
        "--max-misses",
        type=float_in(0.0, 100.0, lo_open=False, unit="%"),
        default=1.0,
        metavar="PERCENT",
        help="the loop-timing step fails above this share of ticks missed (lateness > T/2), %% (default 1)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hapticbox.host.check import report
    from hapticbox.host.check.session import Check

    def progress(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    with client(args) as c:
        tid = target_of(c, args)
        check = Check(
            c,
            tid,
            interactive=not args.no_interactive,
            transducer=not args.no_transducer,
            press_timeout=args.press_timeout,
            max_miss_fraction=args.max_misses / 100.0,
            progress=progress,
        )
        try:
            result = check.run()
        except KeyboardInterrupt:
            progress("check: interrupted: stopped (zero torque), the previous set deployed back")
            return 130
    print(report.to_json(result) if args.json else report.table(result))
    return 1 if result.failed else 0
