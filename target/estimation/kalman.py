"""Kinematic Kalman filters, reference implementation on ``filterpy.kalman.KalmanFilter``.

Thesis sec. 5.2.4, 6.2.2 and appendix A. State ``x = [θ, ω]`` (constant
velocity, CV) or ``x = [θ, ω, α]`` (constant acceleration, CA), in rad, rad/s,
rad/s² at the knob; sample period ``T = spec.period``::

    predict:  x⁻ = Φ x,           P⁻ = Φ P Φᵀ + Q                       (eq. 5.15, 5.20)
    gain:     K  = P⁻Hᵀ (H P⁻ Hᵀ + R)⁻¹                                (eq. 5.19)
    update:   x  = x⁻ + K (z − H x⁻),   P = (I − K H) P⁻               (eq. 5.17, 5.21)

    Φ_CV = [[1, T], [0, 1]]          Φ_CA = [[1, T, T²/2], [0, 1, T], [0, 0, 1]]   (eq. 6.1, 6.6)

Two tunings (:func:`thesis_model`, :func:`principled_model`) and an edge
time-stamp filter (:class:`EdgeKalman`). The same models and per-tick logic
drive the plain-float implementation in
:mod:`~hapticbox.target.estimation.kalman_fast`; this module is the reference
it is tested against (filterpy's update uses the Joseph form of P, equal in
exact arithmetic).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, Protocol

import numpy as np
import numpy.typing as npt
from hapticbox.common import constants as C
from hapticbox.common.errors import EstimatorError
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation.base import EncoderSpec, Estimate, Estimator, Setting
from hapticbox.target.estimation.edges import EdgeTracker
from hapticbox.target.estimation.ring import Ring

Matrix = npt.NDArray[np.float64]

#: initial standard deviations of velocity (rad/s) and acceleration (rad/s²) in the
#: principled and edge filters: about the knob's top speed and a hard flick.
INITIAL_VELOCITY_STD = 10.0
INITIAL_ACCELERATION_STD = 1000.0

#: R of the thesis (sec. 6.2.2): position, differentiated velocity, second-difference acceleration.
THESIS_R = (0.01, 0.1, 1.0)


def transition(dim: int, dt: float) -> Matrix:
    """Φ(dt) of the CV (dim 2) or CA (dim 3) model."""
    if dim == 2:
        return np.array([[1.0, dt], [0.0, 1.0]])
    return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])


def continuous_white_noise(dim: int, dt: float, spectral_density: float) -> Matrix:
    """Q of white acceleration (dim 2) or white jerk (dim 3) of PSD ``spectral_density``, over dt.

    As ``filterpy.common.Q_continuous_white_noise``; additive over split intervals
    (``Φ(b)Q(a)Φ(b)ᵀ + Q(b) = Q(a + b)``), which the edge filter needs.
    """
    from filterpy.common import Q_continuous_white_noise

    return np.asarray(Q_continuous_white_noise(dim, dt, spectral_density), dtype=float)


@dataclass(frozen=True)
class KinematicModel:
    """One tuned CV/CA filter: matrices and how the measurement vector is formed.

    ``measure`` is ``"position"`` (z = θ = c·Δ) or ``"thesis"`` (z = [θ, ω_d, α_d],
    see :class:`ThesisMeasurement`); ``accel_lag`` is n of the thesis' α_d.
    """

    dim: int
    F: Matrix
    H: Matrix
    Q: Matrix
    R: Matrix
    P0: Matrix
    measure: str
    accel_lag: int = 20


def principled_model(dim: int, spec: EncoderSpec, q: float) -> KinematicModel:
    """Position-only measurement with the quantization variance, Q from white noise.

    * ``z = θ_k = c_k·Δ``, ``H = [1, 0(, 0)]``, ``R = Δ²/12`` (rad², uniform quantization);
    * ``Q = filterpy.common.Q_discrete_white_noise(dim, T, var=q)``: for CV a white
      acceleration held over each period (``q`` its variance, (rad/s²)²), for CA a
      white jerk (``q`` the variance of the acceleration increment per period,
      (rad/s²)²) — ``q`` is the one tuning knob;
    * ``P0 = diag(Δ²/12, 10², 1000²)``, ``x0 = [c_0·Δ, 0, 0]``.
    """
    from filterpy.common import Q_discrete_white_noise

    T = spec.period
    r = spec.step**2 / 12.0
    H = np.zeros((1, dim))
    H[0, 0] = 1.0
    P0 = np.diag([r, INITIAL_VELOCITY_STD**2, INITIAL_ACCELERATION_STD**2][:dim])
    return KinematicModel(
        dim=dim,
        F=transition(dim, T),
        H=H,
        Q=np.asarray(Q_discrete_white_noise(dim, T, q), dtype=float),
        R=np.array([[r]]),
        P0=P0,
        measure="position",
    )


def thesis_model(dim: int, spec: EncoderSpec, q: float, square_q: bool, accel_lag: int) -> KinematicModel:
    """The thesis' tuning (sec. 6.2.2, appendix A).

    ``H = I`` (every state "measured", see :class:`ThesisMeasurement`),
    ``R = diag(0.01, 0.1)`` (CV) or ``diag(0.01, 0.1, 1)`` (CA), and
    ``Q = diag(q_ii²)`` with ``q_ii = 0.1``: appendix A's code writes
    ``Q_est = [q11^2 0; 0 q22^2]``, so Q = diag(0.01, 0.01), although sec. 6.2.2
    prints "Q = diag(0.1, 0.1)". ``square_q = False`` gives the printed matrix.
    The CA code is "similar" (sec. 6.2.2), so the same squaring is applied to
    its printed q_ii = 0.1. The units are the thesis' own (it does not state
    them); here they are read as rad, rad/s, rad/s². P0 = R and x0 = [θ_0, 0, 0]
    (the thesis gives no initial values).
    """
    qq = q * q if square_q else q
    return KinematicModel(
        dim=dim,
        F=transition(dim, spec.period),
        H=np.eye(dim),
        Q=np.eye(dim) * qq,
        R=np.diag(THESIS_R[:dim]),
        P0=np.diag(THESIS_R[:dim]),
        measure="thesis",
        accel_lag=accel_lag,
    )


class ThesisMeasurement:
    """The thesis' measurement vector from the counts (rad, rad/s, rad/s²)::

        θ_k   = c_k·Δ
        ω_d,k = (θ_k − θ_{k−1}) / T                         numerically differentiated velocity
        α_d,k = (θ_k − 2θ_{k−n} + θ_{k−2n}) / (n·T)²        second difference, n = 20 steps back

    History before the first sample is the first count at rest.
    """

    __slots__ = ("_ka", "_kv", "_n", "_ring", "_step", "z")

    def __init__(self, spec: EncoderSpec, accel_lag: int) -> None:
        self._n = accel_lag
        self._ring = Ring(2 * accel_lag + 1)
        self._step = spec.step
        self._kv = spec.step / spec.period
        self._ka = spec.step / (accel_lag * spec.period) ** 2
        self.z = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        self._ring.clear()

    def update(self, count: int) -> list[float]:
        c = count * 1.0  # a float from an int count; an array of counts stays an array (the batch)
        ring = self._ring
        if ring.filled == 0:
            ring.fill(c)
        else:
            ring.push(c)
        n = self._n
        z = self.z
        # ring.back(j) written out (three calls a tick): the value j pushes ago
        buf = ring.buf
        head = ring.head
        size = ring.size
        z[0] = c * self._step
        z[1] = (c - buf[(head - 1) % size]) * self._kv
        z[2] = (c - 2.0 * buf[(head - n) % size] + buf[(head - 2 * n) % size]) * self._ka
        return z


class Core(Protocol):
    """What the per-tick logic needs of a filter implementation (filterpy or plain floats)."""

    def start(self, x0: list[float]) -> None: ...
    def start3(self, x0: float, x1: float, x2: float) -> None: ...
    def predict(self) -> None: ...
    def predict_dt(self, dt: float) -> None: ...
    def update_position(self, z: float, r: float) -> None: ...
    def update_velocity(self, z: float, r: float) -> None: ...
    def update_all(self, z: list[float]) -> None: ...
    def state(self, i: int) -> float: ...
    def covariance(self, i: int, j: int) -> float: ...


class FilterpyCore:
    """:class:`Core` on ``filterpy.kalman.KalmanFilter`` (allocates per tick: reference only)."""

    def __init__(self, model: KinematicModel, spectral_density: float = 0.0) -> None:
        from filterpy.kalman import KalmanFilter

        self.model = model
        self.sd = spectral_density
        d = model.dim
        self.kf = KalmanFilter(dim_x=d, dim_z=model.H.shape[0])
        self.kf.F = model.F.copy()
        self.kf.H = model.H.copy()
        self.kf.Q = model.Q.copy()
        self.kf.R = model.R.copy()
        self._Hpos = np.zeros((1, d))
        self._Hpos[0, 0] = 1.0
        self._Hvel = np.zeros((1, d))
        self._Hvel[0, 1] = 1.0

    def start(self, x0: list[float]) -> None:
        self.kf.x = np.array(x0[: self.model.dim], dtype=float).reshape(-1, 1)
        self.kf.P = self.model.P0.copy()

    def start3(self, x0: float, x1: float, x2: float) -> None:
        self.start([x0, x1, x2])

    def predict(self) -> None:
        self.kf.predict()

    def predict_dt(self, dt: float) -> None:
        d = self.model.dim
        self.kf.predict(F=transition(d, dt), Q=continuous_white_noise(d, dt, self.sd))

    def update_position(self, z: float, r: float) -> None:
        self.kf.update(np.array([[z]]), R=np.array([[r]]), H=self._Hpos)

    def update_velocity(self, z: float, r: float) -> None:
        self.kf.update(np.array([[z]]), R=np.array([[r]]), H=self._Hvel)

    def update_all(self, z: list[float]) -> None:
        self.kf.update(np.array(z[: self.model.dim], dtype=float).reshape(-1, 1))

    def state(self, i: int) -> float:
        return float(self.kf.x[i, 0])

    def covariance(self, i: int, j: int) -> float:
        return float(self.kf.P[i, j])


class KinematicKalman(Estimator):
    """A CV/CA filter ticking once per sample: predict by T, update with z (see module doc).

    Position ``x[0]`` (rad), velocity ``x[1]`` (rad/s), acceleration ``x[2]``
    (rad/s², CA only; NaN for CV). The first sample only initialises x.
    """

    @staticmethod
    def make_core(model: KinematicModel) -> Core:
        """The arithmetic of a subclass's filter: filterpy here; the fast path swaps in plain floats."""
        return FilterpyCore(model)

    def __init__(self, spec: EncoderSpec, model: KinematicModel, core: Core) -> None:
        super().__init__(spec)
        self.model = model
        self.core = core
        self._dim = model.dim
        self._thesis = ThesisMeasurement(spec, model.accel_lag) if model.measure == "thesis" else None
        self._r = float(model.R[0, 0])
        self._step = spec.step
        self.reset()

    def reset(self) -> None:
        self._started = False
        if self._thesis is not None:
            self._thesis.reset()
        self.estimate = Estimate()

    def update(self, sample: DeviceReading) -> Estimate:
        core = self.core
        th = self._thesis
        if th is not None:
            z = th.update(sample.count)
            if not self._started:
                core.start3(z[0], 0.0, 0.0)
                self._started = True
            else:
                core.predict()
                core.update_all(z)
        else:
            zp = sample.count * self._step
            if not self._started:
                core.start3(zp, 0.0, 0.0)
                self._started = True
            else:
                core.predict()
                core.update_position(zp, self._r)
        e = self.estimate
        e.position = core.state(0)
        e.velocity = core.state(1)
        if self._dim == 3:
            e.acceleration = core.state(2)
        return e

    def internals(self) -> dict[str, float]:
        if not self._started:
            return {}
        out = {f"P{i}{i}": self.core.covariance(i, i) for i in range(self._dim)}
        return out


