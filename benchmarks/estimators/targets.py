"""Judge a motion-estimation bench result against the targets of issue 3.

``hbox bench estimators`` reports numbers only (results.md, metrics.csv, figures); the
acceptance targets live here, outside the shipped package. This script reads a bench's
``metrics.csv``, prints the targets table and writes it to ``DIR/targets.md``::

    .venv/bin/python benchmarks/estimators/targets.py benchmarks/estimators/rigid

The targets, on every case with ground truth (×KF-CA = ratio to the thesis-tuned
``kf_ca_thesis`` on the same ticks and input):

* thesis, LPP: more than 5 % of the moving low-speed ticks read exactly 0 (fig. 6.2);
* thesis, adaptive window: at its limit m on more than 5 % of the low-speed moving ticks;
* thesis lags, "≈" meaning within ±max(1 ms, 35 %) at low and at high speed: KF-CV velocity
  ≈ 4 ms, KF-CA velocity ≈ 2 ms, KF-CA acceleration ≈ 5 ms;
* edges, velocity: the best edge-based estimator (lowest geometric mean of the low and
  high velocity RMS) ≤ 0.1× KF-CA with |lag| ≤ 1 ms, at low and at high speed apart;
* edges, acceleration: the best (same ranking on the acceleration RMS) ≤ 0.2× KF-CA at
  high and ≤ 0.5× at low speed, |lag| ≤ 2 ms;
* counts only: the best estimator on the counts-only copy ≤ 0.6× KF-CA with |lag| ≤ 1 ms
  at both speeds;
* standstill: every estimator with a standstill rule (its ``rule ms`` in results.md)
  settles to |v̂| ≤ 1e-6 rad/s within it after every stop and drifts ≤ 1 count;
* cost (the first case): ``kf_ca``'s median update ≤ 3 µs.

A ``metrics.csv`` written before the bench reported each estimator's standstill rule
(before 2026-12-16) has no ``standstill,rule_ms`` rows: give ``--period`` (the trace's
sample period, s), and the rule is taken from the registry's defaults as the bench did.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hapticbox.host.bench.estimators import REFERENCE, rule_ms
from hapticbox.target.estimation import registry

#: results with metrics: (case, estimator, input) → {"region.metric": value}
Key = tuple[str, str, str]


@dataclass
class Table:
    """A bench's metrics.csv: every result's metrics in file order, and the costs (µs)."""

    metrics: dict[Key, dict[str, float]] = field(default_factory=dict)
    status: dict[Key, str] = field(default_factory=dict)
    cases: list[str] = field(default_factory=list)
    cost_us: dict[str, float] = field(default_factory=dict)
    baseline_us: float = math.nan
    filterpy_kf_ca_us: float = math.nan

    def get(self, case: str, estimator: str, inp: str) -> dict[str, float]:
        return self.metrics.get((case, estimator, inp), {})


def load(path: Path) -> Table:
    """Read a bench's long-format metrics.csv (case, estimator, input, region, metric, value, …)."""
    t = Table()
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            case, name, inp, region, metric = (
                row[k] for k in ("case", "estimator", "input", "region", "metric")
            )
            value = float(row["value"]) if row["value"] else math.nan
            if region == "all":
                if metric == "predict_update_median":
                    t.baseline_us = value
                elif name == "kf_ca impl=filterpy":
                    t.filterpy_kf_ca_us = value
                else:
                    t.cost_us[name] = value
                continue
            if case not in t.cases:
                t.cases.append(case)
            key = (case, name, inp)
            t.status[key] = row["status"]
            if metric:
                t.metrics.setdefault(key, {})[f"{region}.{metric}"] = value
    return t


@dataclass
class Check:
    """One target, judged on one case."""

    case: str
    target: str
    met: bool | None  # None: cannot be judged on this trace
    detail: str


def _score(m: dict[str, float], what: str) -> float:
    """Geometric mean of the low and high RMS of ``what`` (vel, acc): the ranking of "best"."""
    lo, hi = m.get(f"low.{what}_rms", math.nan), m.get(f"high.{what}_rms", math.nan)
    return math.sqrt(lo * hi) if lo > 0 and hi > 0 else math.inf


def _best(
    t: Table, case: str, inp: str, what: str, keep: Callable[[str], bool] = lambda name: True
) -> tuple[str, dict[str, float]] | None:
    pool = [
        (k[1], m)
        for k, m in t.metrics.items()
        if k[0] == case and k[2] == inp and keep(k[1]) and math.isfinite(_score(m, what))
    ]
    return min(pool, key=lambda p: _score(p[1], what)) if pool else None


def _needs_edges(name: str) -> bool:
    return name in registry.names() and registry.info(name).needs_edges


def _rule(t: Table, key: Key, period: float | None) -> float:
    m = t.metrics[key]
    if "standstill.rule_ms" in m:
        return m["standstill.rule_ms"]
    if period is None:
        raise SystemExit(
            "metrics.csv has no standstill,rule_ms rows (written before 2026-12-16): give --period, "
            "the trace's sample period in s"
        )
    return rule_ms(key[1], period)


