"""The check's report: a table for people (step, result, measured, expected/why) or JSON."""

from __future__ import annotations

import json
import shutil
import textwrap

from hapticbox.host.check.session import Report

HEADER = ("step", "result", "measured", "expected / why")
#: the measured column's widest line
MEASURED_WIDTH = 44


def table(report: Report, width: int | None = None) -> str:
    """The results as an aligned text table; the last two columns wrap (``width``: the
    terminal's, at least 100)."""
    width = max(100, width or shutil.get_terminal_size((140, 24)).columns)
    rows = [HEADER, *((r.step, r.result, r.measured, r.expected) for r in report.results)]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    w2 = MEASURED_WIDTH
    w3 = width - (w0 + w1 + w2 + 6)
    out = [f"hbox check {report.target} ({report.device} device)"]
    for step, result, measured, why in rows:
        left = textwrap.wrap(measured, w2) or [""]
        right = textwrap.wrap(why, w3) or [""]
        for i in range(max(len(left), len(right))):
            a = step if i == 0 else ""
            b = result if i == 0 else ""
            c = left[i] if i < len(left) else ""
            d = right[i] if i < len(right) else ""
            out.append(f"{a:<{w0}}  {b:<{w1}}  {c:<{w2}}  {d}".rstrip())
    fails = sum(r.result == "FAIL" for r in report.results)
    out.append(f"{fails} failed" if fails else "no step failed (SKIP: not checked)")
    return "\n".join(out)


def to_json(report: Report) -> str:
    """The report as JSON: target, device, passed, and one object per step."""
    return json.dumps(report.to_dict(), indent=2, ensure_ascii=False)
