"""Z-width sweeps: every cell of a grid on the batch loop, classified by the criterion.

A sweep is one configuration (:class:`Config`: mode, estimator and its
settings, force-feedback gain, passivity controller, operator case and its
excitations, run length, noise seed) over the cells of a
:class:`~hapticbox.host.zwidth.grid.Grid`. Every cell runs once per excitation
of the case (``Config.excitation`` = ``"all"``, the default, or one by name):
the excitations that let go at the same time share one batch (a
:class:`~hapticbox.target.batch.script.ScriptSet`: one script per point), and a
cell's verdict and metrics are its worst excitation's
(:func:`hapticbox.host.zwidth.criterion.worst`).
The plant is the parameter set's ``sim.plant`` (the default rigid Haptic Box
unless ``overrides`` change it); the safety layer runs with its defaults
(torque limit 2.5 N·m, velocity limit 30 rad/s) and without the host
watchdog. The cells are split over ``workers`` processes (fork), each
running one :class:`~hapticbox.target.batch.loop.BatchLoop`.

:func:`run_sequential` runs one cell on the real-time
:class:`~hapticbox.target.loop.loop.Loop` over a
:class:`~hapticbox.target.device.sim.SimDevice` (virtual clock), with the
same scripts (as ``csv`` operator rows in the set), one run per excitation, and
the same metrics: the reference the batch is tested against, and the timing
baseline.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from hapticbox.common.params import ParameterSet, Scalar
from hapticbox.common.telemetry import SafetyState
from hapticbox.host.zwidth import cases as casemod
from hapticbox.host.zwidth import criterion
from hapticbox.host.zwidth.criterion import Accumulator, Metrics
from hapticbox.target.batch.loop import BatchLoop
from hapticbox.target.batch.script import PiecewiseScript, ScriptSet

Array = npt.NDArray[np.float64]
Progress = Callable[[str], None]


@dataclass(frozen=True)
class Config:
    """One rendering configuration, as swept."""

    mode: str = "impedance"
    estimator: str = "kf_ca_thesis"
    settings: Mapping[str, Scalar] = field(default_factory=dict)
    kp_force: float | None = None  # None: the set's default (thesis −0.2)
    passivity: bool = False
    #: the port the passivity observer watches (``passivity.port``), if ``passivity``
    passivity_port: str = "motor"
    case: str = "firm"
    seconds: float = 2.0
    seed: int = 0
    overrides: Mapping[str, Scalar] = field(default_factory=dict)
    #: (J_h, B_g, K_g) in place of the case's hand (the calibration varies it)
    hand: tuple[float, float, float] | None = None
    #: the loop rate, Hz (None: the set's, 1 kHz), with the estimator re-derived for it (:func:`at_rate`)
    rate: float | None = None
    #: the case's excitations run, ``"all"`` (the worst decides) or one by name
    excitation: str = "all"

    def excitations(self) -> tuple[casemod.Excitation, ...]:
        """The excitations this configuration runs (ParameterError naming ``--excitation``)."""
        case = self.operator()
        if self.excitation == "all":
            return case.excitations()
        return (case.excitation(self.excitation),)

    def operator(self) -> casemod.OperatorCase:
        case = casemod.get(self.case)
        if self.hand is None:
            return case
        J, B, K = self.hand
        return casemod.OperatorCase(
            case.name, f"{case.name} with J_h={J:g}, B_g={B:g}, K_g={K:g}", J, B, K, case.release
        )

    def pset(
        self, cell: Mapping[str, float] | None = None, script: PiecewiseScript | None = None
    ) -> ParameterSet:
        """The parameter set of this configuration (and of one cell, if given)."""
        case = self.operator()
        values: dict[str, Any] = {
            "controller.mode": self.mode,
            "estimator.name": self.estimator,
            "passivity.enabled": self.passivity,
            "passivity.port": self.passivity_port,
            "safety.watchdog": False,
            "sim.seed": self.seed,
        }
        values.update(case.settings())
        if self.kp_force is not None:
            values["controller.kp_force"] = self.kp_force
        settings = (
            at_rate(self.estimator, self.settings, self.rate) if self.rate is not None else self.settings
        )
        for key, v in settings.items():
            values[f"estimator.settings.{key}"] = v
        if self.rate is not None:
            values["loop.rate"] = float(self.rate)
        if cell is not None:
            values["environment.stiffness"] = float(cell["k"])
            values["environment.damping"] = float(cell["b"])
            values["environment.inertia"] = float(cell["I"])
        if script is not None:  # the script as rows in the set: no file
            values.update(script.settings())
        values.update(self.overrides)
        return ParameterSet.default().with_values(values)

    def describe(self) -> str:
        est = self.estimator + (
            "(" + ", ".join(f"{k}={v}" for k, v in sorted(self.settings.items())) + ")"
            if self.settings
            else ""
        )
        kp = f", K_p={self.kp_force:g}" if self.mode == "impedance-ff" and self.kp_force is not None else ""
        pc = f", passivity on ({self.passivity_port} port)" if self.passivity else ""
        rate = f", {self.rate:g} Hz" if self.rate is not None else ""
        exc = "" if self.excitation == "all" else f" ({self.excitation} only)"
        return f"{self.mode}{kp}, {est}{pc}, operator {self.case}{exc}{rate}"


#: the period the estimators' per-sample tunings were made for (the thesis' 1 kHz), s
TUNED_PERIOD = 1e-3


def at_rate(estimator: str, settings: Mapping[str, Scalar], rate: float) -> dict[str, Scalar]:
    """The estimator's settings re-derived for the period T = 1/``rate`` from their 1 kHz values
    (r = T/T₀, T₀ = 1 ms), so that the filter keeps its behaviour in time, not in samples:

    * ``kf_ca_thesis``, ``kf_cv_thesis``: Q = q²·I per sample is a random walk, whose variance
      per sample scales with T: q ← q·√r (``square_q``; q·r otherwise); the acceleration's
      second difference keeps its span n·T = 20 ms: ``accel_lag`` ← max(1, round(n/r));
    * ``kf_ca``, ``kf_cv``: q is the variance of the white jerk's (acceleration's) increment
      per period: q ← q·r. R = Δ²/12 (quantisation) is per sample already;
    * ``lpp``: nothing to re-derive.

    Not re-derived (per-sample constants in their modules): the thesis filter's R =
    diag(0.01, 0.1, 1) (its velocity and acceleration measurements' noise grows as 1/T and 1/T²,
    which R does not follow) and the transducer filter's Q = 0.0005, R = 0.1. Settings given
    explicitly are the user's and kept as given."""
    from hapticbox.target.estimation import registry

    given = dict(settings)
    full = registry.resolve(estimator, given)
    r = (1.0 / rate) / TUNED_PERIOD
    out: dict[str, Scalar] = dict(given)
    if estimator in ("kf_ca_thesis", "kf_cv_thesis"):
        if "q" not in given:
            q = float(full["q"])
            out["q"] = q * math.sqrt(r) if full.get("square_q", True) else q * r
        if "accel_lag" in full and "accel_lag" not in given:
            out["accel_lag"] = max(1, round(int(full["accel_lag"]) / r))
    elif estimator in ("kf_ca", "kf_cv") and "q" not in given:
        out["q"] = float(full["q"]) * r
    return out


