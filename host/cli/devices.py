"""``hbox devices``: list the installed device backends, what ARG they take and their settings."""

from __future__ import annotations

import argparse

from hapticbox.host.cli.estimators import _fmt_default
from hapticbox.target.device import registry


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "devices",
        help="list the installed device backends (for hbox-target --device NAME[:ARG])",
        description=(
            "List the device backends: the built-in ones and those other packages install through "
            f"the entry-point group {registry.ENTRY_POINT_GROUP!r}. Each takes an optional ARG "
            "(hbox-target --device NAME:ARG, or device.arg in a set) and settings "
            "([device.settings] in a set)."
        ),
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    for name, b in registry.backends().items():
        arg = f":{b.arg.split(':', 1)[0]}" if b.arg else ""
        src = "" if b.source == "hapticbox" else f"  [from {b.source}]"
        print(f"{name}{arg}: {b.description}{src}")
        if b.arg:
            print(f"    ARG {b.arg}{' (required)' if b.arg_required else ''}")
        for s in b.settings:
            unit = f" {s.unit}" if s.unit and s.unit != "1" else ""
            print(f"    {s.name} = {_fmt_default(s.default)}{unit}  ({s.kind}; {s.rule()})  {s.description}")
    for bad in registry.broken():
        print(f"{bad.name}: not usable ({bad.error})  [from {bad.source}]")
    return 0
