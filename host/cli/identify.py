"""``hbox identify [ID]``: identify a running target's plant (or, with ``--sim``, a set's simulated
one in-process) and write its twin's fragment.

The identification itself is :mod:`hapticbox.host.identify` (a target's plays:
:mod:`~hapticbox.host.identify.remote`); this module parses, reports progress on stderr, turns
SIGTERM into the same clean stop as Ctrl-C (STOP first, the previous set deployed back; exit
130 for SIGINT, 143 for SIGTERM), and writes the fragment, the report (markdown) and its PNG.
"""

from __future__ import annotations

import argparse
import select
import signal
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any

from hapticbox.common.errors import IdentificationError
from hapticbox.common.params import ParameterSet, parse_assignments
from hapticbox.host.cli import output
from hapticbox.host.cli.connect import (
    add_network_options,
    add_set_option,
    client,
    float_in,
    int_in,
    target_of,
)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "identify",
        help="identify the plant (J, b, f_c, breakaway, K_τ, lag, chain mode) of a target, or --sim",
        description=(
            "Excite the free knob (a multisine with a high band, slow torque ramps each direction for "
            "breakaway, coast-downs), then the held knob (an operator holds it; the transducer measures "
            "them: this gives the absolute scale), within the set's safety.torque_limit and "
            "velocity_limit; fit the rigid-body model, the current-loop lag and the first compliant "
            "mode; write a [sim.plant] fragment that makes the simulator the measured device's twin, "
            "and optionally a report (markdown + PNG: measured vs twin). Against a target (ID, or the "
            "only one on the network) the target's excitation mode plays the signal as tables derived "
            "from its active set (same device, estimator and limits; the ramps end at a low velocity "
            "guard), the telemetry is the record, and the active set is deployed back at the end (on "
            "Ctrl-C or SIGTERM after a STOP: zero torque). On the simulator the simulated hand holds or "
            "leaves the knob; on another device you are asked to (Enter; --no-prompt does not ask). "
            "With --sim the plant is the set's simulated one, identified in-process (the report shows "
            "the simulator's truth beside each estimate)."
        ),
    )
    add_network_options(p)
    p.add_argument("--sim", action="store_true", help="identify the simulated plant of the set, in-process")
    p.add_argument("--params", metavar="FILE", help="--sim: parameter set (TOML): plant, hand, limits, rate")
    add_set_option(p, "sim.plant.viscous_friction=0.002 (--sim), device.settings.watchdog_ms=50 (a target)")
    p.add_argument(
        "--no-transducer",
        action="store_true",
        help="a device without a transducer (no held play: only K_τ/J, b/J and f/J are identifiable)",
    )
    p.add_argument(
        "--periods",
        type=int_in(3, 8),
        metavar="N",
        help="multisine periods of 1 s (3..8; default 8, on a target the most one table holds: 6 at 1 kHz)",
    )
    p.add_argument("--kicks", type=int_in(2, 24), default=12, metavar="N", help="coast-downs (default 12)")
    p.add_argument("--held-first", action="store_true", help="a target: the held play before the free one")
    p.add_argument(
        "--no-prompt",
        action="store_true",
        help="a target that is not the simulator: do not ask for the hand on or off the knob",
    )
    p.add_argument(
        "--press-timeout",
        type=float_in(0.0, 3600.0, unit="s"),
        default=60.0,
        metavar="S",
        help="how long a prompt waits for Enter, s (default 60)",
    )
    p.add_argument(
        "--retries",
        type=int_in(0, 10),
        default=0,
        metavar="N",
        help="a target: play a table spoiled by a fault (reset first; never an e-stop), lost telemetry "
        "or a skipped device sample again, up to N times (default 0: stop with the reason)",
    )
    p.add_argument(
        "--counts-per-rev",
        type=float_in(0.0, 1e9),
        metavar="N",
        help="a target: encoder counts per knob revolution (default: the set's, else the loop's own)",
    )
    p.add_argument(
        "--timebase",
        type=float_in(0.0, 1e10, unit="Hz"),
        metavar="HZ",
        help="a target: the edge time stamps' clock (default: the simulator's, else estimated)",
    )
    p.add_argument("-o", "--output", required=True, metavar="PLANT.toml", help="the fragment to write")
    p.add_argument("--report", metavar="REPORT.md", help="write the report here, and its PNG beside it")
    p.add_argument(
        "--no-stability",
        action="store_true",
        help="leave the predicted hbox stability limits (b_max, I_max, k_max of the twin) out of the report",
    )
    p.set_defaults(func=run)


def _say(m: str) -> None:
    print(m, file=sys.stderr, flush=True)


def _prompter(timeout: float) -> Any:
    def hand(held: bool) -> None:
        what = "hold the knob firmly" if held else "let go of the knob (hands off)"
        _say(f"identify: {what}, then press Enter (within {timeout:g} s)")
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                ready, _, _ = select.select([sys.stdin], [], [], min(left, 0.5))
            except (OSError, ValueError):  # no terminal to read
                ready = []
                time.sleep(min(left, 0.5))
            if ready:
                if not sys.stdin.readline():
                    raise IdentificationError(
                        f"nobody can confirm ({what}): standard input is closed (--no-prompt does not ask)"
                    )
                return
        raise IdentificationError(f"nobody confirmed ({what}) within {timeout:g} s")

    return hand


