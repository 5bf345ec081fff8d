"""Theory beside the Z-width measurement: the linearised sampled loop and the passivity bound.

**The linear sampled-data loop** (open-loop impedance on the rigid plant, Coulomb
friction and quantisation left out). Continuous plant at the knob, with the
operator case's hand when it holds (J_h moves with the knob, B_g and K_g tie it
to the held intended angle) and none when it has let go::

    (J + J_h)·θ̈ = τ_m − (b_v + B_g)·θ̇ − K_g·θ          [N·m]
    τ_i·τ̇_m   = u − τ_m                                 (the amplifier's current lag τ_i)

with J the rotor and mechanism inertia at the knob (kg·m²), b_v the viscous
friction (N·m·s/rad) and u the knob torque written, held over each period T
(zero-order hold). Its exact ZOH discretisation (:func:`scipy.signal.cont2discrete`)
gives the pulse transfer function P(z) = θ(n)/u(n) (rad/N·m). The loop's timing is
the simulator's: tick n reads θ(t_n), estimates and writes u(n), which acts over
[t_n, t_{n+1}] (no computation delay beyond the hold; see
:mod:`hapticbox.target.batch.loop`).

The estimator is the batch loop's own implementation, identified as what it is on
a fine encoder, a linear filter: its responses to a unit step of the count after its
covariance has converged give impulse responses h_p, h_v, h_a (rad, rad/s, rad/s²
per rad), so E_p(z), E_v(z), E_a(z) are its transfer functions from θ(n) to
θ̂(n), θ̂̇(n), θ̂̈(n) (:func:`scipy.signal.freqz` of the taps). The controller is

    u(n) = −C(z)·θ(n),   C(z) = I·E_a(z) + b·E_v(z) + k·E_p(z)      (thesis eq. 6.11)

and the loop is stable while no root of 1 + P(z)·C(z) = 0 lies on or outside the
unit circle. Sweeping one parameter x (k, b or I) from 0, with C = C₀ + x·C_x and a
stable loop at x = 0, the first x at which a root reaches the circle is where
1 + x·G(e^{jωT}) = 0, G = P·C_x/(1 + P·C₀), at a frequency where G is real and
negative (Nyquist): x_max = min over those ω of −1/G(e^{jωT}) (:func:`boundary`).

**Colgate–Schenkel** (1997): a sampled virtual wall of stiffness K and damping B
(backward difference, ZOH) on a device of physical damping b_phys is passive iff

    b_phys > K·T/2 + |B|

with b_phys the device's viscous friction, plus the grasp damping B_g when the
hand holds (:func:`passivity_k`). It ignores the estimator and the current lag:
a sufficient condition for stability with any passive hand, far inside the
linear-loop boundary.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import ParameterError
from hapticbox.host.zwidth import sweep
from hapticbox.host.zwidth.grid import Grid
from hapticbox.target.batch import estimators as best
from hapticbox.target.device.plant import PlantModel
from hapticbox.target.estimation.base import EncoderSpec

Array = npt.NDArray[np.float64]
CArray = npt.NDArray[np.complex128]

#: ticks the estimator runs on a constant count before its step (its covariance converges)
WARMUP = 3000
#: impulse-response taps kept (s: TAPS·T); the estimators' responses die out well within this
TAPS = 4000
#: the coarse frequency grid's points (log-spaced up to the Nyquist frequency), refined by bisection
N_FREQ = 4000


@dataclass(frozen=True)
class Plant:
    """The linearised plant at the knob: inertia J (kg·m²), damping B (N·m·s/rad), stiffness K
    (N·m/rad, the grasp's), current lag τ_i (s), period T (s)."""

    J: float
    B: float
    K: float
    lag: float
    period: float

    @cached_property
    def _tf(self) -> tuple[Array, Array]:
        """P(z)'s numerator and denominator (the ZOH discretisation, once)."""
        from scipy import signal

        J, B, K, tau = self.J, self.B, self.K, self.lag
        if tau > 0.0:
            A = np.array([[0.0, 1.0, 0.0], [-K / J, -B / J, 1.0 / J], [0.0, 0.0, -1.0 / tau]])
            Bm = np.array([[0.0], [0.0], [1.0 / tau]])
            Cm = np.array([[1.0, 0.0, 0.0]])
        else:
            A = np.array([[0.0, 1.0], [-K / J, -B / J]])
            Bm = np.array([[0.0], [1.0 / J]])
            Cm = np.array([[1.0, 0.0]])
        Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, Bm, Cm, np.zeros((1, 1))), self.period, method="zoh")
        num, den = signal.ss2tf(Ad, Bd, Cd, Dd)
        return np.asarray(num[0], dtype=float), np.asarray(den, dtype=float)

    def response(self, w: Array) -> CArray:
        """P(e^{jωT}) = θ(n)/u(n), rad/(N·m), at angular frequencies ``w`` (rad/s)."""
        num, den = self._tf
        z = np.exp(1j * np.asarray(w, dtype=float) * self.period)
        return np.asarray(np.polyval(num, z) / np.polyval(den, z), dtype=np.complex128)


