"""Estimate the knob's plant from a free play and (optionally) a held play. Offline: numpy/scipy.

**Model** (rigid body at the knob, below the first compliant mode)::

    J_b·θ̈ = K_τ·ī − b·θ̇ − f₊·[θ̇ > 0] + f₋·[θ̇ < 0] + τ_t         (1)
    τ_i·dī/dt = u − ī                                               (2)

u [V] the reference (zero-order hold over a tick), ī [V] the reference after the current loop's
first-order lag τ_i [s], K_τ [N·m/V] torque per volt (negative on the Haptic Box), b [N·m·s/rad]
viscous, f₊, f₋ [N·m] Coulomb friction moving towards +θ and −θ, τ_t [N·m] the transducer's
torque (what the knob puts into the shaft), J_b [kg·m²] the inertia behind the transducer and
J = J_b + J_k the whole, J_k the knob in front of it. On a free knob τ_t = −J_k·θ̈.

**What a free play can tell.** Scaling J, K_τ, b, f by one factor λ leaves (1) unchanged on a
free knob, so the encoder alone gives the ratios K_τ/J, b/J, f/J (and τ_i), and a transducer
on a free knob only weighs the knob in front of it (J_k). The absolute scale needs a torque the
fit can see that is not the motor's: the **held play** (an operator holds the knob, the
transducer measures them). Without a transducer or a held play, absolute values are given
only if a torque per volt is assumed (the declared one; marked as assumed).

**Stages** (each least squares; standard errors from the residual covariance,
cov = σ̂²·(XᵀX)⁻¹, σ̂² = RSS/(n − p), on samples decimated to the filter's bandwidth so the
residuals are near uncorrelated; derived quantities by the delta method; a 95 % interval is
±1.96 σ):

1. free play, equation (1)/J (on a free knob J_b·θ̈ − τ_t = J·θ̈): regression of θ̈ on
   (ī, −θ̇, −[θ̇>0], [θ̇<0]) → K_τ/J, b/J, f₊/J, f₋/J. θ̇, θ̈ come from the encoder angle
   through a zero-phase Butterworth low-pass (``cutoff``, forward-backward) and five-point
   differences; the same filter is applied to every regressor, so the linear parts of (1) hold
   exactly after filtering; ī and the direction indicators are averaged over each tick's
   window (:func:`lagged`, :func:`direction_fractions`). τ_i by minimising the residual over
   τ_i (variable projection). Samples within the filter's reach of a standstill (the count
   unchanged for ≥ 5 ticks: static friction unknown) are left out. Then **friction from the
   coast-downs alone** (b/J, f₊/J, f₋/J: the knob slows to a stop without a reversal, so its
   direction is certain; during the multisine the knob also turns back *within* a count,
   which no encoder sees and which biases friction), and K_τ/J again with that friction.
2. J_k from the free play's transducer, τ_t = −J_k·θ̈; J from the held play,
   τ_t + J_k·θ̈ = J·(θ̈ − (K_τ/J)·ī + (b/J)·θ̇ + ...) + c·θ⃛ (noise in τ_t only; c takes up the
   transducer's timing against the encoder for the inertia in front of it).
3. frequency response over the steady periods of the free play (DFT at the excited lines,
   averaged over periods, spread across periods → weights): encoder Δθ/u and τ_t/u are
   fitted with the exact zero-order-hold discretisation of a two-mass model (rotor J_r with
   the encoder and the motor, the rest J − J_r, a chain spring k and damper c) and with the
   rigid one: τ_i from the phase at the high-band lines; the mode (f_n = √(k/m)/2π,
   m = J_r(J − J_r)/J, ζ = c/(2√(k·m))) is reported only when it explains the response far
   better than the rigid model (half the χ²), lies inside the excited band and splits the
   inertia (the rotor share J_r/J not at a bound of its fit: 0.02, 0.995).
4. breakaway, per direction: the first encoder edges of each slow ramp, fitted with the motion
   that starts at t_b (constant-jerk from the ramp, plus the stiction step): τ_break = K_τ·ī(t_b).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from hapticbox.common.errors import IdentificationError
from hapticbox.host.identify.record import Record
from numpy.typing import NDArray
from scipy import linalg, optimize, signal

FloatArray = NDArray[np.float64]
Z95 = 1.96
DEFAULT_CUTOFF = 60.0  # Hz, the rigid fit's low-pass (above the low band's 40 Hz)
STUCK_TICKS = 5
LAG_MAX = 3e-3  # s
MIN_SECONDS = 2.0


@dataclass(frozen=True, slots=True)
class Estimate:
    """A value with its standard error (same unit); ``ci95`` the half-width of the 95 % interval."""

    value: float
    se: float
    unit: str = ""

    @property
    def ci95(self) -> float:
        return Z95 * self.se


@dataclass(frozen=True, slots=True)
class Mode:
    """The first compliant mode (chain): frequency, damping ratio, and what gives them."""

    frequency: Estimate  # Hz
    damping: Estimate  # 1 (ζ)
    rotor_fraction: Estimate  # J_r / J
    stiffness: Estimate | None  # N·m/rad (absolute only with J)
    damping_coefficient: Estimate | None  # N·m·s/rad


@dataclass(frozen=True, slots=True)
class Identified:
    """The identified plant. Absolute quantities are None where the data cannot give them."""

    ratios: dict[str, Estimate]  # K_τ/J [N·m/V per kg·m²], b/J [1/s], f₊/J, f₋/J [rad/s²]
    lag: Estimate  # s, from the frequency response
    lag_time_domain: Estimate  # s, stage 1
    inertia: Estimate | None  # J, kg·m²
    knob_inertia: Estimate | None  # J_k, kg·m²
    torque_per_volt: Estimate | None  # N·m/V
    viscous: Estimate | None  # N·m·s/rad
    coulomb_pos: Estimate | None  # N·m
    coulomb_neg: Estimate | None  # N·m
    breakaway_pos: Estimate | None  # N·m (or, without J, per J: rad/s²)
    breakaway_neg: Estimate | None
    mode: Mode | None
    absolute: str  # "held" (measured), "assumed" (declared K_τ) or "none"
    residuals: dict[str, float] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    frf: dict[str, FloatArray] = field(default_factory=dict)

    @property
    def coulomb(self) -> Estimate | None:
        """The mean of the two directions, N·m."""
        if self.coulomb_pos is None or self.coulomb_neg is None:
            return None
        v = 0.5 * (self.coulomb_pos.value + self.coulomb_neg.value)
        se = 0.5 * math.hypot(self.coulomb_pos.se, self.coulomb_neg.se)
        return Estimate(v, se, "N·m")


# --------------------------------------------------------------------------- signal prep
def _d1(x: FloatArray, h: float) -> FloatArray:
    """First derivative, five-point central difference (ends by np.gradient)."""
    out = np.gradient(x, h)
    out[2:-2] = (x[:-4] - 8.0 * x[1:-3] + 8.0 * x[3:-1] - x[4:]) / (12.0 * h)
    return out


def _d2(x: FloatArray, h: float) -> FloatArray:
    """Second derivative, five-point central difference."""
    out = np.gradient(np.gradient(x, h), h)
    out[2:-2] = (-x[:-4] + 16.0 * x[1:-3] - 30.0 * x[2:-2] + 16.0 * x[3:-1] - x[4:]) / (12.0 * h * h)
    return out


def lagged(u: FloatArray, tau: float, h: float) -> FloatArray:
    """ī at the sample instants t_k for a zero-order-hold u (u_k over [t_k, t_{k+1})) through
    1/(τs + 1), from ī = 0, **averaged over [t_k − h/2, t_k + h/2]**.

    The filtered encoder acceleration at t_k is a smooth function's value there, while ī(t) has
    a kink (τ > 0) or a jump (τ = 0) at every t_k: its centred average is what matches (the
    average is a sinc low-pass, 1 − (πfh)²/6, 0.1 % at 28 Hz and 1 kHz; the plain sample would
    be off by up to half a tick). Exact for the ZOH input::

        i_{k+1} = u_k + (i_k − u_k)·e^{−h/τ}
        ī_k = ½[u_k + (i_k − u_k)·g₊] + ½[u_{k−1} + (i_{k−1} − u_{k−1})·g₋]
        g₊ = (2τ/h)(1 − e^{−h/2τ}),  g₋ = (2τ/h)(e^{−h/2τ} − e^{−h/τ})
    """
    n = u.size
    if tau <= 1e-9:
        prev = np.concatenate([[0.0], u[:-1]])
        out0: FloatArray = 0.5 * (u + prev)
        return out0
    a = math.exp(-h / tau)
    half = math.exp(-0.5 * h / tau)
    gp = 2.0 * tau / h * (1.0 - half)
    gm = 2.0 * tau / h * (half - a)
    i = np.empty(n + 1)
    i[0] = 0.0
    i[1:] = signal.lfilter([0.0, 1.0 - a], [1.0, -a], np.concatenate([u, [0.0]]))[1:]
    right = u + (i[:n] - u) * gp
    u_prev = np.concatenate([[0.0], u[:-1]])
    i_prev = np.concatenate([[0.0], i[: n - 1]])
    left = u_prev + (i_prev - u_prev) * gm
    out: FloatArray = 0.5 * (right + left)
    return out


def direction_fractions(
    rec: Record, push: FloatArray | None = None, f_over_j: tuple[float, float] = (0.0, 0.0)
) -> tuple[FloatArray, FloatArray]:
    """Fractions of each tick window [t_k − h/2, t_k + h/2] the knob moved towards +θ and −θ.

    The direction comes from the encoder alone: between two count changes of the same sign it
    is that sign; at a reversal (a change of the other sign) the knob crossed the same
    boundary twice, going and coming back. Coulomb friction helps the approach and hinders
    the way back: with the applied acceleration ``push`` = (K_τ/J)·ī (rad/s², per sample) and
    f/J per direction, the approach decelerates at a₁ = |push| + f_in/J and the return
    accelerates at a₂ = |push| − f_out/J, so the turn is at t₁ + (t₂ − t₁)·√a₂/(√a₁ + √a₂)
    (each leg covers the same distance, t ∝ 1/√a); without ``push`` at the mean of the two
    edge times. Time-stamped edges give those within nanoseconds; without them the sample
    times do, within half a tick. Averaged over the window like :func:`lagged`.
    """
    h = rec.period
    ks = np.flatnonzero(np.diff(rec.count) != 0) + 1
    n = rec.t.size
    if ks.size < 2:
        return np.zeros(n), np.zeros(n)
    d = np.sign(rec.count[ks] - rec.count[ks - 1]).astype(np.float64)
    et = rec.edge_time[ks]
    ok = np.isfinite(et) & (et > rec.t[ks] - h) & (et <= rec.t[ks])
    te = np.where(ok, et, rec.t[ks] - 0.5 * h)
    # sign changes: at the first edge, and at each reversal's mid-time
    times = [float(te[0])]
    signs = [float(d[0])]
    rev = np.flatnonzero(d[1:] != d[:-1]) + 1
    for j in rev:
        t1, t2 = float(te[j - 1]), float(te[j])
        w = 0.5
        if push is not None:
            a = abs(float(np.interp(0.5 * (t1 + t2), rec.t, push)))
            f_in = f_over_j[0] if d[j - 1] > 0 else f_over_j[1]
            f_out = f_over_j[0] if d[j] > 0 else f_over_j[1]
            a1 = a + max(f_in, 0.0)
            a2 = max(a - max(f_out, 0.0), 0.0)
            w = math.sqrt(a2) / (math.sqrt(a1) + math.sqrt(a2)) if a1 > 0.0 else 0.5
        times.append(t1 + w * (t2 - t1))
        signs.append(float(d[j]))
    tt = np.asarray(times)
    sg = np.asarray(signs)
    grid = np.concatenate([rec.t - 0.5 * h, [rec.t[-1] + 0.5 * h]])

    def frac(sel: NDArray[np.bool_]) -> FloatArray:
        # ∫ of the indicator, piecewise linear between the change times
        knots = np.concatenate([[grid[0] - h], tt, [grid[-1] + h]])
        on = np.concatenate([[0.0], sel.astype(np.float64)])
        integral = np.concatenate([[0.0], np.cumsum(on * np.diff(knots))])
        vals = np.interp(grid, knots, integral)
        out: FloatArray = np.diff(vals) / h
        return out

    return frac(sg > 0), frac(sg < 0)


@dataclass
class _Prep:
    h: float
    filt: Callable[[FloatArray], FloatArray]
    theta: FloatArray
    omega: FloatArray  # filtered, rad/s
    alpha: FloatArray  # filtered, rad/s²
    s_pos: FloatArray  # filtered [θ̇ > 0]
    s_neg: FloatArray  # filtered [θ̇ < 0]
    tau_t: FloatArray | None  # filtered transducer torque
    mask: FloatArray  # bool as float: usable for the rigid fit
    u: FloatArray
    decim: int


def _check(rec: Record, what: str) -> None:
    n = rec.t.size
    if n < MIN_SECONDS / rec.period:
        raise IdentificationError(
            f"{what} record: {n} samples ({n * rec.period:.2f} s) is too short: "
            f"at least {MIN_SECONDS:g} s needed"
        )
    if not np.all(np.isfinite(rec.u)) or not np.all(np.isfinite(rec.t)):
        raise IdentificationError(f"{what} record: u and t must be finite")
    if np.ptp(rec.u) == 0.0:
        raise IdentificationError(
            f"{what} record: the reference u is constant ({rec.u[0]:g} V): no excitation"
        )
    if np.ptp(rec.count) < 10:
        raise IdentificationError(
            f"{what} record: the encoder moved {int(np.ptp(rec.count))} counts: the knob did not move"
        )


def _prep(
    rec: Record, cutoff: float, push: FloatArray | None = None, f_over_j: tuple[float, float] = (0.0, 0.0)
) -> _Prep:
    h = rec.period
    fs = 1.0 / h
    if not 0.0 < cutoff < 0.45 * fs:
        raise IdentificationError(f"cutoff: {cutoff!r} Hz must be in (0, {0.45 * fs:g}) Hz at this rate")
    sos = signal.butter(4, cutoff, fs=fs, output="sos")

    def filt(x: FloatArray) -> FloatArray:
        y: FloatArray = signal.sosfiltfilt(sos, x)
        return y

    theta = rec.theta
    # standstill: the count unchanged for STUCK_TICKS ticks or more
    change = np.flatnonzero(np.diff(rec.count) != 0)
    stuck = np.zeros(theta.size, dtype=bool)
    bounds = np.concatenate([[-1], change, [theta.size - 1]])
    for a, b in itertools.pairwise(bounds):
        if b - a >= STUCK_TICKS:
            stuck[a + 1 : b + 1] = True
    reach = math.ceil(1.2 * fs / cutoff)
    bad = np.convolve(stuck.astype(np.float64), np.ones(2 * reach + 1), mode="same") > 0.0
    bad[:reach] = True
    bad[-reach:] = True
    fp, fn = direction_fractions(rec, push, f_over_j)
    s_pos = filt(fp)
    s_neg = filt(fn)
    th_f = filt(theta)
    tau_t = filt(rec.transducer) if rec.transducer is not None else None
    return _Prep(
        h=h,
        filt=filt,
        theta=theta,
        omega=_d1(th_f, h),
        alpha=_d2(th_f, h),
        s_pos=s_pos,
        s_neg=s_neg,
        tau_t=tau_t,
        mask=(~bad).astype(np.float64),
        u=rec.u,
        decim=max(1, int(fs / (4.0 * cutoff))),
    )


def _ls(X: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Ordinary least squares: coefficients, their covariance σ̂²(XᵀX)⁻¹, residuals."""
    n, p = X.shape
    if n <= p + 2:
        raise IdentificationError(
            f"too few usable samples for the fit: {n} for {p} parameters (the knob stood still?)"
        )
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ coef
    s2 = float(r @ r) / (n - p)
    xtx = X.T @ X
    if np.linalg.cond(xtx) > 1e14:
        raise IdentificationError(
            "the regressors are collinear: the play did not excite the model (constant signal?)"
        )
    cov: FloatArray = s2 * np.linalg.inv(xtx)
    c: FloatArray = np.asarray(coef, dtype=np.float64)
    return c, cov, r