@dataclass
class Result:
    """A sweep's cells (k, b, I arrays), metrics and verdicts."""

    config: Config
    cells: dict[str, Array]
    metrics: Metrics
    valid: npt.NDArray[np.bool_]  # False: nothing to render (admittance with k = b = I = 0)

    @property
    def stable(self) -> npt.NDArray[np.bool_]:
        return self.metrics.stable | ~self.valid


def _groups(excitations: tuple[casemod.Excitation, ...]) -> list[list[int]]:
    """Indices of the excitations that let go at the same time (or never): one batch each."""
    out: dict[float | None, list[int]] = {}
    for i, e in enumerate(excitations):
        out.setdefault(e.release(), []).append(i)
    return list(out.values())


def _run_chunk(args: tuple[Config, dict[str, Array], int]) -> tuple[Metrics, npt.NDArray[np.bool_]]:
    cfg, cells, report_every = args
    n = cells["k"].size
    pset = cfg.pset()
    case = cfg.operator()
    exc = cfg.excitations()
    period = 1.0 / pset.loop.rate
    ticks = round(cfg.seconds / period)
    runs: list[Metrics | None] = [None] * len(exc)
    valid = np.ones(n, dtype=bool)
    for group in _groups(exc):
        e_n = len(group)
        index = np.repeat(np.arange(e_n), n)  # excitation of each point: group[0] × n cells, then …
        script = ScriptSet([exc[i].script() for i in group], index) if e_n > 1 else exc[group[0]].script()
        loop = BatchLoop(
            pset,
            n * e_n,
            inertia=np.tile(cells["I"], e_n),
            damping=np.tile(cells["b"], e_n),
            stiffness=np.tile(cells["k"], e_n),
            hand_inertia=case.hand_inertia,
            grasp_damping=case.grasp_damping,
            grasp_stiffness=case.grasp_stiffness,
            script=script,
        )
        ends = np.array([exc[i].end for i in group])[index]
        acc = Accumulator(
            n * e_n, cfg.seconds, period, loop.limit, ends=ends, excitation=np.array(group)[index]
        )

        def observe(lp: BatchLoop, acc: Accumulator = acc) -> None:
            acc.observe(lp.plant.t, lp.plant.omega_knob, lp.tau_cmd, lp.tripped)
            if report_every and lp.ticks % report_every == 0:
                print(f"  {lp.ticks}/{ticks} ticks", file=sys.stderr, flush=True)

        loop.run(ticks, observe)
        m = acc.metrics()
        for j, i in enumerate(group):
            runs[i] = m.take(np.arange(j * n, (j + 1) * n))
        if loop.admittance is not None:
            valid = loop.admittance.valid[:n].copy()
    done = [r for r in runs if r is not None]
    return criterion.worst(criterion.concat(done), n), valid