@dataclass(frozen=True)
class CompensatedPlant(Plant):
    """P(z)·L(z): the plant behind the current-lag compensator (``controller.lag_compensation`` =
    ``compensation`` s, :class:`hapticbox.target.control.lag.LagCompensator`, its lead
    L(z) = (1 − a·z⁻¹)/(1 − a), a = e^(−T/τ_c)) on the torque written."""

    compensation: float = 0.0

    def response(self, w: Array) -> CArray:
        from hapticbox.target.control.lag import LagCompensator

        P = super().response(w)
        lead = LagCompensator(self.period, self.compensation).response(w)
        return np.asarray(P * lead, dtype=np.complex128)


def plant_of(cfg: sweep.Config) -> Plant:
    """The linearised plant of a configuration's set and operator case (rigid plants only)."""
    pset = cfg.pset()
    m = PlantModel(pset.sim)
    if m.n_groups != 1:
        raise ParameterError(
            [("sim.plant", "the linear model covers the rigid plant (no chain or transducer compliance)")]
        )
    case = cfg.operator()
    held = not case.release
    plant = Plant(
        J=m.J[0] + (case.hand_inertia if held else 0.0),
        B=m.visc[0] + (case.grasp_damping if held else 0.0),
        K=case.grasp_stiffness if held else 0.0,
        lag=m.lag,
        period=1.0 / pset.loop.rate,
    )
    lead = pset.controller.lag_compensation  # the current-lag compensator's lead, when it is on
    return CompensatedPlant(**vars(plant), compensation=lead) if lead > 0.0 else plant


@dataclass(frozen=True)
class EstimatorTaps:
    """Impulse responses of θ̂, θ̂̇, θ̂̈ to θ (per rad; ``acceleration`` None if it gives none)."""

    position: Array
    velocity: Array
    acceleration: Array | None
    period: float

    def responses(self, w: Array) -> tuple[CArray, CArray, CArray | None]:
        """E_p, E_v, E_a at ``w`` (rad/s): Σ h(n)·e^{−jωTn} (:func:`scipy.signal.freqz` of the taps)."""
        from scipy import signal

        wT = np.asarray(w, dtype=float) * self.period
        taps = self._stack
        out = np.empty((taps.shape[0], wT.size), dtype=np.complex128)
        for i, h in enumerate(taps):
            out[i] = signal.freqz(h, 1.0, worN=wT)[1]
        return out[0], out[1], (out[2] if self.acceleration is not None else None)

    @cached_property
    def _stack(self) -> Array:
        rows = [self.position, self.velocity] + ([self.acceleration] if self.acceleration is not None else [])
        return np.array(rows)