# --- registry classes (filterpy reference) ---------------------------------

PRINCIPLED_Q_CV = 3e3
PRINCIPLED_Q_CA = 20.0


def _q_setting(default: float, unit: str, what: str) -> Setting:
    return Setting("q", "float", default, unit, what, 0.0, 1e12, True)


CV_Q = _q_setting(PRINCIPLED_Q_CV, "(rad/s²)²", "variance of the white acceleration held over a period")
CA_Q = _q_setting(
    PRINCIPLED_Q_CA, "(rad/s²)²", "variance of the white jerk's acceleration increment per period"
)
THESIS_SETTINGS: tuple[Setting, ...] = (
    Setting("q", "float", 0.1, "thesis units", "q_ii of Q as printed in the thesis", 0.0, 1e6, True),
    Setting("square_q", "bool", True, "", "Q = diag(q²) as appendix A's code (false: diag(q))"),
)
ACCEL_LAG = Setting("accel_lag", "int", 20, "samples", "n of the second-difference acceleration", 1, 1000)


class KalmanCV(KinematicKalman):
    """Constant-velocity KF, position-only measurement, ``R = Δ²/12`` (principled; filterpy)."""

    name: ClassVar[str] = "kf_cv"
    description: ClassVar[str] = "Kalman CV, position only, R = Δ²/12, white-acceleration Q (principled)"
    settings: ClassVar[tuple[Setting, ...]] = (CV_Q,)

    def __init__(self, spec: EncoderSpec, q: float = PRINCIPLED_Q_CV) -> None:
        model = principled_model(2, spec, q)
        super().__init__(spec, model, self.make_core(model))


