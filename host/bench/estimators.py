"""The motion-estimation bench: every registered estimator over traces, per region.

Used by ``hbox bench estimators``; all computation lives here, the CLI only
parses flags. For each trace (simulated or read from a file) and each
estimator, the bench replays the estimator over the trace twice — on the
trace as given and on a *counts-only* copy (``edge_time``/``edge_count``
removed; estimators that need edge time stamps are then reported as not
applicable) — and measures, per region:

Regions (:func:`classify`), from the ground truth ``omega_true`` (rad/s):

* **standstill**: ``|ω_true| ≤ REST_OMEGA`` (1e-3 rad/s; the simulated knob
  sticks, so at rest ω_true is exactly 0);
* **low** / **high** velocity: the other (moving) ticks. With the segment
  layout of the ``regions`` profile (10 s cycles: 1 s still, 4 s low velocity,
  1 s still, 3 s high velocity, 1 s still) a moving tick belongs to the
  segment it lies in: ``t mod 10 < 6 s`` is low, the rest high. Without that
  layout (other profiles, files) ``|ω_true| < LOW_HIGH_SPLIT`` (1 rad/s) is low.

Metrics (:func:`region_metrics`):

* ``vel_rms``, ``acc_rms``: RMS of ``estimate − truth`` over the region's ticks
  (rad/s, rad/s²; NaN where the method gives no acceleration);
* ``vel_lag_ms``, ``acc_lag_ms``: the shift s that best aligns estimate and
  truth, by least squares over integer-tick shifts ``s ∈ [LAG_MIN, LAG_MAX]``
  ticks, minimising ``mean((est[k] − truth[k − s])²)`` over the region's ticks k,
  refined by a parabola through the minimum and its two neighbours
  (:func:`best_lag`); positive = the estimate is late;
* ``false_zero``: fraction of moving ticks whose velocity estimate is exactly 0
  (LPP's false zeros, thesis fig. 6.2);
* at standstill: ``still_max_v`` (max ``|v̂|``), ``still_nonzero`` (fraction of
  ticks with ``|v̂| > ZERO_V`` = 1e-6 rad/s), ``settle_ms`` (after each stop of
  the truth lasting ≥ ``MIN_REST`` = 0.2 s, the time until ``|v̂|`` stays ≤ ZERO_V
  for the rest of the stop; the worst stop; NaN = some stop never settled),
  ``still_pos_err`` (max ``|θ̂ − θ_true|`` at standstill, counts: drift), ``rule_ms``
  (the estimator's documented standstill time at the trace's period, :func:`rule_ms`);
* ``window_at_limit`` (adaptive window only): fraction of low-velocity ticks at
  which the window reached its limit m.

Cost (:func:`update_costs`): each estimator's ``update`` timed with
``perf_counter_ns`` over every tick, repeated; the median over all timed
updates. filterpy's 3-state ``KalmanFilter.predict() + update()`` is timed in
the same run (:func:`filterpy_baseline_ns`) as the baseline.
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np
import numpy.typing as npt
from hapticbox.common import trace as trace_format
from hapticbox.common.errors import BenchError
from hapticbox.common.params import ParameterSet
from hapticbox.common.trace import FloatArray, IntArray, Trace
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.base import EncoderSpec, Estimator
from hapticbox.target.estimation.replay import Replay, replay, spec_of

#: |ω_true| at or below this is standstill, rad/s.
REST_OMEGA = 1e-3
#: without the ``regions`` layout, moving ticks below this |ω_true| are "low", rad/s.
LOW_HIGH_SPLIT = 1.0
#: a velocity estimate at or below this magnitude counts as zero, rad/s.
ZERO_V = 1e-6
#: shortest stop of the truth over which settling is measured, s.
MIN_REST = 0.2
#: shift range of the lag search, ticks.
LAG_MIN = -20
LAG_MAX = 60
#: the layout of the ``regions`` profile: cycle length, and where the high segment starts, s.
REGIONS_CYCLE = 10.0
REGIONS_HIGH_FROM = 6.0

STANDSTILL, LOW, HIGH = 0, 1, 2
#: the thesis-tuned KF-CA, the reference of the targets.
REFERENCE = "kf_ca_thesis"
#: estimators drawn in a figure each (plus the best edge-based and best counts-only).
KEY_ESTIMATORS = ("lpp", "adaptive", "kf_cv_thesis", "kf_ca_thesis")


# --- metrics on arrays -------------------------------------------------------


def classify(t: FloatArray, omega: FloatArray, layout: str | None) -> IntArray:
    """Region code per tick (STANDSTILL, LOW, HIGH) from ``|omega|`` and the segment layout.

    ``layout="regions"`` puts moving ticks with ``t mod 10 s < 6 s`` in LOW and the
    others in HIGH; any other layout splits moving ticks at ``LOW_HIGH_SPLIT``.
    """
    w = np.abs(omega)
    out = np.full(len(t), STANDSTILL, dtype=np.int64)
    moving = w > REST_OMEGA
    high = np.mod(t, REGIONS_CYCLE) >= REGIONS_HIGH_FROM if layout == "regions" else w >= LOW_HIGH_SPLIT
    out[moving & ~high] = LOW
    out[moving & high] = HIGH
    return out


def rms_error(est: FloatArray, truth: FloatArray, mask: FloatArray | IntArray | None = None) -> float:
    """RMS of ``est − truth`` over ``mask`` (all ticks if None); NaN if empty or est has NaN."""
    e = est - truth
    if mask is not None:
        e = e[np.asarray(mask, dtype=bool)]
    if len(e) == 0 or not np.all(np.isfinite(e)):
        return math.nan
    return float(np.sqrt(np.mean(e * e)))


def best_lag(
    est: FloatArray,
    truth: FloatArray,
    mask: FloatArray | IntArray | None,
    period: float,
    lo: int = LAG_MIN,
    hi: int = LAG_MAX,
) -> float:
    """Shift (s) minimising ``mean((est[k] − truth[k − s])²)`` over masked k; positive = est late.

    Integer-tick shifts in ``[lo, hi]``, then a parabola through the best shift
    and its neighbours gives a fraction of a tick. NaN if the mask is empty or
    the estimate has NaN there.
    """
    n = len(est)
    m = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    idx = np.nonzero(m)[0]
    if len(idx) == 0 or not np.all(np.isfinite(est[idx])):
        return math.nan
    shifts = np.arange(lo, hi + 1)
    sse = np.full(len(shifts), math.inf)
    for j, s in enumerate(shifts):
        k = idx[(idx - s >= 0) & (idx - s < n)]
        if len(k) > 0:
            d = est[k] - truth[k - s]
            sse[j] = float(np.mean(d * d))
    j = int(np.argmin(sse))
    frac = 0.0
    if 0 < j < len(shifts) - 1 and np.isfinite(sse[j - 1]) and np.isfinite(sse[j + 1]):
        a, b, c = sse[j - 1], sse[j], sse[j + 1]
        den = a - 2.0 * b + c
        if den > 0:
            frac = float(0.5 * (a - c) / den)
    return (float(shifts[j]) + frac) * period


def runs(mask: IntArray | FloatArray) -> list[tuple[int, int]]:
    """Maximal runs of True in ``mask`` as ``(start, stop)`` index pairs (stop exclusive)."""
    m = np.asarray(mask, dtype=bool).astype(np.int8)
    d = np.diff(np.concatenate([[0], m, [0]]))
    starts = np.nonzero(d == 1)[0]
    stops = np.nonzero(d == -1)[0]
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


def settle_time(vel: FloatArray, still: IntArray | FloatArray, period: float) -> float:
    """Worst time to settle to ``|v̂| ≤ ZERO_V`` (for good) after the truth stops, s.

    Over every standstill run of at least ``MIN_REST`` that follows motion; NaN if
    one never settles within its run, 0 if there is no such run.
    """
    worst = 0.0
    min_len = round(MIN_REST / period)
    for a, b in runs(still):
        if a == 0 or b - a < min_len:
            continue
        big = np.nonzero(~(np.abs(vel[a:b]) <= ZERO_V))[0]
        if len(big) == 0:
            continue
        last = int(big[-1])
        if last == b - a - 1:
            return math.nan
        worst = max(worst, (last + 1) * period)
    return worst


# --- runs over traces ----------------------------------------------------------


@dataclass
class Case:
    """One trace to bench, with a name and a description of what produced it."""

    name: str
    trace: Trace
    source: str  # "simulator" or the file path
    settings: str  # plant/operator settings in words, for titles and the report
    layout: str | None  # "regions" when the trace follows that profile's segments


@dataclass
class Result:
    """Metrics of one estimator on one case and input (``edges`` or ``counts``)."""

    case: str
    estimator: str
    input: str
    needs_edges: bool
    status: str = "ok"  # "ok", or why there are no numbers
    metrics: dict[str, float] = field(default_factory=dict)
    run: Replay | None = None


@dataclass
class Bench:
    """Everything one bench run produced."""

    cases: list[Case]
    results: list[Result]
    cost_ns: dict[str, float]
    baseline_ns: float
    filterpy_kf_ca_ns: float
    repeats: int
    command: str = ""

    def get(self, case: str, estimator: str, inp: str) -> Result | None:
        for r in self.results:
            if r.case == case and r.estimator == estimator and r.input == inp:
                return r
        return None


def counts_only(trace: Trace) -> Trace:
    """A copy of ``trace`` without the edge time stamp columns."""
    return dataclasses.replace(trace, edge_time=None, edge_count=None)


def simulated_case(profile: str, seconds: float, seed: int, base: ParameterSet | None = None) -> Case:
    """A trace from the physics simulator (not the real box) with the operator on ``profile``."""
    from hapticbox.target.device.simtrace import profile_set, simulate

    pset = profile_set(profile, seed, base)
    tr = simulate(pset, seconds)
    plant = pset.sim.plant
    op = pset.sim.operator
    kind = (
        f"chain-compliant (k = {plant.chain_stiffness:g} N·m/rad, encoder on the motor side)"
        if plant.chain_compliance
        else "rigid"
    )
    settings = (
        f"simulator, {kind} plant; operator '{profile}' (grasp {op.grasp_stiffness:g} N·m/rad, "
        f"{op.grasp_damping:g} N·m·s/rad, hand {op.hand_inertia:g} kg·m²), seed {seed}, {seconds:g} s, "
        f"{pset.loop.rate:g} Hz"
    )
    name = f"{profile}-seed{seed}" + ("-chain" if plant.chain_compliance else "")
    return Case(name, tr, "simulator", settings, "regions" if profile == "regions" else None)


def file_case(path: str | Path) -> Case:
    """A trace read from a file in the public format."""
    tr = trace_format.read(path)
    script = tr.meta.get("script")
    parts = [f"file {path}"]
    if "source" in tr.meta:
        parts.append(tr.meta["source"])
    if script:
        parts.append(f"operator '{script}'")
    if "seed" in tr.meta:
        parts.append(f"seed {tr.meta['seed']}")
    if tr.meta.get("plant.chain_compliance") == "True":
        parts.append("chain-compliant plant")
    return Case(Path(path).stem, tr, str(path), ", ".join(parts), "regions" if script == "regions" else None)


def select(names: Sequence[str] | None) -> list[str]:
    """The estimators to run: all registered ones, or ``names`` checked against the registry, with
    :data:`REFERENCE` added when they leave it out (every ×KF-CA ratio and target is against it)."""
    known = registry.names()
    if not names:
        return known
    bad = [n for n in names if n not in known]
    if bad:
        raise BenchError(f"--estimators: {', '.join(bad)} not known: choose from {', '.join(known)}")
    return list(dict.fromkeys([*names, REFERENCE]))


def region_metrics(
    run: Replay, trace: Trace, regions: IntArray, *, window: FloatArray | None = None
) -> dict[str, float]:
    """All metrics of one replay against the trace's truth (see the module docstring)."""
    assert trace.omega_true is not None
    assert trace.theta_true is not None
    T = trace.period
    out: dict[str, float] = {}
    has_acc = bool(np.any(np.isfinite(run.acceleration)))
    for code, name in ((LOW, "low"), (HIGH, "high"), (STANDSTILL, "standstill")):
        mask = regions == code
        out[f"{name}.ticks"] = float(np.count_nonzero(mask))
        out[f"{name}.vel_rms"] = rms_error(run.velocity, trace.omega_true, mask)
        if has_acc and trace.alpha_true is not None:
            out[f"{name}.acc_rms"] = rms_error(run.acceleration, trace.alpha_true, mask)
        else:
            out[f"{name}.acc_rms"] = math.nan
        if code != STANDSTILL:
            out[f"{name}.vel_lag_ms"] = 1e3 * best_lag(run.velocity, trace.omega_true, mask, T)
            if has_acc and trace.alpha_true is not None:
                out[f"{name}.acc_lag_ms"] = 1e3 * best_lag(run.acceleration, trace.alpha_true, mask, T)
            else:
                out[f"{name}.acc_lag_ms"] = math.nan
            n = np.count_nonzero(mask)
            out[f"{name}.false_zero"] = (
                float(np.count_nonzero(run.velocity[mask] == 0.0) / n) if n else math.nan
            )
    still = regions == STANDSTILL
    v = run.velocity[still]
    out["standstill.max_v"] = float(np.max(np.abs(v))) if len(v) else math.nan
    out["standstill.nonzero"] = float(np.mean(np.abs(v) > ZERO_V)) if len(v) else math.nan
    out["standstill.settle_ms"] = 1e3 * settle_time(run.velocity, still, T)
    pe = run.position[still] - trace.theta_true[still]
    out["standstill.pos_err_counts"] = float(np.max(np.abs(pe)) / trace.step) if len(pe) else math.nan
    if window is not None:
        low = regions == LOW
        out["low.window_at_limit"] = float(np.mean(window[low])) if np.any(low) else math.nan
    return out