def estimator_taps(cfg: sweep.Config) -> EstimatorTaps:
    """The configuration's batch estimator identified by its step response (module doc)."""
    pset = cfg.pset()
    m = PlantModel(pset.sim)
    T = 1.0 / pset.loop.rate
    spec = EncoderSpec(counts_per_rev=m.counts_per_rev, timebase_hz=m.timebase, period=T)
    est = best.make(pset.estimator.name, spec, 1, pset.estimator.settings)
    step = 1.0e6  # counts: a float count, so the filter's linear recursion sees no rounding
    zero, up = np.zeros(1), np.full(1, step)
    n = 0
    for _ in range(WARMUP):
        n += 1
        est.update(zero, n * T)
    out = np.zeros((3, TAPS))
    for i in range(TAPS):
        n += 1
        est.update(up, n * T)
        out[0, i] = est.position[0]
        out[1, i] = est.velocity[0]
        out[2, i] = est.acceleration[0]
    scale = step * spec.step  # rad of the step
    s = out / scale
    h = np.diff(s, axis=1, prepend=0.0)  # impulse = the step response's first difference
    acc = h[2] if est.gives_acceleration else None
    return EstimatorTaps(h[0], h[1], acc, T)


def _crossings(G: Callable[[Array], CArray], lo: float, hi: float) -> list[float]:
    """Real negative values G takes on [lo, hi] rad/s: where Im G changes sign on a dense grid
    (log-spaced, and linear near the Nyquist frequency), refined by bisection."""
    w = np.unique(np.concatenate([np.geomspace(lo, hi, N_FREQ), np.linspace(0.05 * hi, hi, N_FREQ)]))
    g = G(w)
    out = []
    im = g.imag
    idx = np.flatnonzero((np.sign(im[1:]) != np.sign(im[:-1])) & ((g.real[1:] < 0) | (g.real[:-1] < 0)))
    if idx.size:  # refine only the crossings that may be the most negative (linear estimate first)
        f = im[idx] / (im[idx] - im[idx + 1])
        re = g.real[idx] + f * (g.real[idx + 1] - g.real[idx])
        best = float(re.min())
        idx = idx[re <= 0.5 * best] if best < 0 else idx[:0]
    for i in idx:
        a, b = float(w[i]), float(w[i + 1])
        sa = np.sign(im[i])
        for _ in range(30):
            c = 0.5 * (a + b)
            if np.sign(G(np.array([c]))[0].imag) == sa:
                a = c
            else:
                b = c
        v = G(np.array([0.5 * (a + b)]))[0]
        if v.real < 0:
            out.append(float(v.real))
    end = g[-1]  # the Nyquist frequency: G is real there
    if end.real < 0 and abs(end.imag) <= 1e-6 * abs(end):
        out.append(float(end.real))
    return out


def boundary(plant: Plant, taps: EstimatorTaps, axis: str, base: Mapping[str, float] | None = None) -> float:
    """The largest stable value of ``axis`` (k, b or I) from 0, the others at ``base`` (default 0):
    min of −1/G over G's real negative values (module doc); inf when there is none."""
    base = dict(base or {})
    T = plant.period
    hi = math.pi / T

    def G(w: Array) -> CArray:
        P = plant.response(w)
        Ep, Ev, Ea = taps.responses(w)
        parts = {"k": Ep, "b": Ev, "I": Ea}
        if parts[axis] is None:
            raise ParameterError([("estimator.name", "gives no acceleration: no inertia can be rendered")])
        C0 = np.zeros_like(P)
        for name, v in base.items():
            if v and name != axis:
                part = parts[name]
                if part is None:
                    raise ParameterError([("estimator.name", "gives no acceleration: I must be 0")])
                C0 = C0 + v * part
        Cx = parts[axis]
        assert Cx is not None  # checked above (mypy)
        return np.asarray(P * Cx / (1.0 + P * C0), dtype=np.complex128)

    vals = _crossings(G, 1e-3 * hi, hi)
    return min((-1.0 / v for v in vals), default=math.inf)


@dataclass(frozen=True)
class ModelLimits:
    """The linear model's b_max, I_max and k_max (inf: no boundary; NaN: not renderable)."""

    b_max: float
    I_max: float
    k_max: float