class KalmanCA(KinematicKalman):
    """Constant-acceleration KF, position-only measurement, ``R = Δ²/12`` (principled; filterpy)."""

    name: ClassVar[str] = "kf_ca"
    description: ClassVar[str] = "Kalman CA, position only, R = Δ²/12, white-jerk Q (principled)"
    settings: ClassVar[tuple[Setting, ...]] = (CA_Q,)

    def __init__(self, spec: EncoderSpec, q: float = PRINCIPLED_Q_CA) -> None:
        model = principled_model(3, spec, q)
        super().__init__(spec, model, self.make_core(model))


class KalmanCVThesis(KinematicKalman):
    """Constant-velocity KF with the thesis' measurements and Q, R (appendix A; filterpy)."""

    name: ClassVar[str] = "kf_cv_thesis"
    description: ClassVar[str] = "Kalman CV as the thesis: z = [θ, Δθ/T], Q = diag(0.1²), R = diag(0.01, 0.1)"
    settings: ClassVar[tuple[Setting, ...]] = THESIS_SETTINGS

    def __init__(self, spec: EncoderSpec, q: float = 0.1, square_q: bool = True) -> None:
        model = thesis_model(2, spec, q, square_q, 1)
        super().__init__(spec, model, self.make_core(model))


class KalmanCAThesis(KinematicKalman):
    """Constant-acceleration KF with the thesis' measurements and Q, R (sec. 6.2.2; filterpy)."""

    name: ClassVar[str] = "kf_ca_thesis"
    description: ClassVar[str] = (
        "Kalman CA as the thesis: z = [θ, Δθ/T, 20-back 2nd difference], R = diag(0.01, 0.1, 1)"
    )
    settings: ClassVar[tuple[Setting, ...]] = (*THESIS_SETTINGS, ACCEL_LAG)

    def __init__(self, spec: EncoderSpec, q: float = 0.1, square_q: bool = True, accel_lag: int = 20) -> None:
        model = thesis_model(3, spec, q, square_q, accel_lag)
        super().__init__(spec, model, self.make_core(model))


