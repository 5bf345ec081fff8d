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

from typing import ClassVar

import numpy as np
from hapticbox.common import constants as C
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
        f01, f02, f12 = self.F
        q00, q01, q02, q11, q12, q22 = self.Q
        self._predict(f01, f02, f12, q00, q01, q02, q11, q12, q22)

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
        for i in range(self.dim):
            self._update(i, z[i], R[i])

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
    """K∞ of the stationary filter: iterate ``P⁻ = Φ(I − K H)P⁻Φᵀ + Q`` to a fixed point.

    Iterates the Riccati recursion (robust for the tiny R = Δ²/12) until the gain
    changes by less than 1e-12 relative, at most 10⁶ steps.
    """
    F, H, Q, R = model.F, model.H, model.Q, model.R
    P = model.P0.copy()
    K = np.zeros((model.dim, 1))
    for _ in range(1_000_000):
        Pp = F @ P @ F.T + Q
        S = H @ Pp @ H.T + R
        K_new = Pp @ H.T / S[0, 0]
        P = (np.eye(model.dim) - K_new @ H) @ Pp
        if np.all(np.abs(K_new - K) <= 1e-12 * np.abs(K_new) + 1e-300):
            K = K_new
            break
        K = K_new
    return [float(k) for k in K[:, 0]]


class SteadyStateKalman(Estimator):
    """Constant-gain kinematic filter (principled tuning), rad, rad/s, rad/s²::

        x⁻ = Φ x,    x = x⁻ + K∞ (c_k·Δ − x⁻[0])

    K∞ from :func:`steady_state_gain`. Differs from the time-varying filter
    during the transient (it starts with the final gain instead of P0's).
    """

    dim: ClassVar[int] = 2

    def __init__(self, spec: EncoderSpec, q: float) -> None:
        super().__init__(spec)
        model = principled_model(self.dim, spec, q)
        self.gain = steady_state_gain(model)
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