def _concat(parts: list[Metrics]) -> Metrics:
    return criterion.concat(parts)


def default_workers(n_cells: int) -> int:
    return max(1, min(os.cpu_count() or 1, math.ceil(n_cells / 1000)))


def run(
    cfg: Config,
    cells: Mapping[str, Array],
    workers: int | None = None,
    progress: Progress | None = None,
) -> Result:
    """Every cell of ``cells`` (arrays k, b, I) under ``cfg``, on the batch loop."""
    n = int(np.asarray(cells["k"]).size)
    cells_ = {name: np.asarray(cells[name], dtype=float).ravel() for name in ("k", "b", "I")}
    cfg.pset()  # validate before forking
    w = default_workers(n) if workers is None else max(1, min(workers, n))
    bounds = np.linspace(0, n, w + 1).astype(int)
    chunks = [
        (cfg, {name: a[bounds[i] : bounds[i + 1]] for name, a in cells_.items()}, 0)
        for i in range(w)
        if bounds[i + 1] > bounds[i]
    ]
    if progress is not None:
        progress(f"{n} cells × {cfg.seconds:g} s on {len(chunks)} process(es): {cfg.describe()}")
    if len(chunks) == 1:
        parts = [_run_chunk(chunks[0])]
    else:
        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(len(chunks)) as pool:
            parts = []
            for i, part in enumerate(pool.imap(_run_chunk, chunks)):
                parts.append(part)
                if progress is not None:
                    progress(f"  chunk {i + 1}/{len(chunks)} done")
    metrics = _concat([p[0] for p in parts])
    valid = np.concatenate([p[1] for p in parts])
    return Result(cfg, cells_, metrics, valid)


def run_sequential(
    cfg: Config, cell: Mapping[str, float], record: bool = False
) -> tuple[Metrics, Array | None]:
    """One cell on the real-time Loop over SimDevice (virtual clock), once per excitation, and its
    worst run's metrics; optionally the telemetry rows of the first excitation's run (``flick``
    under ``"all"``: :meth:`~hapticbox.host.zwidth.cases.OperatorCase.script`)."""
    from hapticbox.target.device.sim import SimDevice
    from hapticbox.target.loop.loop import Loop
    from hapticbox.target.loop.telemetry import INDEX, TelemetryRing

    exc = cfg.excitations()
    runs = []
    first_rows: Array | None = None
    for e_i, e in enumerate(exc):
        pset = cfg.pset(cell, e.script())
        period = 1.0 / pset.loop.rate
        ticks = round(cfg.seconds / period)
        dev = SimDevice(pset.sim, period=period)
        loop = Loop(dev, pset, ring=TelemetryRing(capacity=ticks + 1))
        loop.start()
        loop.run(ticks=ticks)
        rows = loop.ring.latest(ticks)
        acc = Accumulator(1, cfg.seconds, period, loop.safety.limit, ends=e.end, excitation=np.array([e_i]))
        for r in rows:
            acc.observe(
                float(r[INDEX["t"]]),
                np.array([r[INDEX["omega_true"]]]),
                np.array([r[INDEX["tau_cmd"]]]),
                np.array([r[INDEX["safety_state"]] == SafetyState.FAULT]),
            )
        runs.append(acc.metrics())
        if e_i == 0:
            first_rows = rows
    return criterion.worst(criterion.concat(runs), 1), (first_rows if record else None)