# --- edge time-stamp filter ------------------------------------------------

EDGE_Q_CV = 1e3
EDGE_Q_CA = 1e5
EDGE_TIMEOUT = 0.2
EDGE_BOUND_NOISE = 0.05


def edge_model(dim: int, spec: EncoderSpec, phase: float) -> KinematicModel:
    """The edge filter's P0 and H (Q is formed per interval from the spectral density)."""
    r = spec.step**2 / 12.0
    H = np.zeros((1, dim))
    H[0, 0] = 1.0
    return KinematicModel(
        dim=dim,
        F=transition(dim, spec.period),
        H=H,
        Q=np.zeros((dim, dim)),
        R=np.array([[r]]),
        P0=np.diag([r, INITIAL_VELOCITY_STD**2, INITIAL_ACCELERATION_STD**2][:dim]),
        measure="edge",
    )


class Truncation:
    """The pseudo-measurement ``z``, ``r`` (rad, rad²) of truncating ``N(mu, var)`` to ``[lo, hi]``.

    PDF truncation (D. Simon, "Kalman filtering with state constraints: a survey",
    IET Control Theory Appl. 4(8), 2010): the truncated Gaussian's mean ``m`` and
    variance ``v``::

        α = (lo − μ)/σ,  β = (hi − μ)/σ,  Z = Φ(β) − Φ(α)
        m = μ + σ (φ(α) − φ(β)) / Z
        v = σ² [1 + (α φ(α) − β φ(β)) / Z − ((φ(α) − φ(β)) / Z)²]

    are matched by a linear update with ``r = σ² v / (σ² − v)`` and
    ``z = μ + (m − μ)(σ² + r)/σ²``, so the other states follow through P's
    correlations, in either filter implementation. :meth:`apply` gives False if the
    truncation changes (numerically) nothing, and ``z = bound, r = 0`` if the Gaussian
    lies entirely outside (the caller then projects onto that bound). One instance per
    filter, allocated at construction: nothing is built per tick.
    """

    __slots__ = ("r", "z")

    def __init__(self) -> None:
        self.z = math.nan
        self.r = math.nan

    def apply(self, mu: float, var: float, lo: float, hi: float) -> bool:
        """Set ``z``, ``r`` for ``N(mu, var)`` truncated to ``[lo, hi]`` and give True; False (and
        ``z``, ``r`` left alone) where the truncation changes nothing."""
        if not (var > 0.0):
            return False
        sd = math.sqrt(var)
        al = (lo - mu) / sd
        be = (hi - mu) / sd
        if al < -8.0 and be > 8.0:
            return False
        r2 = math.sqrt(2.0)
        # Φ(β) − Φ(α) without cancellation in either tail
        if al > 0.0:
            Z = 0.5 * (math.erfc(al / r2) - math.erfc(be / r2))
        elif be < 0.0:
            Z = 0.5 * (math.erfc(-be / r2) - math.erfc(-al / r2))
        else:
            Z = 1.0 - 0.5 * math.erfc(-al / r2) - 0.5 * math.erfc(be / r2)
        if Z < 1e-12:
            self.z = hi if be < 0.0 else lo
            self.r = 0.0
            return True
        k = 1.0 / math.sqrt(2.0 * math.pi)
        pa = k * math.exp(-0.5 * al * al) if al > -38.0 else 0.0
        pb = k * math.exp(-0.5 * be * be) if be < 38.0 else 0.0
        d = (pa - pb) / Z
        m = mu + sd * d
        ta = al * pa if pa > 0.0 else 0.0
        tb = be * pb if pb > 0.0 else 0.0
        v = var * (1.0 + (ta - tb) / Z - d * d)
        if not (v < var * (1.0 - 1e-9)):
            return False
        if v <= 0.0:
            # min(max(m, lo), hi), without the argument tuples of min() and max()
            m = lo if lo > m else m
            self.z = hi if hi < m else m
            self.r = 0.0
            return True
        r = var * v / (var - v)
        self.z = mu + (m - mu) * (var + r) / var
        self.r = r
        return True


