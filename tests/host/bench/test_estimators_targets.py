"""The targets judge (benchmarks/estimators/targets.py) on bench files: the bench reports, it judges."""

from __future__ import annotations

import csv
import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType

import pytest
from hapticbox.host.bench import estimators as be

JUDGE = Path(__file__).resolve().parents[3] / "benchmarks" / "estimators" / "targets.py"


@pytest.fixture(scope="module")
def judge() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_targets", JUDGE)
    assert spec is not None
    assert spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


HEADER = ["case", "estimator", "input", "region", "metric", "value", "unit", "status"]


def _write(path: Path, rows: dict[tuple[str, str], dict[str, float]], cost: float = 1.5) -> Path:
    """A metrics.csv as the bench writes it: case c, one row per metric, then the costs."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(HEADER)
        for (name, inp), metrics in rows.items():
            for key, v in metrics.items():
                region, metric = key.split(".", 1)
                w.writerow(["c", name, inp, region, metric, repr(v), "", "ok"])
        w.writerow(["c", "kf_ca", "edges", "all", "update_cost_median", repr(cost), "us", "ok"])
        w.writerow(["c", "filterpy.KalmanFilter(3)", "", "all", "predict_update_median", "16.0", "us", "ok"])
        w.writerow(["c", "kf_ca impl=filterpy", "", "all", "update_cost_median", "18.0", "us", "ok"])
    return path


def _metrics(vel: float, acc: float = math.nan, lag: float = 0.5, **more: float) -> dict[str, float]:
    m = {
        "low.vel_rms": vel,
        "high.vel_rms": vel,
        "low.acc_rms": acc,
        "high.acc_rms": acc,
        "low.vel_lag_ms": lag,
        "high.vel_lag_ms": lag,
        "low.acc_lag_ms": lag,
        "high.acc_lag_ms": lag,
        "low.false_zero": 0.0,
        "standstill.settle_ms": 10.0,
        "standstill.pos_err_counts": 0.3,
        "standstill.rule_ms": 50.0,
    }
    m.update({k.replace("__", "."): v for k, v in more.items()})
    return m


def _verdicts(judge: ModuleType, path: Path) -> dict[str, bool | None]:
    return {ch.target: ch.met for ch in judge.checks(judge.load(path))}


def test_the_edge_velocity_target_flips_at_a_tenth_of_the_reference(
    judge: ModuleType, tmp_path: Path
) -> None:
    target = "edges: best velocity RMS ≤ 0.1× KF-CA at lag ≤ 1 ms (low)"
    ref = _metrics(0.04, 0.5, lag=1.6)
    for vel, met in ((0.0039, True), (0.0041, False)):
        rows = {("kf_ca_thesis", "edges"): ref, ("edge_fit", "edges"): _metrics(vel, 0.1, lag=0.9)}
        assert _verdicts(judge, _write(tmp_path / "m.csv", rows))[target] is met
    rows = {("kf_ca_thesis", "edges"): ref, ("edge_fit", "edges"): _metrics(0.001, 0.1, lag=1.2)}
    assert _verdicts(judge, _write(tmp_path / "m.csv", rows))[target] is False  # too late


def test_standstill_and_cost_targets(judge: ModuleType, tmp_path: Path) -> None:
    ref = _metrics(0.04, 0.5)
    slow = _metrics(0.01, standstill__settle_ms=60.0)  # settles after its 50 ms rule
    rows = {("kf_ca_thesis", "edges"): ref, ("adaptive", "edges"): slow}
    v = _verdicts(judge, _write(tmp_path / "m.csv", rows, cost=3.5))
    assert v["standstill: every estimator with a rule settles to 0 within it; none drifts"] is False
    assert v["cost: Kalman CA update ≤ 3 µs median (fast path)"] is False
    rows[("adaptive", "edges")] = _metrics(0.01)
    v = _verdicts(judge, _write(tmp_path / "m.csv", rows, cost=2.5))
    assert v["standstill: every estimator with a rule settles to 0 within it; none drifts"] is True
    assert v["cost: Kalman CA update ≤ 3 µs median (fast path)"] is True


def test_an_old_csv_without_rules_needs_the_period(judge: ModuleType, tmp_path: Path) -> None:
    m = _metrics(0.04, 0.5)
    del m["standstill.rule_ms"]
    path = _write(tmp_path / "m.csv", {("kf_ca_thesis", "edges"): m, ("lpp", "edges"): dict(m)})
    with pytest.raises(SystemExit, match="--period"):
        judge.checks(judge.load(path))
    found = judge.checks(judge.load(path), 1e-3)  # lpp's rule: one sample
    stand = next(c for c in found if c.target.startswith("standstill"))
    assert stand.met is False
    assert "lpp settles in 10 ms (rule 1 ms)" in stand.detail


def test_a_bench_run_reports_numbers_and_the_judge_reads_its_files(judge: ModuleType, tmp_path: Path) -> None:
    case = be.simulated_case("regions", 8.0, 0)  # reaches the high-velocity segment (6 s on)
    bench = be.run_bench([case], ["lpp", "lsf", "kf_ca", "kf_ca_thesis", "edge_fit"], repeats=1)
    be.write_all(bench, tmp_path, plots=False)
    results = (tmp_path / "results.md").read_text()
    assert "## Targets" not in results
    assert "| lsf | edges |" in results
    assert judge.main([str(tmp_path)]) == 0
    text = (tmp_path / "targets.md").read_text()
    assert text.startswith("## Targets")
    # the rule the judge read is the one results.md shows (lsf: its 20-sample window at 1 kHz)
    assert judge.load(tmp_path / "metrics.csv").get(case.name, "lsf", "edges")["standstill.rule_ms"] == 20.0
    assert f"| {case.name} | counts only: best velocity RMS ≤ 0.6× KF-CA at lag ≤ 1 ms |" in text
