"""Plain-float Kalman filters for the real-time loop (no numpy per tick).

:class:`PlainCore` implements the same :class:`~hapticbox.target.estimation.kalman.Core`
as the filterpy reference, unrolled for three states (a CV filter runs in it
with the third state and its covariance held at exactly zero, so the
arithmetic is that of the 2-state filter). Vector measurements with diagonal
R and ``H = I`` (the thesis tuning) are processed one component at a time,
which is exactly equivalent to the joint update; P is updated in the
Joseph form ``P = (I − K H) P⁻ (I − K H)ᵀ + K R Kᵀ``, as filterpy does. The
per-tick logic is shared with the reference
(:class:`~hapticbox.target.estimation.kalman.KinematicKalman`,
:class:`~hapticbox.target.estimation.kalman.EdgeKalman`), and tests require
both to agree within 1e-9.

:class:`SteadyStateKalman` uses the constant gain ``K∞`` of the stationary
Riccati equation (principled tuning): a few multiply-adds a tick, but during
the transient after start-up (and after a reset) it differs from the
time-varying filter, which starts from P0 and converges to K∞.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
import numpy.typing as npt
from hapticbox.common import constants as C
from hapticbox.common.errors import EstimatorError
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation.base import EncoderSpec, Estimate, Estimator, Setting
from hapticbox.target.estimation.kalman import (
    CA_Q,
    CV_Q,
    EDGE_BOUND_NOISE,
    EDGE_TIMEOUT,
    PRINCIPLED_Q_CA,
    PRINCIPLED_Q_CV,
    EdgeKalman,
    KalmanCA,
    KalmanCAThesis,
    KalmanCV,
    KalmanCVThesis,
    KinematicModel,
    principled_model,
)


class PlainCore:
    """A 3-state Kalman filter in Python floats: x (3), P (3×3, symmetric, full storage).

    ``predict()`` uses the model's Φ(T) and Q; ``predict_dt(dt)`` forms Φ(dt) and
    the continuous white-noise Q(dt) of spectral density ``sd``::

        Q_CV(dt) = sd·[[dt³/3, dt²/2], [dt²/2, dt]]
        Q_CA(dt) = sd·[[dt⁵/20, dt⁴/8, dt³/6], [dt⁴/8, dt³/3, dt²/2], [dt³/6, dt²/2, dt]]
    """

    __slots__ = ("F", "P", "P0", "Q", "R", "dim", "sd", "x")

    def __init__(self, model: KinematicModel, spectral_density: float = 0.0) -> None:
        d = model.dim
        self.dim = d
        self.sd = spectral_density

        def pad(m: np.ndarray, n: int) -> list[float]:
            out = [0.0] * 9
            for i in range(n):
                for j in range(n):
                    out[3 * i + j] = float(m[i, j])
            return out

        F = pad(model.F, d)
        # Φ is [[1, f01, f02], [0, 1, f12], [0, 0, 1]]
        self.F = (F[1], F[2], F[5])
        Q = pad(model.Q, d)
        self.Q = (Q[0], Q[1], Q[2], Q[4], Q[5], Q[8])
        self.P0 = pad(model.P0, d)
        self.R = [float(model.R[i, i]) for i in range(model.R.shape[0])]
        self.x = [0.0, 0.0, 0.0]
        self.P = [0.0] * 9

    def start(self, x0: list[float]) -> None:
        self.start3(x0[0], x0[1], x0[2] if self.dim == 3 else 0.0)

    def start3(self, x0: float, x1: float, x2: float) -> None:
        """As :meth:`start` from three scalars (no list on the tick); x2 is ignored for CV."""
        x = self.x
        x[0] = x0
        x[1] = x1
        x[2] = x2 if self.dim == 3 else 0.0
        P = self.P
        for i in range(9):
            P[i] = self.P0[i]

    def _predict(
        self,
        f01: float,
        f02: float,
        f12: float,
        q00: float,
        q01: float,
        q02: float,
        q11: float,
        q12: float,
        q22: float,
    ) -> None:
        x = self.x
        x2 = x[2]
        x[0] = x[0] + f01 * x[1] + f02 * x2
        x[1] = x[1] + f12 * x2
        P = self.P
        # one name at a time: a multiple assignment of more than three names builds a tuple
        p00 = P[0]
        p01 = P[1]
        p02 = P[2]
        p11 = P[4]
        p12 = P[5]
        p22 = P[8]
        # A = Φ P (rows 0, 1; row 2 is P's)
        a00 = p00 + f01 * p01 + f02 * p02
        a01 = p01 + f01 * p11 + f02 * p12
        a02 = p02 + f01 * p12 + f02 * p22
        a11 = p11 + f12 * p12
        a12 = p12 + f12 * p22
        # Φ P Φᵀ + Q
        n00 = a00 + f01 * a01 + f02 * a02 + q00
        n01 = a01 + f12 * a02 + q01
        n02 = a02 + q02
        n11 = a11 + f12 * a12 + q11
        n12 = a12 + q12
        n22 = p22 + q22
        P[0] = n00
        P[1] = P[3] = n01
        P[2] = P[6] = n02
        P[4] = n11
        P[5] = P[7] = n12
        P[8] = n22

    def predict(self) -> None:
        """:meth:`_predict` with the model's Φ(T) and Q (one implementation of the predict for
        the fixed period and for :meth:`predict_dt`)."""
        F = self.F
        Q = self.Q
        self._predict(F[0], F[1], F[2], Q[0], Q[1], Q[2], Q[3], Q[4], Q[5])

    def predict_dt(self, dt: float) -> None:
        # the same floating-point expressions as filterpy's Q_continuous_white_noise
        sd = self.sd
        if self.dim == 2:
            self._predict(dt, 0.0, 0.0, (dt**3) / 3.0 * sd, (dt**2) / 2.0 * sd, 0.0, dt * sd, 0.0, 0.0)
        else:
            self._predict(
                dt,
                0.5 * dt * dt,
                dt,
                (dt**5) / 20.0 * sd,
                (dt**4) / 8.0 * sd,
                (dt**3) / 6.0 * sd,
                (dt**3) / 3.0 * sd,
                (dt**2) / 2.0 * sd,
                dt * sd,
            )

    def _update(self, i: int, z: float, r: float) -> None:
        """Scalar measurement of state i: ``S = P_ii + r``, ``K = P[:, i]/S``, Joseph-form P."""
        P = self.P
        x = self.x
        pi0 = P[3 * i]
        pi1 = P[3 * i + 1]
        pi2 = P[3 * i + 2]
        s = P[4 * i] + r
        k0 = pi0 / s
        k1 = pi1 / s
        k2 = pi2 / s
        y = z - x[i]
        x[0] += k0 * y
        x[1] += k1 * y
        x[2] += k2 * y
        # Joseph form, as filterpy: P = (I − K H) P⁻ (I − K H)ᵀ + K r Kᵀ
        #   = P⁻ − K P⁻[i, :] − P⁻[:, i] Kᵀ + K Kᵀ s
        n00 = P[0] - 2.0 * k0 * pi0 + k0 * k0 * s
        n01 = P[1] - k0 * pi1 - pi0 * k1 + k0 * k1 * s
        n02 = P[2] - k0 * pi2 - pi0 * k2 + k0 * k2 * s
        n11 = P[4] - 2.0 * k1 * pi1 + k1 * k1 * s
        n12 = P[5] - k1 * pi2 - pi1 * k2 + k1 * k2 * s
        n22 = P[8] - 2.0 * k2 * pi2 + k2 * k2 * s
        P[0] = n00
        P[1] = P[3] = n01
        P[2] = P[6] = n02
        P[4] = n11
        P[5] = P[7] = n12
        P[8] = n22

    def update_position(self, z: float, r: float) -> None:
        self._update(0, z, r)

    def update_velocity(self, z: float, r: float) -> None:
        self._update(1, z, r)

    def update_all(self, z: list[float]) -> None:
        R = self.R
        # unrolled (no range iterator per tick): state 0, 1, then 2 for a CA filter
        self._update(0, z[0], R[0])
        self._update(1, z[1], R[1])
        if self.dim == 3:
            self._update(2, z[2], R[2])

    def state(self, i: int) -> float:
        return self.x[i]

    def covariance(self, i: int, j: int) -> float:
        return self.P[3 * i + j]


class PlainArithmetic:
    """Mixin: a kinematic filter computed with :class:`PlainCore` instead of filterpy."""

    @staticmethod
    def make_core(model: KinematicModel) -> PlainCore:
        return PlainCore(model)


class FastKalmanCV(PlainArithmetic, KalmanCV):
    """As :class:`~hapticbox.target.estimation.kalman.KalmanCV`, in plain floats."""


class FastKalmanCA(PlainArithmetic, KalmanCA):
    """As :class:`~hapticbox.target.estimation.kalman.KalmanCA`, in plain floats."""


class FastKalmanCVThesis(PlainArithmetic, KalmanCVThesis):
    """As :class:`~hapticbox.target.estimation.kalman.KalmanCVThesis`, in plain floats."""


class FastKalmanCAThesis(PlainArithmetic, KalmanCAThesis):
    """As :class:`~hapticbox.target.estimation.kalman.KalmanCAThesis`, in plain floats."""


class FastEdgeKalman(EdgeKalman):
    """As :class:`~hapticbox.target.estimation.kalman.EdgeKalman`, in plain floats."""

    def __init__(
        self,
        spec: EncoderSpec,
        model: str = "ca",
        q: float = 0.0,
        edge_noise: float = 0.02,
        bound_noise: float = EDGE_BOUND_NOISE,
        timeout: float = EDGE_TIMEOUT,
        phase: float = C.ENCODER_PHASE,
    ) -> None:
        super().__init__(spec, model, q, edge_noise, bound_noise, timeout, phase, core_factory=PlainCore)


def steady_state_gain(model: KinematicModel) -> list[float]:
    """K∞ of the stationary filter, from the discrete algebraic Riccati equation (DARE).

    For a scalar measurement z = H x + v, var(v) = R = r, the stationary a-priori
    covariance P⁻ solves the filter's DARE::

        P⁻ = Φ P⁻ Φᵀ − Φ P⁻ Hᵀ (H P⁻ Hᵀ + R)⁻¹ H P⁻ Φᵀ + Q,     K∞ = P⁻ Hᵀ (H P⁻ Hᵀ + R)⁻¹,

    the control DARE of the dual pair (Φᵀ, Hᵀ): ``scipy.linalg.solve_discrete_are(Φᵀ, Hᵀ, Q, R)``.
    It is solved in scaled units, position in σ = √r and time in the period T = Φ[0, 1]:
    x' = S x with S = diag(1/σ, T/σ, T²/σ), z' = z/σ, so that Φ' = S Φ S⁻¹ has unit
    entries, H' = H S⁻¹/σ (= H for the position), Q' = S Q Sᵀ, R' = 1, and K∞ = S⁻¹ K'/σ.
    In rad, rad/s and rad/s² (R ≈ 1e-8 rad² beside Q up to 1e12) the solver loses up to
    1e-8 of K∞; scaled, K∞ agrees to ≲ 1e-12 relative with the α–β filter's closed form
    (CV) and with the Riccati recursion's fixed point in 80-bit arithmetic (CA) for
    q ≥ 1e-3 (every setting the tests and benches use). Filters with a far smaller q (a
    memory of ~10⁵ ticks and more) are ill-conditioned: ≈ 4e-6 of K∞ lost at q = 1e-18 and
    T = 0.1 ms, 3e-3 at q = 1e-30 and 1 ms.

    Raises ``numpy.linalg.LinAlgError`` where there is no stabilising solution (the pair
    (Φ, H) not detectable, or a Q too small to excite every state: K∞ → 0 and the filter
    would never forget its start), or where the gain found does not make Φ(I − K∞H) stable.
    """
    F, H, Q, R = model.F, model.H, model.Q, model.R
    d = model.dim
    if H.shape != (1, d):
        raise np.linalg.LinAlgError(f"the measurement must be a scalar (H of shape (1, {d})), not {H.shape}")
    sigma = math.sqrt(float(R[0, 0]))
    T = float(F[0, 1])
    s = np.array([1.0 / sigma, T / sigma, T * T / sigma][:d])
    try:
        K = _dare_gain(F, H, Q, R, s, sigma)
    except (ValueError, np.linalg.LinAlgError):
        # the scaled pencil can be too ill-conditioned for the solver's reordering where the
        # unscaled one is not (a Q of ≈ 1e-30): try that before giving up
        try:
            K = _dare_gain(F, H, Q, R, np.ones(d), 1.0)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise np.linalg.LinAlgError(f"the DARE has no stabilising solution ({exc})") from exc
    closed = F @ (np.eye(d) - np.outer(K, H[0]))
    rho = float(np.max(np.abs(np.linalg.eigvals(closed)))) if np.all(np.isfinite(K)) else math.inf
    if not rho < 1.0:
        raise np.linalg.LinAlgError(f"the gain {K} leaves the filter unstable (|λ| = {rho:.6g})")
    return [float(k) for k in K]


def _dare_gain(
    F: npt.NDArray[np.float64],
    H: npt.NDArray[np.float64],
    Q: npt.NDArray[np.float64],
    R: npt.NDArray[np.float64],
    s: npt.NDArray[np.float64],
    sigma: float,
) -> npt.NDArray[np.float64]:
    """K∞ from the DARE solved for x' = diag(s)·x, z' = z/σ (see :func:`steady_state_gain`)."""
    from scipy.linalg import solve_discrete_are  # at construction only: scipy is slow to import

    Fs = F * s[:, None] / s[None, :]
    Hs = H / s[None, :] / sigma
    Qs = Q * s[:, None] * s[None, :]
    Rs = R / (sigma * sigma)
    with np.errstate(all="ignore"):  # a failing solve may pass NaN about: judged by the caller
        P = solve_discrete_are(Fs.T, Hs.T, Qs, Rs)
    Ks: npt.NDArray[np.float64] = (P @ Hs.T)[:, 0] / ((Hs @ P @ Hs.T)[0, 0] + Rs[0, 0])
    return Ks / s / sigma


class SteadyStateKalman(Estimator):
    """Constant-gain kinematic filter (principled tuning), rad, rad/s, rad/s²::

        x⁻ = Φ x,    x = x⁻ + K∞ (c_k·Δ − x⁻[0])

    K∞ from :func:`steady_state_gain` (the DARE, at construction). Differs from the time-varying filter
    during the transient (it starts with the final gain instead of P0's).
    """

    dim: ClassVar[int] = 2

    def __init__(self, spec: EncoderSpec, q: float) -> None:
        super().__init__(spec)
        model = principled_model(self.dim, spec, q)
        try:
            self.gain = steady_state_gain(model)
        except np.linalg.LinAlgError as exc:
            raise EstimatorError(
                [
                    (
                        "estimator.q",
                        f"{q!r} gives {self.name} no steady-state gain: {exc}; "
                        "choose a larger q (or the time-varying filter, "
                        f"{'kf_cv' if self.dim == 2 else 'kf_ca'})",
                    )
                ]
            ) from exc
        self._T = spec.period
        self._step = spec.step
        self.reset()

    def reset(self) -> None:
        self._started = False
        self._x0 = 0.0
        self._x1 = 0.0
        self._x2 = 0.0
        self.estimate = Estimate()

    def update(self, sample: DeviceReading) -> Estimate:
        z = sample.count * self._step
        e = self.estimate
        if not self._started:
            self._started = True
            self._x0, self._x1, self._x2 = z, 0.0, 0.0
        else:
            T = self._T
            x2 = self._x2
            x0 = self._x0 + T * self._x1 + 0.5 * T * T * x2
            x1 = self._x1 + T * x2
            g = self.gain
            y = z - x0
            self._x0 = x0 + g[0] * y
            self._x1 = x1 + g[1] * y
            if self.dim == 3:
                self._x2 = x2 + g[2] * y
        e.position = self._x0
        e.velocity = self._x1
        if self.dim == 3:
            e.acceleration = self._x2
        return e

    def internals(self) -> dict[str, float]:
        return {f"K{i}": k for i, k in enumerate(self.gain)}


class SteadyStateCV(SteadyStateKalman):
    """Steady-state gain CV filter (principled tuning)."""

    name: ClassVar[str] = "kf_cv_ss"
    description: ClassVar[str] = "Kalman CV with the steady-state gain K∞ (principled tuning, plain floats)"
    settings: ClassVar[tuple[Setting, ...]] = (CV_Q,)
    dim: ClassVar[int] = 2

    def __init__(self, spec: EncoderSpec, q: float = PRINCIPLED_Q_CV) -> None:
        super().__init__(spec, q)


class SteadyStateCA(SteadyStateKalman):
    """Steady-state gain CA filter (principled tuning)."""

    name: ClassVar[str] = "kf_ca_ss"
    description: ClassVar[str] = "Kalman CA with the steady-state gain K∞ (principled tuning, plain floats)"
    settings: ClassVar[tuple[Setting, ...]] = (CA_Q,)
    dim: ClassVar[int] = 3

    def __init__(self, spec: EncoderSpec, q: float = PRINCIPLED_Q_CA) -> None:
        super().__init__(spec, q)
