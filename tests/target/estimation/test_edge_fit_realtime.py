"""edge_fit's per-tick code builds no containers: every method but construction, reset and telemetry.

The loop's own scan (tests/target/loop/test_realtime_path.py) names the methods it
knows; this one takes every method of :class:`EdgeFit`, so a piece split out of
``update`` is covered the moment it exists.
"""

from __future__ import annotations

import inspect

import pytest
from hapticbox.target.estimation import edge_fit
from hapticbox.target.estimation.edge_fit import EdgeFit
from hbox_bytecode import builds

#: not on the tick: construction, reset (at a deploy) and the telemetry dict (off the tick)
OFF_TICK = {"__init__", "reset", "internals"}


_builds = builds


PER_TICK = sorted(
    name
    for name, fn in inspect.getmembers(EdgeFit, inspect.isfunction)
    if fn.__module__ == edge_fit.__name__ and name not in OFF_TICK
)


def test_the_split_pieces_are_scanned() -> None:
    assert {"update", "_on_edge", "_from_rest1", "_from_rest2", "_fit", "_start_fit"} <= set(PER_TICK)


@pytest.mark.parametrize("name", PER_TICK)
def test_builds_no_container_per_tick(name: str) -> None:
    assert _builds(getattr(EdgeFit, name).__code__) == [], f"EdgeFit.{name} builds per tick"


def test_solve_builds_no_container() -> None:
    assert _builds(edge_fit._solve.__code__) == []


def test_the_scan_sees_a_built_list() -> None:
    def builds(n: int) -> list[int]:
        return [n]

    assert _builds(builds.__code__) != []