def model_limits(cfg: sweep.Config) -> ModelLimits:
    """b_max, I_max, k_max of the linear loop for an open-loop impedance configuration."""
    if cfg.mode != "impedance":
        raise ParameterError([("controller.mode", f"{cfg.mode!r}: the linear model covers impedance only")])
    if cfg.passivity:
        raise ParameterError([("passivity.enabled", "the linear model covers the loop without the PC")])
    p = plant_of(cfg)
    taps = estimator_taps(cfg)
    return ModelLimits(
        b_max=boundary(p, taps, "b"),
        I_max=boundary(p, taps, "I") if taps.acceleration is not None else math.nan,
        k_max=boundary(p, taps, "k"),
    )


def passivity_k(b: Array | float, b_phys: float, period: float) -> Array:
    """Colgate–Schenkel: the largest passive K (N·m/rad) for rendered damping ``b``:
    K < 2·(b_phys − |b|)/T, clipped at 0 where |b| ≥ b_phys."""
    k: Array = np.maximum(2.0 * (b_phys - np.abs(np.asarray(b, dtype=float))) / period, 0.0)
    return k


def physical_damping(cfg: sweep.Config) -> float:
    """b_phys (N·m·s/rad): the device's viscous friction, plus the grasp damping when the hand holds."""
    pset = cfg.pset()
    m = PlantModel(pset.sim)
    case = cfg.operator()
    return float(sum(m.visc)) + (0.0 if case.release else case.grasp_damping)


#: the decay judgement's run length (s): its last two seconds are compared
DECAY_SECONDS = 4.0
#: below this RMS over the last second (rad/s) a cell is at rest whatever its ratio (the DAC's
#: quantisation keeps a stable frictionless knob dithering at ~1e-4 rad/s; a flick moves it ~1 rad/s)
REST_RMS = 1e-3


def growth(
    cfg: sweep.Config, cells: Mapping[str, Array], seconds: float = DECAY_SECONDS
) -> tuple[Array, Array]:
    """Per cell: the envelope's growth over the last second, RMS(ω) over [s−1, s) divided by RMS(ω)
    over [s−2, s−1) (< 1: decaying), and that last RMS (rad/s); a cell the safety layer tripped
    gets ∞ for both. Judges asymptotic stability, which the linear model predicts, independently of how
    slowly a cell near the boundary decays (the Z-width criterion's 2 s runs call a slow decay
    unstable)."""
    from hapticbox.target.batch.loop import BatchLoop

    k = np.asarray(cells["k"], dtype=float)
    n = k.size
    pset = cfg.pset()
    case = cfg.operator()
    T = 1.0 / pset.loop.rate
    ticks = round(seconds / T)
    per = round(1.0 / T)
    loop = BatchLoop(
        pset,
        n,
        inertia=np.asarray(cells["I"], dtype=float),
        damping=np.asarray(cells["b"], dtype=float),
        stiffness=k,
        hand_inertia=case.hand_inertia,
        grasp_damping=case.grasp_damping,
        grasp_stiffness=case.grasp_stiffness,
        script=case.script(),
    )
    sums = np.zeros((2, n))

    def observe(lp: BatchLoop) -> None:
        i = lp.ticks
        w = lp.plant.omega_knob
        if ticks - 2 * per < i <= ticks - per:
            sums[0] += w * w
        elif i > ticks - per:
            sums[1] += w * w

    loop.run(ticks, observe)
    rms = np.sqrt(sums / per)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(rms[0] > 0, rms[1] / rms[0], 0.0)
    return np.where(loop.tripped, math.inf, ratio), np.where(loop.tripped, math.inf, rms[1])


def measured_limit(cfg: sweep.Config, axis: str, values: Array, seconds: float = DECAY_SECONDS) -> float:
    """The simulator's limit on ``axis`` over ``values`` (ascending; the other two 0): the last value
    before the first whose motion grows (:func:`growth` ≥ 1 and not at rest, or a safety trip)."""
    from hapticbox.host.zwidth.limits import limit_of

    v = np.asarray(values, dtype=float)
    z = np.zeros(v.size)
    cells = {"k": z.copy(), "b": z.copy(), "I": z.copy()}
    cells[axis] = v
    g, late = growth(cfg, cells, seconds)
    stable = (g < 1.0) | (late < REST_RMS)
    return limit_of(v, stable)