def _replay_with_limit(est: Estimator, trace: Trace) -> tuple[Replay, FloatArray]:
    """Replay an adaptive-window estimator, recording ``internals()['at_limit']`` per tick."""
    from hapticbox.target.estimation.replay import readings

    est.reset()
    n = len(trace)
    pos, vel, acc, lim = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for i, r in enumerate(readings(trace)):
        e = est.update(r)
        pos[i], vel[i], acc[i] = e.position, e.velocity, e.acceleration
        lim[i] = est.internals().get("at_limit", math.nan)
    return Replay(t=trace.t.copy(), position=pos, velocity=vel, acceleration=acc), lim


def update_costs(name: str, trace: Trace, repeats: int) -> float:
    """Median cost of one ``update`` of ``name`` (default settings) over ``repeats`` replays, ns."""
    est = registry.make(name, spec_of(trace))
    samples: list[IntArray] = []
    for _ in range(repeats):
        r = replay(est, trace, timed=True)
        assert r.update_ns is not None
        samples.append(r.update_ns)
    return float(np.median(np.concatenate(samples)))


def filterpy_baseline_ns(ticks: int, repeats: int) -> float:
    """Median ns of filterpy's 3-state CA ``KalmanFilter.predict() + update(z)``, position z."""
    from filterpy.kalman import KalmanFilter
    from hapticbox.target.estimation.kalman import PRINCIPLED_Q_CA, principled_model

    model = principled_model(3, EncoderSpec(), PRINCIPLED_Q_CA)
    kf = KalmanFilter(dim_x=3, dim_z=1)
    kf.F, kf.H, kf.Q, kf.R, kf.P = model.F, model.H, model.Q, model.R, model.P0.copy()
    z = np.zeros((1, 1))
    clock = time.perf_counter_ns
    out = np.empty(ticks * repeats, dtype=np.int64)
    step = EncoderSpec().step
    for i in range(ticks * repeats):
        z[0, 0] = (i % 7) * step
        t0 = clock()
        kf.predict()
        kf.update(z)
        out[i] = clock() - t0
    return float(np.median(out))


