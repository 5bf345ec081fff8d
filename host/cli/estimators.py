"""``hbox estimators``: list the motion estimators, their settings and defaults."""

from __future__ import annotations

import argparse

from hapticbox.target.estimation import registry


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "estimators",
        help="list the motion estimators with their settings and defaults",
        description=(
            "List the motion estimators (for `hbox estimate --estimator NAME --set key=value` and a "
            "set's estimator.name), whether each gives an acceleration estimate (needed by impedance "
            "with inertia > 0), and their settings: the built-in ones and those other packages install "
            f"through the entry-point group {registry.ENTRY_POINT_GROUP!r} (and any such entry point "
            "that is not usable, with why)."
        ),
    )
    p.set_defaults(func=run)


def _fmt_default(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def run(args: argparse.Namespace) -> int:
    for info in registry.available():
        edges = "  [needs edge time stamps]" if info.needs_edges else ""
        src = "" if info.source == "hapticbox" else f"  [from {info.source}]"
        print(f"{info.name}: {info.description}{edges}  [gives acceleration: {info.acceleration}]{src}")
        for s in info.settings:
            unit = f" {s.unit}" if s.unit and s.unit != "1" else ""
            print(f"    {s.name} = {_fmt_default(s.default)}{unit}  ({s.kind}; {s.rule()})  {s.description}")
    for bad in registry.broken():
        print(f"{bad.name}: not usable ({bad.error})  [from {bad.source}]")
    return 0