@dataclass(frozen=True)
class Overlay:
    """Lines to draw on a Z-width map, in its axes' units: (label, xs, ys) for a 2-D map; for a 1-D
    map ys is empty and xs holds one value (a vertical line). ``notes`` says what was left out."""

    lines: tuple[tuple[str, tuple[float, ...], tuple[float, ...]], ...]
    notes: tuple[str, ...]


def overlay(cfg: sweep.Config, g: Grid, progress: Callable[[str], None] | None = None) -> Overlay:
    """The Colgate–Schenkel boundary and (open-loop impedance, rigid plant, no PC) the linear loop's
    stability boundary on the map of ``g`` (``hbox zwidth --theory``)."""
    pset = cfg.pset()
    T = 1.0 / pset.loop.rate
    bp = physical_damping(cfg)
    sw = [a.name for a in g.swept]
    fixed = {n: g.value(n)[0] for n in ("k", "b", "I") if n not in sw}
    lines: list[tuple[str, tuple[float, ...], tuple[float, ...]]] = []
    notes: list[str] = []
    cs = f"passive (Colgate–Schenkel, b_phys = {bp:.3g})"

    def xy(pts: dict[str, Array]) -> tuple[tuple[float, ...], tuple[float, ...]]:
        return tuple(float(v) for v in pts[sw[0]]), tuple(float(v) for v in pts[sw[1]])

    # --- Colgate–Schenkel: k·T/2 + |b| < b_phys (inertia plays no part)
    if len(sw) == 2 and set(sw) == {"k", "b"}:
        b = np.linspace(0.0, bp, 50)
        lines.append((cs, *xy({"b": b, "k": passivity_k(b, bp, T)})))
    elif len(sw) >= 1:
        lim = {
            "k": float(passivity_k(fixed.get("b", 0.0), bp, T)),
            "b": bp - fixed.get("k", 0.0) * T / 2.0,
        }
        for i, name in enumerate(sw):
            if name in lim and lim[name] >= 0.0:
                if len(sw) == 1:
                    lines.append((cs, (lim[name],), ()))
                else:
                    other = g.swept[1 - i].values
                    span = (float(min(other)), float(max(other)))
                    pts = {name: np.full(2, lim[name]), sw[1 - i]: np.array(span)}
                    lines.append((cs, *xy(pts)))
    # --- the linear loop
    try:
        plant = plant_of(cfg)
        if cfg.mode != "impedance" or cfg.passivity:
            raise ParameterError([("controller.mode", "the linear model covers open-loop impedance only")])
        taps = estimator_taps(cfg)
        lin = "linear sampled loop: stable below"
        if len(sw) == 1:
            lines.append((lin, (boundary(plant, taps, sw[0], fixed),), ()))
        elif len(sw) == 2:
            x, y = g.swept[0], g.swept[1]
            y_top = boundary(plant, taps, y.name, fixed)
            hi = min(float(max(y.values)), 0.999 * y_top)
            ys = np.linspace(float(min(y.values)), hi, 13) if hi > float(min(y.values)) else np.zeros(0)
            xs = []
            for i, yv in enumerate(ys):
                if progress is not None and i % 4 == 0:
                    progress(f"  theory: {x.name} boundary at {y.name} = {yv:.4g}")
                xs.append(boundary(plant, taps, x.name, {**fixed, y.name: float(yv)}))
            xa = np.minimum(np.array(xs), float(max(x.values)) * 1.05)
            lines.append((lin, tuple(float(v) for v in xa), tuple(float(v) for v in ys)))
    except ParameterError as e:
        notes.append("no linear-loop boundary: " + "; ".join(f"{f}: {m}" for f, m in e.errors))
    return Overlay(tuple(lines), tuple(notes))


#: the friction-free plant of the agreement check (``--set`` overrides)
FRICTION_FREE: Mapping[str, float | int] = {
    "sim.plant.motor_friction": 0.0,
    "sim.plant.chain_friction": 0.0,
    "sim.plant.encoder_counts": 100000000,
}