def run_bench(
    cases: Sequence[Case],
    names: Sequence[str] | None = None,
    *,
    repeats: int = 3,
    progress: TextIO | None = None,
    command: str = "",
) -> Bench:
    """Run every selected estimator over every case, as given and counts-only; time them."""
    chosen = select(names)
    if not cases:
        raise BenchError("nothing to bench: give --profile or --trace")
    infos = {i.name: i for i in registry.available()}
    results: list[Result] = []
    total = len(cases) * len(chosen)
    done = 0
    t_start = time.perf_counter()

    def say(msg: str) -> None:
        if progress is not None:
            print(f"[{time.perf_counter() - t_start:6.1f} s] {msg}", file=progress, flush=True)

    for case in cases:
        tr = case.trace
        copies = {"edges": tr, "counts": counts_only(tr)}
        regions = classify(tr.t, tr.omega_true, case.layout) if tr.omega_true is not None else None
        for name in chosen:
            done += 1
            say(f"{done}/{total} {case.name}: {name}")
            info = infos[name]
            for inp, copy in copies.items():
                res = Result(case.name, name, inp, info.needs_edges)
                results.append(res)
                if info.needs_edges and not copy.has_edges:
                    res.status = "needs edge time stamps"
                    continue
                est = registry.make(name, spec_of(copy))
                window = None
                if name == "adaptive":
                    res.run, window = _replay_with_limit(est, copy)
                else:
                    res.run = replay(est, copy)
                if regions is None or not tr.has_truth:
                    res.status = (
                        "no ground truth (theta_true/omega_true): error, lag and standstill metrics n/a"
                    )
                    continue
                res.metrics = region_metrics(res.run, tr, regions, window=window)
                res.metrics["standstill.rule_ms"] = rule_ms(name, tr.period)
    # costs: on the first case's full trace (edge estimators on the edge copy)
    cost_trace = cases[0].trace
    cost: dict[str, float] = {}
    for name in chosen:
        if infos[name].needs_edges and not cost_trace.has_edges:
            continue
        say(f"timing {name} ({repeats} × {len(cost_trace)} updates)")
        cost[name] = update_costs(name, cost_trace, repeats)
    say("timing filterpy KalmanFilter predict+update (baseline) and kf_ca impl=filterpy")
    baseline = filterpy_baseline_ns(min(len(cost_trace), 20000), repeats)
    ref_est = registry.make("kf_ca", spec_of(cost_trace), {"impl": "filterpy"})
    ref_ns: list[IntArray] = []
    for _ in range(repeats):
        r = replay(ref_est, cost_trace, timed=True)
        assert r.update_ns is not None
        ref_ns.append(r.update_ns)
    fp_ca = float(np.median(np.concatenate(ref_ns)))
    say("done")
    return Bench(list(cases), results, cost, baseline, fp_ca, repeats, command)