def run(args: argparse.Namespace) -> int:
    from hapticbox.host.identify import session

    output.check_file(args.output)  # before the excitation, not after it
    if args.sim:
        if args.target or args.target_flag:
            raise IdentificationError("--sim identifies the set's simulated plant: give no ID with it")
        base = ParameterSet.load(args.params) if args.params else ParameterSet.default()
        if args.overrides:
            base = base.with_values(parse_assignments(args.overrides))
        design: dict[str, Any] = {"kicks": args.kicks}
        if args.periods:
            design["periods"] = args.periods
        out = session.identify_sim(base, transducer=not args.no_transducer, progress=_say, design=design)
        context = (
            f"Simulated plant of set {base.hash[:12]} (seed {base.sim.seed}), "
            f"loop {base.loop.rate:g} Hz, torque limit {base.safety.torque_limit:g} N·m, "
            f"velocity limit {base.safety.velocity_limit:g} rad/s; "
            "held play with the set's hand (script hold)."
        )
        _write(args, out, base, session.truth(base), context)
        return 0
    if args.params:
        raise IdentificationError("--params is for --sim: a target's plays start from its active set")
    got: list[int] = []

    def on_term(signum: int, frame: FrameType | None) -> None:
        got.append(signum)
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        with client(args) as c:
            tid = target_of(c, args)
            return _identify_target(args, c, tid)
    except KeyboardInterrupt:
        _say("identify: interrupted: stopped at zero torque, the previous parameter set deployed back")
        return 143 if got else 130
    finally:
        signal.signal(signal.SIGTERM, old)


def _identify_target(args: argparse.Namespace, c: Any, tid: str) -> int:
    from hapticbox.host.identify import remote, session

    overrides = parse_assignments(args.overrides) if args.overrides else None
    hand = None if args.no_prompt else _prompter(args.press_timeout)
    with remote.TargetPlayer(
        c,
        tid,
        overrides=dict(overrides) if overrides else None,
        counts_per_rev=args.counts_per_rev,
        timebase_hz=args.timebase,
        transducer=not args.no_transducer,
        hand=hand,
        retries=args.retries,
        progress=_say,
    ) as player:
        base = player.base
        design: dict[str, Any] = {
            "kicks": args.kicks,
            "periods": args.periods or remote.multisine_periods(base.loop.rate),
        }
        _say(
            f"identify: target {tid!r}, device {base.device.name}, loop {base.loop.rate:g} Hz, "
            f"torque limit {base.safety.torque_limit:g} N·m, velocity limit "
            f"{base.safety.velocity_limit:g} rad/s"
        )
        out = session.identify_played(
            player,
            base,
            held=not args.no_transducer,
            held_first=args.held_first,
            assume_torque_per_volt=None,
            design=design,
            progress=_say,
        )
        src = (
            f"counts/rev {player.counts_per_rev:.6g} ({player.counts_source}), edge clock "
            f"{player.timebase_hz or 0.0:.9g} Hz ({player.timebase_source})"
        )
    _say(f"identify: {src}")
    truth = session.truth(base) if base.device.name == "sim" else None
    context = (
        f"Target {tid!r} (device {base.device.name}{':' + base.device.arg if base.device.arg else ''}), "
        f"set {base.hash[:12]}, loop {base.loop.rate:g} Hz, torque limit "
        f"{base.safety.torque_limit:g} N·m, velocity limit {base.safety.velocity_limit:g} rad/s; "
        f"played by the target's excitation mode ({design['periods']} multisine periods, "
        f"{design['kicks']} kicks); {src}."
        + (" The truth column is the target's simulated plant." if truth else "")
    )
    _write(args, out, base, truth, context)
    return 0


def _write(
    args: argparse.Namespace, out: Any, base: ParameterSet, truth: dict[str, float] | None, context: str
) -> None:
    from hapticbox.host.identify import twin

    Path(args.output).write_text(out.fragment, encoding="utf-8")
    _say(f"identify: wrote {args.output}")
    if args.report:
        rp = Path(args.report)
        png = rp.with_suffix(".png")
        twin.figure(out.free, out.replay, png)
        stab = ""
        if not args.no_stability:
            from hapticbox.host.identify import stability

            rows = stability.predict(twin.plant_fields(out.identified, base), progress=_say)
            stab = stability.markdown(rows)
        text = twin.report(
            out.identified,
            fragment_text=out.fragment,
            error=out.error,
            truth=truth,
            png=png.name,
            stability_md=stab,
            context=context,
        )
        rp.write_text(text, encoding="utf-8")
        _say(f"identify: wrote {rp} and {png}")
    i = out.identified
    summary = [
        f"J = {i.inertia.value:.4g} kg·m²" if i.inertia else "J: not identifiable",
        f"K_τ = {i.torque_per_volt.value:.4g} N·m/V" if i.torque_per_volt else "",
        f"b = {i.viscous.value:.3g} N·m·s/rad" if i.viscous else "",
        f"f_c = {i.coulomb.value:.3g} N·m" if i.coulomb else "",
        f"τ_i = {i.lag.value * 1e3:.3g} ms",
        f"mode {i.mode.frequency.value:.4g} Hz" if i.mode else "no mode in the band",
        f"twin error {out.error:.3f}",
    ]
    print(", ".join(s for s in summary if s))