def agreement(
    estimator: str, case: str, overrides: Mapping[str, float | int] = FRICTION_FREE, span: float = 0.2
) -> list[tuple[str, float, float, float]]:
    """Per direction (b, I, k): the model's limit, the decay-judged simulator limit and the 2 s
    Z-width criterion's, each on model × [1 − span, 1 + span] in steps of 1 %."""
    cfg = sweep.Config(mode="impedance", estimator=estimator, case=case, overrides=dict(overrides))
    m = model_limits(cfg)
    out = []
    for axis, lim in (("b", m.b_max), ("I", m.I_max), ("k", m.k_max)):
        if not math.isfinite(lim):
            out.append((axis, lim, math.nan, math.nan))
            continue
        values = lim * np.round(np.arange(1.0 - span, 1.0 + span + 1e-9, 0.01), 4)
        decay = measured_limit(cfg, axis, values)
        from hapticbox.host.zwidth.limits import limit_of

        z = np.zeros(values.size)
        cells = {"k": z.copy(), "b": z.copy(), "I": z.copy()}
        cells[axis] = values
        crit = limit_of(values, sweep.run(cfg, cells, workers=1).stable)
        out.append((axis, lim, decay, crit))
    return out


def _ratio(v: float, lim: float) -> str:
    """v/lim for the table; a limit off the ±20 % grid said as such."""
    return "< 0.80" if v == 0.0 else ("> 1.20" if math.isinf(v) else f"{v / lim:.2f}")


def rate_table(rates: list[float], case: str = "firm") -> list[str]:
    """The thesis configuration's model and simulator (decay) limits at each loop rate (Hz),
    friction-free plant, the estimator re-derived for the period (:func:`sweep.at_rate`)."""
    lines = [
        "| rate | b: model / sim | I: model / sim | k: model / sim | k_max / k_max(first rate): model, sim |",
        "|---|---|---|---|---|",
    ]
    first: tuple[float, float] | None = None
    for rate in rates:
        cfg = sweep.Config(
            mode="impedance", estimator="kf_ca_thesis", case=case, overrides=dict(FRICTION_FREE), rate=rate
        )
        m = model_limits(cfg)
        grid = np.round(np.arange(0.8, 1.2 + 1e-9, 0.02), 4)
        got = {
            ax: measured_limit(cfg, ax, lim * grid)
            for ax, lim in (("b", m.b_max), ("I", m.I_max), ("k", m.k_max))
        }
        if first is None:
            first = (m.k_max, got["k"])
        lines.append(
            f"| {rate:g} Hz | {m.b_max:.4g} / {got['b']:.4g} | {m.I_max:.4g} / {got['I']:.4g} | "
            f"{m.k_max:.4g} / {got['k']:.4g} | {m.k_max / first[0]:.2f}, {got['k'] / first[1]:.2f} |"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    """``python -m hapticbox.host.zwidth.theory [CASE ...]``: the agreement table (BENCHMARKS.md);
    ``--rates HZ ...``: the thesis configuration's limits against the loop rate (firm)."""
    import sys

    args = argv if argv is not None else sys.argv[1:]
    if args[:1] == ["--rates"]:
        print("\n".join(rate_table([float(a) for a in args[1:]] or [1000.0, 2000.0, 5000.0, 10000.0])))
        return 0
    cases = args or ["firm", "light", "released"]
    print(
        "| estimator | case | axis | model | simulator (decay) | ratio | simulator (2 s criterion) | ratio |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for est in ("kf_ca_thesis", "kf_ca", "lpp"):
        for case in cases:
            for axis, lim, decay, crit in agreement(est, case):
                if not math.isfinite(lim):
                    print(f"| {est} | {case} | {axis} | {lim} | | | | |")
                    continue

                d, c = _ratio(decay, lim), _ratio(crit, lim)
                print(f"| {est} | {case} | {axis} | {lim:.4g} | {decay:.4g} | {d} | {crit:.4g} | {c} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