# --- choosing (judging the targets is benchmarks/estimators/targets.py) -----------


def _score(r: Result) -> float:
    """Geometric mean of low and high velocity RMS: the ranking of "best"."""
    lo, hi = r.metrics.get("low.vel_rms", math.nan), r.metrics.get("high.vel_rms", math.nan)
    return math.sqrt(lo * hi) if lo > 0 and hi > 0 else math.inf


def best(bench: Bench, case: str, inp: str, *, uses_edges: bool | None = None) -> Result | None:
    """The estimator with the lowest geometric-mean velocity RMS (low, high) on ``case``/``inp``.

    ``uses_edges=True`` restricts to estimators that need edge time stamps; on the
    counts-only input only those that do not need them have numbers.
    """
    pool = [
        r
        for r in bench.results
        if r.case == case
        and r.input == inp
        and r.metrics
        and (uses_edges is None or r.needs_edges == uses_edges)
        and math.isfinite(_score(r))
    ]
    return min(pool, key=_score) if pool else None


def _m(r: Result | None, key: str) -> float:
    return r.metrics.get(key, math.nan) if r is not None else math.nan


def rule_ms(name: str, period: float = 1e-3) -> float:
    """The documented standstill time of an estimator: its ``timeout``, ``m`` or window, ms
    (windows counted in samples are converted at ``period`` s)."""
    info = registry.info(name)
    d = {s.name: s.default for s in info.settings}
    for key in ("timeout", "m", "max_window"):
        v = d.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return 1e3 * float(v)
    ms = 1e3 * period  # one sample, ms
    if name == "lpp":
        return ms
    if name in ("bde", "tse"):
        o = d.get("order", 2)
        return (float(o) + 2.0) * ms if isinstance(o, int) else math.nan
    if name == "lsf":
        o = d.get("window", math.nan)
        return float(o) * ms if isinstance(o, (int, float)) else math.nan
    return math.nan  # Kalman filters without a standstill rule decay asymptotically