class EdgeKalman(Estimator):
    """Kalman filter on the edge time stamps, constrained to the count cell between edges.

    In the spirit of R. J. E. Merry, M. J. G. van de Molengraft, M. Steinbuch,
    "Velocity and acceleration estimation for optical incremental encoders",
    Mechatronics 20(1), 2010: the position *at an edge instant* is known to a
    small fraction of a count, whereas the count at a sample time only says
    "somewhere in this count" — and the *absence* of an edge since says the knob
    stayed inside that count. State CV ``[θ, ω]`` or CA ``[θ, ω, α]``; Q is
    continuous white acceleration (CV) or jerk (CA) noise of spectral density
    ``q``, formed for each interval (``filterpy.common.Q_continuous_white_noise``).
    Each tick:

    1. a new edge of known direction at ``t_e`` (see
       :mod:`~hapticbox.target.estimation.edges`): predict to ``t_e``, update
       with the exact measurement ``z = θ_e`` (``(c − φ)Δ`` up, ``(c + 1 − φ)Δ``
       down), ``R_e = (edge_noise·Δ)²``;
    2. predict to the sample time t;
    3. *no edge is information*: the knob is inside the count cell
       ``θ ∈ [(c − φ)Δ, (c + 1 − φ)Δ]``. If the predicted mean left the cell (it
       would have produced an edge that did not happen), the state is conditioned
       on the constraint by PDF truncation of the position's Gaussian to the cell
       (:class:`Truncation`), applied as the equivalent scalar position update so
       that velocity and acceleration are corrected through P's correlations
       (a projection onto the bound, ``R_b = (bound_noise·Δ)²``, only if the
       Gaussian lies numerically entirely outside). Not a hard projection onto the
       bound: that pins θ̂ at the edge position, and the next edge then carries no
       velocity information (the old filter's oscillation between count limits
       below ≈ 0.05 rad/s);
    4. standstill rule: with no edge for ``timeout`` s (and before the first
       edge) the filter *stands*: it restarts at rest, ``x = [θ̂ clamped to the
       cell, 0, 0]`` with ``P = P0``, and holds (velocity and acceleration exactly
       0) until the next edge, from which it predicts and updates again.

    So the velocity is exactly 0 at most ``timeout`` after the last edge, and the
    position never leaves the current count cell by more than the bound's noise.

    Position ``x[0]`` (rad, the filter's, not c·Δ), velocity rad/s, acceleration
    rad/s² (CA; NaN for CV). ``P0 = diag(Δ²/12, 10², 1000²)``. Both
    implementations (filterpy reference, plain floats) run this same logic.
    """

    name: ClassVar[str] = "kf_edge"
    needs_edges: ClassVar[bool] = True
    description: ClassVar[str] = (
        "Kalman on edge time stamps (Merry et al. 2010 spirit), constrained to the count cell between edges"
    )
    settings: ClassVar[tuple[Setting, ...]] = (
        Setting("model", "str", "ca", "", "cv: [θ, ω]; ca: [θ, ω, α]", choices=("cv", "ca")),
        Setting(
            "q",
            "float",
            0.0,
            "rad²/s³ (cv), rad²/s⁵ (ca)",
            f"spectral density of white accel./jerk; 0: default {EDGE_Q_CV:g} (cv), {EDGE_Q_CA:g} (ca)",
            0.0,
            1e15,
        ),
        Setting("edge_noise", "float", 0.02, "counts", "std of an edge's position", 0.0, 1.0, True),
        Setting(
            "bound_noise",
            "float",
            EDGE_BOUND_NOISE,
            "counts",
            "std of the cell-bound constraint",
            0.0,
            10.0,
            True,
        ),
        Setting(
            "timeout",
            "float",
            EDGE_TIMEOUT,
            "s",
            "no edge for this long: stand (velocity exactly 0) until the next edge",
            0.0,
            10.0,
            True,
        ),
        Setting(
            "phase", "float", C.ENCODER_PHASE, "counts", "encoder phase φ of count = floor(θ/Δ + φ)", 0, 1
        ),
    )

    def __init__(
        self,
        spec: EncoderSpec,
        model: str = "ca",
        q: float = 0.0,
        edge_noise: float = 0.02,
        bound_noise: float = EDGE_BOUND_NOISE,
        timeout: float = EDGE_TIMEOUT,
        phase: float = C.ENCODER_PHASE,
        core_factory: Callable[[KinematicModel, float], Core] | None = None,
    ) -> None:
        super().__init__(spec)
        if model not in ("cv", "ca"):
            raise EstimatorError(
                [("estimator.model", f"{model!r} is not allowed: must be one of 'cv', 'ca'")]
            )
        self._dim = 2 if model == "cv" else 3
        self.q = q if q > 0.0 else (EDGE_Q_CV if self._dim == 2 else EDGE_Q_CA)
        self.model = edge_model(self._dim, spec, phase)
        factory = core_factory if core_factory is not None else FilterpyCore
        self.core: Core = factory(self.model, self.q)
        self._step = spec.step
        self._phase = phase
        self._r_edge = (edge_noise * spec.step) ** 2
        self._r_bound = (bound_noise * spec.step) ** 2
        self.timeout = timeout
        self._edges = EdgeTracker(spec, phase)
        self._pseudo = Truncation()  # the cell constraint's pseudo-measurement, reused every tick
        self.reset()

    def reset(self) -> None:
        self._edges.reset()
        self._started = False
        self._tx = math.nan
        self._t_edge = math.nan
        self._standing = True
        self._stands = 0
        self._bounded = 0
        self.estimate = Estimate()

    def _stand(self, c: int) -> None:
        """Restart at rest inside count c's cell (the standstill rule)."""
        step = self._step
        lo = (c - self._phase) * step
        x = self.core.state(0) if self._started else c * step
        x = lo if x < lo else (lo + step if x > lo + step else x)
        self.core.start3(x, 0.0, 0.0)
        self._standing = True
        self._stands += 1

    def update(self, sample: DeviceReading) -> Estimate:
        core = self.core
        edges = self._edges
        new = edges.update(sample)
        c = sample.count
        if not self._started:
            self._stand(c)
            self._started = True
            self._tx = sample.t
        else:
            if new and edges.time >= self._tx:
                core.predict_dt(edges.time - self._tx)
                core.update_position(edges.position, self._r_edge)
                self._tx = edges.time
                self._t_edge = edges.time
                self._standing = False
            if self._standing:
                self._tx = sample.t  # hold at rest: no prediction until the next edge
            else:
                core.predict_dt(sample.t - self._tx)
                self._tx = sample.t
                if not (sample.t - self._t_edge < self.timeout):
                    self._stand(c)
                else:
                    self._constrain(c)
        e = self.estimate
        e.position = core.state(0)
        e.velocity = core.state(1)
        if self._dim == 3:
            e.acceleration = core.state(2)
        return e

    def _constrain(self, c: int) -> None:
        """Step 3: condition the state on "θ inside count c's cell" when its mean left it."""
        step = self._step
        lo = (c - self._phase) * step
        core = self.core
        mu = core.state(0)
        if lo <= mu <= lo + step:
            return  # the mean is inside the cell: the constraint is not active
        var = core.covariance(0, 0)
        pseudo = self._pseudo
        if not pseudo.apply(mu, var, lo, lo + step):
            return
        z = pseudo.z
        r = pseudo.r
        if r <= 0.0:  # the Gaussian lies (numerically) entirely outside: project on the bound
            r = self._r_bound
        core.update_position(z, r)
        self._bounded += 1

    def internals(self) -> dict[str, float]:
        out = {
            "standing": 1.0 if self._standing else 0.0,
            "stands": float(self._stands),
            "bound_updates": float(self._bounded),
        }
        if self._started:
            for i in range(self._dim):
                out[f"P{i}{i}"] = self.core.covariance(i, i)
        return out