def _propagate(
    fun: Callable[[FloatArray], FloatArray], p: FloatArray, cov: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Values and standard errors of ``fun(p)`` by the delta method (numerical Jacobian)."""
    v = fun(p)
    jac = np.zeros((v.size, p.size))
    for i in range(p.size):
        dp = np.zeros_like(p)
        dp[i] = 1e-6 * max(abs(p[i]), 1e-12)
        jac[:, i] = (fun(p + dp) - fun(p - dp)) / (2.0 * dp[i])
    c = jac @ cov @ jac.T
    return v, np.sqrt(np.maximum(np.diag(c), 0.0))


# --------------------------------------------------------------------------- stage 1
def _stage1_design(pr: _Prep, lag: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    ub = pr.filt(lagged(pr.u, lag, pr.h))
    X = np.column_stack([ub, -pr.omega, -pr.s_pos, pr.s_neg])
    sel = np.flatnonzero(pr.mask > 0.0)[:: pr.decim]
    return X[sel], pr.alpha[sel], ub


def _stage1(pr: _Prep, jk: float) -> tuple[FloatArray, FloatArray, float, float, FloatArray]:
    """(K/J, b/J, f₊/J, f₋/J), their covariance, τ_i, its s.e., residuals.

    On the free knob (1) divided by J reads θ̈·(1 − J_k/J) = ... − (J_k/J)·θ̈ ... which is
    θ̈ = (K/J)ī − (b/J)θ̇ − ... (the knob's own inertia is inside J): jk is unused here
    and kept for the held form.
    """
    del jk

    def sse(lag: float) -> float:
        X, y, _ = _stage1_design(pr, lag)
        coef, *_ = np.linalg.lstsq(X, y, rcond=None)
        r = y - X @ coef
        return float(r @ r)

    grid = np.linspace(0.0, LAG_MAX, 13)
    vals = [sse(g) for g in grid]
    i = int(np.argmin(vals))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = optimize.minimize_scalar(sse, bounds=(lo, hi), method="bounded", options={"xatol": 1e-7})
    lag = float(res.x)
    X, y, _ = _stage1_design(pr, lag)
    coef, cov, r = _ls(X, y)
    # τ_i's s.e. from the profile's curvature: var ≈ 2σ̂² / SSE''
    s2 = float(r @ r) / (y.size - X.shape[1] - 1)
    d = max(2e-6, 0.02 * lag)
    lo_l = max(lag - d, 0.0)
    curv = (sse(lo_l + 2 * d) - 2.0 * sse(lo_l + d) + sse(lo_l)) / (d * d)
    lag_se = math.sqrt(2.0 * s2 / curv) if curv > 0.0 else math.inf
    return coef, cov, lag, lag_se, r


# --------------------------------------------------------------------------- stage 3: frequency response
@dataclass(frozen=True, slots=True)
class _Frf:
    f: FloatArray  # Hz
    enc: FloatArray  # complex: Δθ/u, rad per tick per V
    enc_w: FloatArray  # weight 1/σ_rel
    trans: FloatArray | None  # complex: τ_t/u, N·m/V
    trans_w: FloatArray | None


def _frf(rec: Record) -> _Frf:
    x = rec.excitation
    h = rec.period
    n_per = round(x.period / h)
    t0, t1 = x.steady()
    k0 = round(t0 / h)
    n_p = round((t1 - t0) / h) // n_per
    if n_p < 2:
        raise IdentificationError("free record: fewer than 2 steady periods of the multisine")
    bins = np.round(np.asarray(x.lines) * x.period).astype(int)
    dth = np.diff(rec.theta, prepend=rec.theta[0])
    u_blocks = rec.u[k0 : k0 + n_p * n_per].reshape(n_p, n_per)
    U = np.fft.rfft(u_blocks, axis=1)[:, bins]

    def response(y: FloatArray) -> tuple[FloatArray, FloatArray]:
        Y = np.fft.rfft(y[k0 : k0 + n_p * n_per].reshape(n_p, n_per), axis=1)[:, bins]
        Hp = Y / U
        H = Hp.mean(axis=0)
        spread = Hp.std(axis=0, ddof=1) / math.sqrt(n_p)
        rel = np.maximum(spread / np.maximum(np.abs(H), 1e-300), 0.01)
        return H, 1.0 / rel

    enc, enc_w = response(dth)
    trans = trans_w = None
    if rec.transducer is not None:
        trans, trans_w = response(rec.transducer)
    return _Frf(np.asarray(x.lines), enc, enc_w, trans, trans_w)


def _model_frf(
    f: FloatArray,
    h: float,
    a1: float,
    a2: float,
    lag: float,
    r: float | None,
    fn: float,
    zeta: float,
    jk: float | None,
) -> tuple[FloatArray, FloatArray | None]:
    """Δθ_rotor/u and τ_t/u of the ZOH-discretised model. The motion needs only the ratios
    (a1 = K_τ/J, a2 = b/J, inertias as fractions of J); τ_t = −J_k·θ̈_s needs J_k (kg·m²)."""
    lag = max(lag, 1e-7)
    if r is None:  # rigid: x = [θ, ω, ī]
        A = np.array([[0.0, 1.0, 0.0], [0.0, -a2, a1], [0.0, 0.0, -1.0 / lag]])
        B = np.array([0.0, 0.0, 1.0 / lag])
        C_enc = np.array([1.0, 0.0, 0.0])
        C_acc = A[1]  # θ̈ as a function of the state
    else:  # x = [θ_r, ω_r, θ_s, ω_s, ī], J_r = r, J_s = 1 − r
        js = 1.0 - r
        m = r * js
        k = m * (2.0 * math.pi * fn) ** 2
        c = 2.0 * zeta * math.sqrt(k * m)
        A = np.array(
            [
                [0.0, 1.0, 0.0, 0.0, 0.0],
                [-k / r, -c / r, k / r, c / r, a1 / r],
                [0.0, 0.0, 0.0, 1.0, 0.0],
                [k / js, c / js, -k / js, -(c + a2) / js, 0.0],
                [0.0, 0.0, 0.0, 0.0, -1.0 / lag],
            ]
        )
        B = np.array([0.0, 0.0, 0.0, 0.0, 1.0 / lag])
        C_enc = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
        C_acc = A[3]
    nst = A.shape[0]
    M = np.zeros((nst + 1, nst + 1))
    M[:nst, :nst] = A * h
    M[:nst, nst] = B * h
    E = linalg.expm(M)
    Ad, Bd = E[:nst, :nst], E[:nst, nst]
    z = np.exp(2j * math.pi * f * h)
    enc = np.empty(f.size, dtype=complex)
    acc = np.empty(f.size, dtype=complex)
    eye = np.eye(nst)
    for i, zi in enumerate(z):
        v = np.linalg.solve(zi * eye - Ad, Bd)
        enc[i] = (1.0 - 1.0 / zi) * (C_enc @ v)
        acc[i] = C_acc @ v
    trans = None if jk is None else -jk * acc
    return enc, trans


def _frf_residual(
    frf: _Frf,
    sel: NDArray[np.bool_],
    h: float,
    a1: float,
    a2: float,
    jk: float | None,
    q: FloatArray,
    rigid: bool,
) -> FloatArray:
    if rigid:
        enc, trans = _model_frf(frf.f[sel], h, a1, a2, q[0], None, 0.0, 0.0, jk)
    else:
        enc, trans = _model_frf(frf.f[sel], h, a1, a2, q[0], q[1], q[2], q[3], jk)
    parts = []
    le = np.log(enc / frf.enc[sel]) * frf.enc_w[sel]
    parts += [le.real, le.imag]
    if trans is not None and frf.trans is not None and frf.trans_w is not None:
        lt = np.log(trans / frf.trans[sel]) * frf.trans_w[sel]
        parts += [lt.real, lt.imag]
    return np.concatenate(parts)


def _stage3(
    frf: _Frf, h: float, a1: float, a2: float, jk: float | None, lag0: float, high_start: float
) -> tuple[Estimate, Mode | None, dict[str, float], FloatArray | None]:
    sel = frf.f >= high_start
    if int(sel.sum()) < 6:
        raise IdentificationError("free record: fewer than 6 high-band lines: the lag cannot be measured")

    def fun_rigid(q: FloatArray) -> FloatArray:
        return _frf_residual(frf, sel, h, a1, a2, jk, q, True)

    rig = optimize.least_squares(fun_rigid, [max(lag0, 1e-5)], bounds=([1e-7], [LAG_MAX]), x_scale=[1e-4])
    chi_rigid = float(2.0 * rig.cost)
    nyq = 0.5 / h
    f_lo, f_hi = float(frf.f[sel].min()), float(frf.f[sel].max())

    def fun_mode(q: FloatArray) -> FloatArray:
        return _frf_residual(frf, sel, h, a1, a2, jk, q, False)

    best: tuple[float, list[float]] | None = None
    for fn in np.geomspace(0.8 * f_lo, 0.98 * nyq, 28):
        for r in (0.5, 0.7, 0.85, 0.95):
            q = [float(rig.x[0]), r, float(fn), 0.05]
            c = float(np.sum(fun_mode(np.asarray(q)) ** 2))
            if best is None or c < best[0]:
                best = (c, q)
    if best is None:
        raise IdentificationError("free record: no starting point for the mode fit")
    lb = [1e-7, 0.02, 0.5 * f_lo, 1e-4]
    ub = [LAG_MAX, 0.995, 1.2 * nyq, 0.9]
    q0 = np.clip(best[1], np.asarray(lb) * 1.0001, np.asarray(ub) * 0.9999)
    mod = optimize.least_squares(fun_mode, q0, bounds=(lb, ub), x_scale=[1e-4, 0.1, 10.0, 0.01])
    chi_mode = float(2.0 * mod.cost)
    n_res = fun_mode(mod.x).size
    stats = {"frf_chi2_rigid": chi_rigid, "frf_chi2_mode": chi_mode, "frf_lines": float(sel.sum())}

    def cov_of(res: optimize.OptimizeResult, n_par: int) -> FloatArray:
        s2 = 2.0 * res.cost / max(n_res - n_par, 1)
        jtj = res.jac.T @ res.jac
        try:
            c: FloatArray = s2 * np.linalg.inv(jtj)
        except np.linalg.LinAlgError:
            c = np.full((n_par, n_par), np.inf)
        return c

    cm = cov_of(mod, 4)
    se = np.sqrt(np.abs(np.diag(cm)))
    fn_v, fn_se = float(mod.x[2]), float(se[2])
    r_v = float(mod.x[1])
    accepted = (
        chi_mode < 0.5 * chi_rigid
        and f_lo <= fn_v <= min(f_hi * 1.05, 0.95 * nyq)
        and math.isfinite(fn_se)
        and fn_se < 0.1 * fn_v
        and 1.01 * lb[1] < r_v < ub[1] / 1.001  # a rotor share at its bound is no two-mass split
    )
    if not accepted:
        cr = cov_of(rig, 1)
        return Estimate(float(rig.x[0]), float(math.sqrt(abs(cr[0, 0]))), "s"), None, stats, None
    mode = Mode(
        frequency=Estimate(fn_v, fn_se, "Hz"),
        damping=Estimate(float(mod.x[3]), float(se[3]), "1"),
        rotor_fraction=Estimate(float(mod.x[1]), float(se[1]), "1"),
        stiffness=None,
        damping_coefficient=None,
    )
    return Estimate(float(mod.x[0]), float(se[0]), "s"), mode, stats, cm


# --------------------------------------------------------------------------- stage 4: breakaway
def _edge_resid(
    q: FloatArray,
    te: FloatArray,
    ne: FloatArray,
    d: int,
    fj: float,
    jerk: float,
    a1: float,
    t: FloatArray,
    ub: FloatArray,
    delta: float,
) -> FloatArray:
    """Edges (in counts) of the motion that starts at t_b = q[0] from q[1] below the first
    boundary: θ = c + ½·a₀·s² + j·s³/6, s = t − t_b, a₀ = d·(K/J)·ī(t_b) − f/J (the stiction
    step), j the ramp's jerk."""
    tb, c = q
    acc0 = max(d * a1 * float(np.interp(tb, t, ub)) - fj, 0.0)
    s = np.maximum(te - tb, 0.0)
    out: FloatArray = (c + 0.5 * acc0 * s**2 + jerk * s**3 / 6.0 - (ne - 1.0) * delta) / delta
    return out


def _breakaway(
    rec: Record, pr: _Prep, a1: float, f_over_j: tuple[float, float], lag: float
) -> dict[int, float]:
    """Breakaway per direction, as K_τ·ī(t_b)/J (rad/s²); multiply by J for N·m."""
    out: dict[int, float] = {}
    delta = 2.0 * math.pi / rec.counts_per_rev
    ub = lagged(rec.u, lag, rec.period)
    for seg in rec.excitation.segments:
        if seg.kind != "ramp":
            continue
        k0 = round(seg.start / rec.period)
        k1 = min(round(seg.end / rec.period), rec.t.size - 1)
        c0 = rec.count[k0]
        moved = np.flatnonzero(rec.count[k0:k1] != c0)
        if moved.size == 0:
            continue
        # the edges until the guard released the ramp (the torque back at zero)
        edges_t: list[float] = []
        edges_n: list[int] = []
        for k in range(k0 + 1, k1):
            if rec.tau_cmd[k] == 0.0 and k > k0 + moved[0]:
                break
            if rec.count[k] != rec.count[k - 1]:
                et = rec.edge_time[k]
                edges_t.append(float(et) if math.isfinite(et) else float(rec.t[k]))
                edges_n.append(abs(int(rec.count[k] - c0)))
        if not edges_t:
            continue
        te = np.asarray(edges_t)
        ne = np.asarray(edges_n, dtype=np.float64)
        d = seg.direction
        fj = f_over_j[0] if d > 0 else f_over_j[1]
        # acceleration per J towards d after t_b: d·(K/J)·ī(t) − f/J; ī follows the ramp
        jerk = a1 * rec.excitation.ramp_rate / rec.torque_per_volt_declared  # rad/s³, > 0

        args = (te, ne, d, fj, jerk, a1, rec.t, ub, delta)
        tb0 = max(seg.start, te[0] - 0.02)
        try:
            res = optimize.least_squares(
                _edge_resid,
                [tb0, 0.5 * delta],
                bounds=([seg.start, 0.0], [te[0], delta]),
                x_scale=[1e-3, delta],
                args=args,
            )
            tb = float(res.x[0])
        except ValueError:
            tb = float(te[0])
        out[d] = abs(a1 * float(np.interp(tb, rec.t, ub)))
    return out


# --------------------------------------------------------------------------- the whole fit
def identify(
    free: Record,
    held: Record | None = None,
    *,
    cutoff: float = DEFAULT_CUTOFF,
    assume_torque_per_volt: float | None = None,
) -> Identified:
    """Fit the plant (see the module). ``held``: a held play (needs a transducer) for absolute
    units; ``assume_torque_per_volt`` gives absolute units from an assumed K_τ instead when
    the data cannot."""
    _check(free, "free")
    if free.excitation.held:
        raise IdentificationError("free record: it is a held play (excitation.held is true)")
    notes: list[str] = []
    pr = _prep(free, cutoff)
    coef, cov, lag_td, lag_td_se, r1 = _stage1(pr, 0.0)
    for _ in range(2):  # again with the turns placed by the friction just found
        push = float(coef[0]) * lagged(free.u, lag_td, free.period)
        pr = _prep(free, cutoff, push, (float(coef[2]), float(coef[3])))
        coef, cov, lag_td, lag_td_se, r1 = _stage1(pr, 0.0)
    # friction from the coast-downs alone (no reversal: the direction is certain), then K_τ/J
    # again with that friction: reversals a count cannot resolve bias friction seen elsewhere
    coast = np.zeros(free.t.size, dtype=bool)
    for seg in free.excitation.segments:
        if seg.kind == "kick":
            coast |= (free.t >= seg.start) & (free.t < seg.end)
    sel_c = np.flatnonzero((pr.mask > 0.0) & coast)[:: pr.decim]
    y1 = _stage1_design(pr, lag_td)[1]
    if sel_c.size > 20:
        ub = pr.filt(lagged(pr.u, lag_td, pr.h))
        Xc = np.column_stack([-pr.omega, -pr.s_pos, pr.s_neg])[sel_c]
        c_f, cov_f, _ = _ls(Xc, pr.alpha[sel_c] - coef[0] * ub[sel_c])
        sel_a = np.flatnonzero(pr.mask > 0.0)[:: pr.decim]
        ya = pr.alpha[sel_a] + c_f[0] * pr.omega[sel_a] + c_f[1] * pr.s_pos[sel_a] - c_f[2] * pr.s_neg[sel_a]
        c_a, cov_a, r1 = _ls(ub[sel_a, None], ya)
        y1 = ya
        coef = np.concatenate([c_a, c_f])
        cov = np.zeros((4, 4))
        cov[0, 0] = cov_a[0, 0]
        cov[1:, 1:] = cov_f
    else:
        notes.append(
            "no coast-down in the free play: friction from the multisine (biased by unseen reversals)"
        )
    a1, a2, a3, a4 = (float(c) for c in coef)
    if not (a3 > 0.0 or a4 > 0.0):
        notes.append("Coulomb friction came out ≤ 0 in both directions: the fit is doubtful")
    resid = {
        "stage1_rms": float(np.sqrt(np.mean(r1**2))),
        "stage1_r2": float(1.0 - np.sum(r1**2) / np.sum((y1 - y1.mean()) ** 2)),
        "stage1_samples": float(y1.size),
    }
    ratios = {
        "K/J": Estimate(a1, math.sqrt(cov[0, 0]), "N·m/V/(kg·m²)"),
        "b/J": Estimate(a2, math.sqrt(cov[1, 1]), "1/s"),
        "f+/J": Estimate(a3, math.sqrt(cov[2, 2]), "rad/s²"),
        "f-/J": Estimate(a4, math.sqrt(cov[3, 3]), "rad/s²"),
    }
    # stage 2: the knob in front of the transducer, then the scale from the held play
    jk: Estimate | None = None
    if pr.tau_t is not None:
        sel = np.flatnonzero(pr.mask > 0.0)[:: pr.decim]
        c_k, cov_k, _ = _ls(-pr.alpha[sel, None], pr.tau_t[sel])
        jk = Estimate(float(c_k[0]), float(math.sqrt(cov_k[0, 0])), "kg·m²")
    J: Estimate | None = None
    cov_p = np.zeros((6, 6))
    cov_p[:4, :4] = cov
    absolute = "none"
    if held is not None:
        _check(held, "held")
        if held.transducer is None or pr.tau_t is None or jk is None:
            raise IdentificationError(
                "held record: a held play gives the scale only through a transducer, and there is none"
            )
        ph = _prep(held, cutoff, a1 * lagged(held.u, lag_td, held.period), (a3, a4))
        if ph.tau_t is None:
            raise IdentificationError("held record: no transducer")
        ub = ph.filt(lagged(ph.u, lag_td, ph.h))
        sel = np.flatnonzero(ph.mask > 0.0)[:: ph.decim]
        Xr = np.column_stack([ub, -ph.omega, -ph.s_pos, ph.s_neg])[sel]
        x = ph.alpha[sel] - Xr @ coef
        y = ph.tau_t[sel] + jk.value * ph.alpha[sel]
        # θ⃛ takes up the transducer's timing against the encoder for the part it reads of the
        # inertia in front of it (J_f·δ·θ⃛; the simulator's reading is half a sub-step old)
        jerk = _d1(ph.alpha, ph.h)[sel]
        cj, cov_jj, rj = _ls(np.column_stack([x, jerk]), y)
        cov_j = cov_jj[:1, :1]
        jv = float(cj[0])
        if jv <= 0.0:
            raise IdentificationError(
                f"held record: the inertia came out {jv:g} kg·m² ≤ 0: the held play did not load the knob"
            )
        sxx = float(x @ x)
        dJ = np.array([-jv * float(x @ (-Xr[:, i])) / sxx for i in range(4)])
        cov_p[4, 4] = float(cov_j[0, 0]) + float(dJ @ cov @ dJ)
        cov_p[4, :4] = cov_p[:4, 4] = dJ @ cov
        J = Estimate(jv, math.sqrt(cov_p[4, 4]), "kg·m²")
        resid["held_rms"] = float(np.sqrt(np.mean(rj**2)))
        resid["held_r2"] = float(1.0 - np.sum(rj**2) / np.sum((y - y.mean()) ** 2))
        absolute = "held"
    elif assume_torque_per_volt is not None:
        jv = assume_torque_per_volt / a1
        J = Estimate(jv, abs(jv) * math.sqrt(cov[0, 0]) / abs(a1), "kg·m²")
        cov_p[4, 4] = J.se**2
        absolute = "assumed"
        notes.append(f"absolute values assume K_τ = {assume_torque_per_volt:g} N·m/V (not measured)")
    else:
        notes.append(
            "no held play with a transducer: only K_τ/J, b/J and f/J are identifiable from a free knob "
            "(scaling J, K_τ, b and f together leaves its motion unchanged)"
        )
    if pr.tau_t is None:
        notes.append("no transducer: the knob's inertia in front of it (J_k) is not identifiable")
    # stage 3: the frequency response: lag and the first compliant mode
    frf = _frf(free)
    jk_j = jk.value if jk is not None else None
    ex = free.excitation
    if len(ex.lines) <= ex.n_low:
        raise IdentificationError("free record: the excitation has no high band: the lag cannot be measured")
    hs = float(ex.lines[ex.n_low])
    lag, mode, stats, cov_m = _stage3(frf, free.period, a1, a2, jk_j, lag_td, hs)
    resid.update(stats)
    if mode is None:
        notes.append(
            f"no compliant mode between {hs:g} and {0.45 / free.period:g} Hz: the response is rigid there "
            "(a mode above the loop's Nyquist frequency cannot be seen at this rate)"
        )
    # absolute quantities and the breakaway
    brk = _breakaway(free, pr, a1, (a3, a4), lag.value)
    p = np.array([a1, a2, a3, a4, J.value if J else 1.0, 0.0])

    def absolute_of(q: FloatArray) -> FloatArray:
        return np.array([q[0] * q[4], q[1] * q[4], q[2] * q[4], q[3] * q[4]])

    kv = bv = fp = fn_ = bp = bn = None
    if J is not None:
        vals, ses = _propagate(absolute_of, p, cov_p)
        kv = Estimate(float(vals[0]), float(ses[0]), "N·m/V")
        bv = Estimate(float(vals[1]), float(ses[1]), "N·m·s/rad")
        fp = Estimate(float(vals[2]), float(ses[2]), "N·m")
        fn_ = Estimate(float(vals[3]), float(ses[3]), "N·m")
        if +1 in brk:
            bp = Estimate(brk[+1] * J.value, math.nan, "N·m")
        if -1 in brk:
            bn = Estimate(brk[-1] * J.value, math.nan, "N·m")
        if mode is not None and cov_m is not None:
            r = mode.rotor_fraction.value
            m_eff = r * (1.0 - r) * J.value
            w = 2.0 * math.pi * mode.frequency.value
            k = m_eff * w * w
            c = 2.0 * mode.damping.value * math.sqrt(k * m_eff)
            rel_k = math.hypot(2.0 * mode.frequency.se / mode.frequency.value, J.se / J.value)
            mode = Mode(
                mode.frequency,
                mode.damping,
                mode.rotor_fraction,
                Estimate(k, k * rel_k, "N·m/rad"),
                Estimate(
                    c,
                    c * math.hypot(mode.damping.se / max(mode.damping.value, 1e-12), rel_k / 2.0),
                    "N·m·s/rad",
                ),
            )
    else:
        if +1 in brk:
            bp = Estimate(brk[+1], math.nan, "rad/s²")
        if -1 in brk:
            bn = Estimate(brk[-1], math.nan, "rad/s²")
    notes.append("breakaway: from the first encoder edges of each slow ramp; no standard error is given")
    return Identified(
        ratios=ratios,
        lag=lag,
        lag_time_domain=Estimate(lag_td, lag_td_se, "s"),
        inertia=J,
        knob_inertia=jk,
        torque_per_volt=kv,
        viscous=bv,
        coulomb_pos=fp,
        coulomb_neg=fn_,
        breakaway_pos=bp,
        breakaway_neg=bn,
        mode=mode,
        absolute=absolute,
        residuals=resid,
        notes=tuple(notes),
        frf={
            "f": frf.f,
            "enc": frf.enc,
            "trans": frf.trans if frf.trans is not None else np.zeros(0, dtype=complex),
        },
    )