# --- outputs -------------------------------------------------------------------

METRIC_UNITS = {
    "ticks": "ticks",
    "vel_rms": "rad/s",
    "acc_rms": "rad/s^2",
    "vel_lag_ms": "ms",
    "acc_lag_ms": "ms",
    "false_zero": "1",
    "max_v": "rad/s",
    "nonzero": "1",
    "settle_ms": "ms",
    "pos_err_counts": "counts",
    "window_at_limit": "1",
    "rule_ms": "ms",
}


def write_csv(bench: Bench, path: Path) -> None:
    """Long format: case, estimator, input, region, metric, value, unit, status."""
    import csv

    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["case", "estimator", "input", "region", "metric", "value", "unit", "status"])
        for r in bench.results:
            if not r.metrics:
                w.writerow([r.case, r.estimator, r.input, "", "", "", "", r.status])
                continue
            for key, v in r.metrics.items():
                region, metric = key.split(".", 1)
                w.writerow(
                    [
                        r.case,
                        r.estimator,
                        r.input,
                        region,
                        metric,
                        _csv(v),
                        METRIC_UNITS.get(metric, ""),
                        r.status,
                    ]
                )
        for name, ns in bench.cost_ns.items():
            w.writerow(
                [bench.cases[0].name, name, "edges", "all", "update_cost_median", _csv(ns / 1e3), "us", "ok"]
            )
        w.writerow(
            [
                bench.cases[0].name,
                "filterpy.KalmanFilter(3)",
                "",
                "all",
                "predict_update_median",
                _csv(bench.baseline_ns / 1e3),
                "us",
                "ok",
            ]
        )
        w.writerow(
            [
                bench.cases[0].name,
                "kf_ca impl=filterpy",
                "",
                "all",
                "update_cost_median",
                _csv(bench.filterpy_kf_ca_ns / 1e3),
                "us",
                "ok",
            ]
        )