def checks(t: Table, period: float | None = None) -> list[Check]:
    """Judge every target on every case of ``t`` that has the reference's metrics."""
    out: list[Check] = []
    for c in t.cases:
        ref = t.get(c, REFERENCE, "edges")
        if not ref:
            continue
        lpp = t.get(c, "lpp", "edges")
        if lpp:
            fz = lpp["low.false_zero"]
            out.append(
                Check(
                    c,
                    "thesis: LPP false zeros at low speed",
                    fz > 0.05,
                    f"{100 * fz:.1f} % of moving low-speed ticks read 0",
                )
            )
        ad = t.get(c, "adaptive", "edges")
        if ad:
            lim = ad.get("low.window_at_limit", math.nan)
            out.append(
                Check(
                    c,
                    "thesis: adaptive hits its 50 ms limit at low speed",
                    lim > 0.05,
                    f"window at the limit on {100 * lim:.1f} % of low-speed moving ticks",
                )
            )
        cv = t.get(c, "kf_cv_thesis", "edges")
        for label, m, key, want in (
            ("thesis: KF-CV velocity lag ≈ 4 ms", cv, "vel_lag_ms", 4.0),
            ("thesis: KF-CA velocity lag ≈ 2 ms", ref, "vel_lag_ms", 2.0),
            ("thesis: KF-CA acceleration lag ≈ 5 ms", ref, "acc_lag_ms", 5.0),
        ):
            lo, hi = m.get(f"low.{key}", math.nan), m.get(f"high.{key}", math.nan)
            ok = all(abs(x - want) <= max(1.0, 0.35 * want) for x in (lo, hi))
            out.append(
                Check(
                    c, label, ok, f"low {lo:.1f} ms, high {hi:.1f} ms (within ±max(1 ms, 35 %) counts as ≈)"
                )
            )
        be = _best(t, c, "edges", "vel", _needs_edges)
        if be is not None:
            name, m = be
            for reg in ("low", "high"):
                ratio = m[f"{reg}.vel_rms"] / ref[f"{reg}.vel_rms"]
                lag = m[f"{reg}.vel_lag_ms"]
                out.append(
                    Check(
                        c,
                        f"edges: best velocity RMS ≤ 0.1× KF-CA at lag ≤ 1 ms ({reg})",
                        ratio <= 0.1 and abs(lag) <= 1.0,
                        f"{name}: {m[f'{reg}.vel_rms']:.4g} vs "
                        f"{ref[f'{reg}.vel_rms']:.4g} rad/s = {ratio:.3f}×, lag {lag:.2f} ms",
                    )
                )
        ba = _best(t, c, "edges", "acc")
        if ba is not None:
            name, m = ba
            for reg, limit in (("high", 0.2), ("low", 0.5)):
                ratio = m[f"{reg}.acc_rms"] / ref[f"{reg}.acc_rms"]
                lag = m[f"{reg}.acc_lag_ms"]
                out.append(
                    Check(
                        c,
                        f"edges: best acceleration RMS ≤ {limit}× KF-CA at lag ≤ 2 ms ({reg})",
                        ratio <= limit and abs(lag) <= 2.0,
                        f"{name}: {m[f'{reg}.acc_rms']:.4g} vs "
                        f"{ref[f'{reg}.acc_rms']:.4g} rad/s² = {ratio:.3f}×, lag {lag:.2f} ms",
                    )
                )
        bc = _best(t, c, "counts", "vel")
        if bc is not None:
            name, m = bc
            parts, ok = [], True
            for reg in ("low", "high"):
                ratio = m[f"{reg}.vel_rms"] / ref[f"{reg}.vel_rms"]
                lag = m[f"{reg}.vel_lag_ms"]
                ok = ok and ratio <= 0.6 and abs(lag) <= 1.0
                parts.append(f"{reg} {ratio:.3f}× lag {lag:.2f} ms")
            out.append(
                Check(
                    c,
                    "counts only: best velocity RMS ≤ 0.6× KF-CA at lag ≤ 1 ms",
                    ok,
                    f"{name}: " + ", ".join(parts),
                )
            )
        bad: list[str] = []
        for key, m in t.metrics.items():
            if key[0] != c or key[2] != "edges":
                continue
            rule = _rule(t, key, period)
            if math.isnan(rule):
                continue
            st = m["standstill.settle_ms"]
            drift = m["standstill.pos_err_counts"]
            if not (st <= rule + 1e-6) or drift > 1.0:
                bad.append(
                    f"{key[1]} settles in {st:.0f} ms (rule {rule:.0f} ms), pos. error {drift:.2f} counts"
                )
        out.append(
            Check(
                c,
                "standstill: every estimator with a rule settles to 0 within it; none drifts",
                not bad,
                "; ".join(bad) or "all settle within their rule",
            )
        )
    if "kf_ca" in t.cost_us:
        ca = t.cost_us["kf_ca"]
        out.append(
            Check(
                "(timing)",
                "cost: Kalman CA update ≤ 3 µs median (fast path)",
                ca <= 3.0,
                f"kf_ca fast {ca:.2f} µs; filterpy KalmanFilter predict+update "
                f"{t.baseline_us:.2f} µs "
                f"(ratio {t.baseline_us / ca:.1f}×); kf_ca impl=filterpy "
                f"{t.filterpy_kf_ca_us:.2f} µs",
            )
        )
    return out


def markdown(found: Sequence[Check]) -> str:
    """The targets table as the bench's results.md carried it until 2026-12-16."""
    L = ["## Targets", "", "| case | target | met | numbers |", "|---|---|---|---|"]
    for ch in found:
        met = "n/a" if ch.met is None else ("**met**" if ch.met else "**not met**")
        L.append(f"| {ch.case} | {ch.target} | {met} | {ch.detail} |")
    return "\n".join(L) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("dir", type=Path, help="a bench output directory (with metrics.csv)")
    p.add_argument("--period", type=float, help="sample period, s, for a metrics.csv without rule_ms rows")
    args = p.parse_args(argv)
    text = markdown(checks(load(args.dir / "metrics.csv"), args.period))
    (args.dir / "targets.md").write_text(text)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
