"""A simulated target (host/rig.py's Rig: real Zenoh on loopback, the loop in its own process)
checked by ``hbox check``'s :class:`~hapticbox.host.check.session.Check`, non-interactive.

The loop-timing step is judged here at :data:`MAX_MISSES` (the command's default is 1 %):
CI shares two loaded cores with other work, and these tests judge the check, not the machine
(test_analysis.py holds the criterion itself to its threshold)."""

from __future__ import annotations

from typing import Any

from hapticbox.common.params import ParameterSet
from hapticbox.host.check.session import Check, Report
from hapticbox.host.rig import Rig

#: the share of missed ticks the tests' loop-timing step allows
MAX_MISSES = 0.1


def shared_set(data: dict[str, Any] | None = None) -> ParameterSet:
    """The set ``data`` (plain) for a test on a shared machine: the check, not the loop's overload
    response. On a loaded machine an overrun storm (the default 10 late ticks in a row) faults
    the loop mid-step (a CI run saw a direction step with no counts); the timing step still
    counts misses. Heartbeats may be 2 s apart for the same reason."""
    data = dict(data or {})
    data["loop"] = {"overrun_storm": 10000, **data.get("loop", {})}
    data["safety"] = {"heartbeat_timeout": 2.0, **data.get("safety", {})}
    return ParameterSet.from_dict(data)


def check_sim(data: dict[str, Any] | None = None, **kw: Any) -> tuple[Report, ParameterSet, ParameterSet]:
    """Boot a Rig on the set ``data`` (plain), check it; the report, the boot set and the set
    in force after the check."""
    pset = shared_set(data)
    with Rig(pset) as rig:
        kw.setdefault("max_miss_fraction", MAX_MISSES)
        report = Check(rig.client, rig.device_id, interactive=False, **kw).run()
        after = rig.params()
    return report, pset, after


def rows(report: Report) -> dict[str, tuple[str, str, str]]:
    return {r.step: (r.result, r.measured, r.expected) for r in report.results}
