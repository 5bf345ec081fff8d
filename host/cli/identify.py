"""``hbox identify --sim``: identify the simulated plant of a set and write its twin's fragment.

The identification itself is :mod:`hapticbox.host.identify`; this module parses, reports
progress on stderr, and writes the fragment, the report (markdown) and its PNG.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hapticbox.common.errors import IdentificationError
from hapticbox.common.params import ParameterSet, parse_assignments
from hapticbox.host.cli.connect import add_set_option

NOT_BUILT = (
    "hbox identify ID (a running target, including one on the serial software-in-the-loop device) "
    "needs a target-side excitation mode, which is not built yet: only --sim works today"
)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "identify",
        help="identify the plant (J, b, f_c, breakaway, K_τ, lag, chain mode): --sim only for now",
        description=(
            "Excite the free knob (a multisine with a high band, slow torque ramps each direction for "
            "breakaway, coast-downs), then the held knob (an operator holds it; the transducer measures "
            "them: this gives the absolute scale), within the set's safety.torque_limit and "
            "velocity_limit; fit the rigid-body model, the current-loop lag and the first compliant "
            "mode; write a [sim.plant] fragment that makes the simulator the measured device's twin, "
            "and optionally a report (markdown + PNG: measured vs twin). With --sim the plant is the "
            "set's simulated one, identified in-process (the report shows the simulator's truth "
            "beside each estimate). " + NOT_BUILT + "."
        ),
    )
    p.add_argument("target", nargs="?", metavar="ID", help="a target (not built yet: use --sim)")
    p.add_argument("--sim", action="store_true", help="identify the simulated plant of the set, in-process")
    p.add_argument("--params", metavar="FILE", help="parameter set (TOML): plant, hand, limits, rate")
    add_set_option(p, "sim.plant.viscous_friction=0.002")
    p.add_argument(
        "--no-transducer",
        action="store_true",
        help="play a device without a transducer (then only K_τ/J, b/J and f/J are identifiable)",
    )
    p.add_argument("-o", "--output", required=True, metavar="PLANT.toml", help="the fragment to write")
    p.add_argument("--report", metavar="REPORT.md", help="write the report here, and its PNG beside it")
    p.add_argument(
        "--no-stability",
        action="store_true",
        help="leave the predicted hbox stability limits (b_max, I_max, k_max of the twin) out of the report",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hapticbox.host.identify import session, twin

    if not args.sim:
        raise IdentificationError(NOT_BUILT)
    if args.target:
        raise IdentificationError("--sim identifies the set's simulated plant: give no ID with it")
    base = ParameterSet.load(args.params) if args.params else ParameterSet.default()
    if args.overrides:
        base = base.with_values(parse_assignments(args.overrides))

    def progress(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    out = session.identify_sim(base, transducer=not args.no_transducer, progress=progress)
    Path(args.output).write_text(out.fragment, encoding="utf-8")
    progress(f"identify: wrote {args.output}")
    if args.report:
        rp = Path(args.report)
        png = rp.with_suffix(".png")
        twin.figure(out.free, out.replay, png)
        stab = ""
        if not args.no_stability:
            from hapticbox.host.identify import stability

            rows = stability.predict(twin.plant_fields(out.identified, base), progress=progress)
            stab = stability.markdown(rows)
        text = twin.report(
            out.identified,
            fragment_text=out.fragment,
            error=out.error,
            truth=session.truth(base),
            png=png.name,
            stability_md=stab,
            context=(
                f"Simulated plant of set {base.hash[:12]} (seed {base.sim.seed}), "
                f"loop {base.loop.rate:g} Hz, torque limit {base.safety.torque_limit:g} N·m, "
                f"velocity limit {base.safety.velocity_limit:g} rad/s; "
                "held play with the set's hand (script hold)."
            ),
        )
        rp.write_text(text, encoding="utf-8")
        progress(f"identify: wrote {rp} and {png}")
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
    return 0
