"""The Foxglove layout of ``deploy/foxglove/hapticbox-layout.json``, written from one definition.

Plots, one above the other and on one synced time axis: knob position θ (rad, with the
admittance reference θ_ref), velocity ω (rad/s), torques (N·m: τ_out written after safety,
τ_ref the operator should feel, τ_meas the transducer's filtered reading), and the loop's
timing, the TET (task execution time, xPC Target's name for a tick's body time, s) with
the wake-up lateness (s). Beside them: the Parameters panel (the active set; edits go through
``hbox set``'s validation) and the latest ``/status`` and ``/events`` messages.

The file is in the format Foxglove's "Import from file…" reads and "Export to file…" writes
(``configById`` + a ``layout`` tree of splits). Regenerate it with
``python -m hapticbox.host.foxglove_layout deploy/foxglove/hapticbox-layout.json``; a test checks
that the committed file is what this module writes and that every path names a field the
bridge serves.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["PLOTS", "layout", "main", "text"]

#: (panel id, title, [(message path, legend label), ...])
PLOTS: tuple[tuple[str, str, tuple[tuple[str, str], ...]], ...] = (
    (
        "Plot!position",
        "Position θ [rad]",
        (("/telemetry.position", "θ estimated"), ("/telemetry.theta_ref", "θ_ref (admittance)")),
    ),
    ("Plot!velocity", "Velocity ω [rad/s]", (("/telemetry.velocity", "ω estimated"),)),
    (
        "Plot!torque",
        "Knob torque [N·m]",
        (
            ("/telemetry.tau_out", "τ_out written"),
            ("/telemetry.tau_ref", "τ_ref to feel"),
            ("/telemetry.tau_meas", "τ_meas transducer"),
        ),
    ),
    (
        "Plot!tet",
        "TET and lateness [s]",
        (("/telemetry.body", "TET (tick body)"), ("/telemetry.lateness", "wake-up lateness")),
    ),
)

_RAW = (("RawMessages!status", "/status"), ("RawMessages!events", "/events"))


def _plot(title: str, paths: tuple[tuple[str, str], ...]) -> dict[str, Any]:
    return {
        "paths": [
            {"value": path, "label": label, "enabled": True, "timestampMethod": "receiveTime"}
            for path, label in paths
        ],
        "foxglovePanelTitle": title,
        "showLegend": True,
        "legendDisplay": "top",  # a floating legend covers the first seconds of the curves
        "showPlotValuesInLegend": True,
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "isSynced": True,
        "xAxisVal": "timestamp",
        "followingViewWidth": 10,
        "sidebarDimension": 240,
    }


def _column(ids: Sequence[str]) -> Any:
    """A column of equal panels as Foxglove's binary split tree."""
    if len(ids) == 1:
        return ids[0]
    return {
        "direction": "column",
        "first": ids[0],
        "second": _column(ids[1:]),
        "splitPercentage": 100.0 / len(ids),
    }


def layout() -> dict[str, Any]:
    """The layout as Foxglove's layout JSON (a dict)."""
    config: dict[str, Any] = {pid: _plot(title, paths) for pid, title, paths in PLOTS}
    config["Parameters!params"] = {"foxglovePanelTitle": "Parameters (edits as hbox set)"}
    for pid, topic in _RAW:
        config[pid] = {
            "foxglovePanelTitle": f"Latest {topic}",
            "topicPath": topic,
            "diffEnabled": False,
            "diffMethod": "custom",
            "diffTopicPath": "",
            "showFullMessageForDiff": False,
            "expansion": "all",
        }
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": _column([pid for pid, _, _ in PLOTS]),
            "second": _column(["Parameters!params", *(pid for pid, _ in _RAW)]),
            "splitPercentage": 70,
        },
    }


def text() -> str:
    """The file's text (UTF-8, two-space indents, a final newline)."""
    return json.dumps(layout(), indent=2, ensure_ascii=False) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: python -m hapticbox.host.foxglove_layout OUT.json", file=sys.stderr)
        return 2
    Path(args[0]).write_text(text(), encoding="utf-8")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