def _csv(v: float) -> str:
    return "" if math.isnan(v) else repr(float(v))


def _f(v: float, digits: int = 4) -> str:
    if isinstance(v, float) and math.isnan(v):
        return "–"
    return f"{v:.{digits}g}"


def markdown(bench: Bench, figures: Iterable[str] = ()) -> str:
    """The results as markdown: settings, per-region tables, standstill, cost, figures.

    Numbers only: whether they meet the issue's targets is judged outside the package,
    by ``benchmarks/estimators/targets.py`` on ``metrics.csv``.
    """
    L: list[str] = ["# Motion-estimation bench results", ""]
    if bench.command:
        L += [f"Command: `{bench.command}`", ""]
    L += [
        "Every number comes from the simulator (a physics model of the Haptic Box), not the real box, "
        "unless a case names a recorded file. Estimators run with their registry defaults.",
        "",
        f"Regions from the truth: standstill |ω_true| ≤ {REST_OMEGA:g} rad/s; moving ticks are low "
        f"or high by "
        f"the regions layout (t mod {REGIONS_CYCLE:g} s < {REGIONS_HIGH_FROM:g} s: low) or, without it, "
        f"|ω_true| < {LOW_HIGH_SPLIT:g} rad/s. Lag: least squares over integer shifts {LAG_MIN}..{LAG_MAX} "
        "ticks with a parabolic refinement; positive = late. 'counts' = the trace with its edge "
        "columns removed.",
        "",
    ]
    for case in bench.cases:
        c = case.name
        L += [f"## Case {c}", "", f"{case.settings}.", ""]
        rows = [r for r in bench.results if r.case == c]
        if not any(r.metrics for r in rows):
            L += [f"**No metrics**: {rows[0].status if rows else 'no results'}.", ""]
            continue
        ref = bench.get(c, REFERENCE, "edges")
        counted = next(r for r in rows if r.metrics)  # the regions are the trace's, not an estimator's
        if ref is None or not ref.metrics:
            why = ref.status if ref is not None and ref.status else "it was not run"
            L += [f"No ×KF-CA ratios in this case: the reference {REFERENCE} has no metrics ({why}).", ""]
        for reg in ("low", "high"):
            n = int(counted.metrics.get(f"{reg}.ticks", 0))
            L += [
                f"### {reg} velocity ({n} ticks)",
                "",
                "| estimator | input | vel RMS rad/s | ×KF-CA | vel lag ms | acc RMS rad/s² | ×KF-CA "
                "| acc lag ms | false zeros |",
                "|---|---|---|---|---|---|---|---|---|",
            ]
            for r in rows:
                if not r.metrics:
                    continue
                if r.input == "counts" and not r.needs_edges and _same(bench, r):
                    continue
                vr = r.metrics[f"{reg}.vel_rms"]
                ar = r.metrics[f"{reg}.acc_rms"]
                L.append(
                    f"| {r.estimator} | {r.input} | {_f(vr)} | {_f(vr / _m(ref, f'{reg}.vel_rms'), 3)} | "
                    f"{_f(r.metrics[f'{reg}.vel_lag_ms'], 3)} | {_f(ar)} | "
                    f"{_f(ar / _m(ref, f'{reg}.acc_rms'), 3)} | "
                    f"{_f(r.metrics[f'{reg}.acc_lag_ms'], 3)} | "
                    f"{100 * r.metrics[f'{reg}.false_zero']:.1f} % |"
                )
            L.append("")
        n = int(counted.metrics.get("standstill.ticks", 0))
        L += [
            f"### standstill ({n} ticks)",
            "",
            "| estimator | input | max abs v rad/s | nonzero | settle ms (worst stop) | rule ms | "
            "max pos. error counts |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            if not r.metrics or (r.input == "counts" and not r.needs_edges and _same(bench, r)):
                continue
            st = r.metrics["standstill.settle_ms"]
            L.append(
                f"| {r.estimator} | {r.input} | {_f(r.metrics['standstill.max_v'], 3)} | "
                f"{100 * r.metrics['standstill.nonzero']:.1f} % | "
                f"{'never' if math.isnan(st) else f'{st:.0f}'} | "
                f"{_f(r.metrics['standstill.rule_ms'], 3)} | "
                f"{_f(r.metrics['standstill.pos_err_counts'], 3)} |"
            )
        skipped = [r.estimator for r in rows if r.input == "counts" and not r.metrics]
        L += [
            "",
            "Counts-only rows are shown only where they differ from the edge run (estimators that do not "
            "use edges give identical numbers on both). "
            + (
                f"Not applicable from counts alone (need edge time stamps): {', '.join(skipped)}."
                if skipped
                else ""
            ),
            "",
        ]
    L += [
        "## Cost per update",
        "",
        f"Median over {bench.repeats} replays of every tick of the first case, `perf_counter_ns` around each "
        "call (its own ≈ 0.1 µs included), this run.",
        "",
        "| estimator | median µs |",
        "|---|---|",
    ]
    for name, ns in bench.cost_ns.items():
        L.append(f"| {name} | {ns / 1e3:.2f} |")
    L += [
        f"| filterpy `KalmanFilter` (3 states) predict+update | {bench.baseline_ns / 1e3:.2f} |",
        f"| kf_ca impl=filterpy (same logic on filterpy) | {bench.filterpy_kf_ca_ns / 1e3:.2f} |",
        "",
    ]
    figs = list(figures)
    if figs:
        L += ["## Figures", ""] + [f"- `{f}`" for f in figs]
    return "\n".join(L) + "\n"


def _same(bench: Bench, r: Result) -> bool:
    o = bench.get(r.case, r.estimator, "edges")
    if o is None or o.run is None or r.run is None:
        return False
    return bool(np.array_equal(o.run.velocity, r.run.velocity, equal_nan=True))


# --- figures -------------------------------------------------------------------


def monitor_velocity(trace: Trace) -> FloatArray | None:
    """The monitor encoder's velocity, differentiated once per tick (LPP), rad/s."""
    if trace.monitor_count is None:
        return None
    cpr = float(trace.meta.get("monitor_counts_per_rev", 10.0 * trace.counts_per_rev))
    d = np.diff(trace.monitor_count.astype(float), prepend=float(trace.monitor_count[0]))
    return d * (2.0 * math.pi / cpr) / trace.period


def monitor_acceleration(trace: Trace, n: int = 5) -> FloatArray | None:
    """Second difference of the monitor position over n ticks, rad/s² (smooths its steps)."""
    if trace.monitor_count is None:
        return None
    cpr = float(trace.meta.get("monitor_counts_per_rev", 10.0 * trace.counts_per_rev))
    th = trace.monitor_count.astype(float) * (2.0 * math.pi / cpr)
    out = np.zeros(len(th))
    # the central second difference about k, (θ[k+n] − 2θ[k] + θ[k−n])/(nT)², stored at k:
    # it is not causal, but it is a reference for the figures, and this way it is not n T late
    out[n:-n] = (th[2 * n :] - 2.0 * th[n:-n] + th[: -2 * n]) / (n * trace.period) ** 2
    return out


def _zoom(
    t: FloatArray, regions: IntArray | None, code: int, width: float, layout: str | None
) -> tuple[float, float] | None:
    if layout == "regions":
        centre = 2.0 if code == LOW else 7.5  # the low and high segments peak there
        if t[-1] < centre + width / 2:
            return None
        return centre - width / 2, centre + width / 2
    if regions is None:
        return None
    rr = runs(regions == code)
    if not rr:
        return None
    a, b = max(rr, key=lambda x: x[1] - x[0])
    mid = 0.5 * (t[a] + t[b - 1])
    return mid - width / 2, mid + width / 2


def plot(
    case: Case,
    result: Result,
    path: Path,
    *,
    quantity: str = "velocity",
    label: str = "",
) -> None:
    """A figure in the style of thesis figs 6.2, 6.4–6.8: estimate, monitor, truth; two zooms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.axes import Axes

    tr = case.trace
    assert result.run is not None
    t = tr.t
    span = t <= min(t[-1], REGIONS_CYCLE) if case.layout == "regions" else np.ones(len(t), dtype=bool)
    if quantity == "velocity":
        est, truth, mon = result.run.velocity, tr.omega_true, monitor_velocity(tr)
        unit, sym, mon_label = "rad/s", "ω", "monitor encoder (Δθ_m/T)"
    else:
        est, truth, mon = result.run.acceleration, tr.alpha_true, monitor_acceleration(tr)
        unit, sym, mon_label = "rad/s²", "α", "monitor encoder (2nd difference over 5 ticks)"
    regions = classify(t, tr.omega_true, case.layout) if tr.omega_true is not None else None
    fig = plt.figure(figsize=(11, 7.5))
    gs = fig.add_gridspec(2, 2, height_ratios=[1.0, 1.0])
    top = fig.add_subplot(gs[0, :])
    zooms = [
        (fig.add_subplot(gs[1, 0]), _zoom(t, regions, LOW, 0.3, case.layout), "low velocity"),
        (fig.add_subplot(gs[1, 1]), _zoom(t, regions, HIGH, 0.1, case.layout), "high velocity"),
    ]

    def draw(ax: Axes, sel: npt.NDArray[np.bool_]) -> None:
        if mon is not None:
            ax.plot(t[sel], mon[sel], color="0.6", lw=0.8, label=mon_label)
        if truth is not None:
            ax.plot(t[sel], truth[sel], color="k", lw=1.0, ls="--", label=f"truth {sym}_true")
        ax.plot(t[sel], est[sel], color="tab:red", lw=1.0, label=f"{result.estimator} ({result.input})")
        ax.set_xlabel("time t [s]")
        ax.set_ylabel(f"{quantity} {sym} [{unit}]")
        ax.grid(True, alpha=0.3)

    draw(top, span)
    top.legend(loc="upper right", fontsize=8)
    for ax, win, what in zooms:
        if win is None:
            ax.set_visible(False)
            continue
        sel = (t >= win[0]) & (t <= win[1])
        draw(ax, sel)
        ax.set_title(f"magnified: {what}, {win[0]:.2f}–{win[1]:.2f} s", fontsize=9)
        ylo = np.nanmin([np.nanmin(a[sel]) for a in (est, truth, mon) if a is not None])
        yhi = np.nanmax([np.nanmax(a[sel]) for a in (est, truth, mon) if a is not None])
        top.axvspan(win[0], win[1], color="tab:blue", alpha=0.12)
        pad = 0.05 * (yhi - ylo + 1e-12)
        ax.set_ylim(ylo - pad, yhi + pad)
    m = result.metrics
    stats = ""
    if m:
        key = "vel" if quantity == "velocity" else "acc"
        stats = (
            f"RMS error low {_f(m[f'low.{key}_rms'], 3)}, high {_f(m[f'high.{key}_rms'], 3)} {unit}; "
            f"lag low {_f(m[f'low.{key}_lag_ms'], 2)} ms, high {_f(m[f'high.{key}_lag_ms'], 2)} ms"
        )
    info = registry.info(result.estimator)
    defaults = ", ".join(f"{s.name}={s.default}" for s in info.settings) or "no settings"
    head = textwrap.fill(f"{label}{result.estimator} {quantity} estimate ({result.input}; {defaults})", 150)
    fig.suptitle(f"{head}\n{case.settings}\n{stats}", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.92 - 0.02 * head.count("\n")))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figures(bench: Bench, out: Path, progress: TextIO | None = None) -> list[str]:
    """The figures of every case with truth: key estimators, best edge-based, best counts-only."""
    written: list[str] = []
    for case in bench.cases:
        c = case.name
        todo: list[tuple[Result, str, str]] = []
        for name in KEY_ESTIMATORS:
            r = bench.get(c, name, "edges")
            if r is not None and r.run is not None:
                todo.append((r, "velocity", ""))
        r = bench.get(c, REFERENCE, "edges")
        if r is not None and r.run is not None:
            todo.append((r, "acceleration", ""))
        be = best(bench, c, "edges", uses_edges=True)
        if be is not None:
            todo.append((be, "velocity", "best edge-based: "))
            if np.any(np.isfinite(be.run.acceleration)) if be.run is not None else False:
                todo.append((be, "acceleration", "best edge-based: "))
        bc = best(bench, c, "counts")
        if bc is not None:
            todo.append((bc, "velocity", "best from counts alone: "))
        if not case.trace.has_truth:
            todo = [(r, q, lab) for r, q, lab in todo if q == "velocity"]
        for r, q, lab in todo:
            tag = (
                "best-edges-"
                if lab.startswith("best edge")
                else ("best-counts-" if lab.startswith("best from") else "")
            )
            fname = f"{c}_{tag}{r.estimator}_{q}.png"
            if progress is not None:
                print(f"plot {fname}", file=progress, flush=True)
            plot(case, r, out / fname, quantity=q, label=lab)
            written.append(fname)
    return written


def write_all(bench: Bench, out: Path, *, plots: bool = True, progress: TextIO | None = None) -> list[Path]:
    """results.md, metrics.csv and the PNGs into ``out``; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    figs = figures(bench, out, progress) if plots else []
    write_csv(bench, out / "metrics.csv")
    (out / "results.md").write_text(markdown(bench, figs))
    return [out / "results.md", out / "metrics.csv", *(out / f for f in figs)]
