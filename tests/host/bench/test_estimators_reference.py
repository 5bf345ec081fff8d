"""The estimator bench always runs its reference (kf_ca_thesis), or says why a ratio is missing."""

from __future__ import annotations

import re

from hapticbox.host.bench import estimators as be


def test_a_subset_without_the_reference_gets_it_added() -> None:
    assert be.select(["lpp", "adaptive"]) == ["lpp", "adaptive", be.REFERENCE]
    assert be.select([be.REFERENCE, "lpp"]) == [be.REFERENCE, "lpp"]  # not twice


def test_a_subset_without_the_reference_has_ratios_and_tick_counts() -> None:
    case = be.simulated_case("regions", 3.0, 1)
    bench = be.run_bench([case], ["lpp"], repeats=1)
    assert {r.estimator for r in bench.results} == {"lpp", be.REFERENCE}
    text = be.markdown(bench)
    ticks = {m.group(1): int(m.group(2)) for m in re.finditer(r"### (\w+) velocity \((\d+) ticks\)", text)}
    assert ticks["low"] > 0  # not "0 ticks"
    row = next(line for line in text.splitlines() if line.startswith("| lpp | edges |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert float(cells[3]) > 0  # vel RMS ×KF-CA: a number, not a dash
    assert "No ×KF-CA ratios" not in text


def test_when_the_reference_cannot_run_the_report_says_why() -> None:
    case = be.simulated_case("regions", 3.0, 1)
    bench = be.run_bench([case], ["lpp"], repeats=1)
    ref = bench.get(case.name, be.REFERENCE, "edges")
    assert ref is not None
    ref.metrics = {}
    ref.status = "needs edge time stamps"
    text = be.markdown(bench)
    assert f"the reference {be.REFERENCE} has no metrics (needs edge time stamps)" in text
    assert re.search(r"### low velocity \([1-9]\d* ticks\)", text)  # counted from the trace
