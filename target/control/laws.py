"""The control laws, written once for a Python float (the tick) and a numpy array (the sweep).

The real-time loop (:mod:`hapticbox.target.loop.loop`) calls these with plain
floats, one device per call, and must not allocate; the batch loop
(:mod:`hapticbox.target.batch.loop`) calls the very same functions with arrays
of shape ``(G,)``, one element per grid point. Every law is elementwise
arithmetic (``+ − × ÷`` are the same IEEE operations on a float and on a
float64 array, so a point of the batch computes exactly what the tick
computes); where a law must choose per value (a NaN reading, a saturation,
a predicate), it goes through one of the elementwise primitives below, which
are ``a if c else b`` on a float and ``np.where`` on an array:

* :func:`where`, :func:`minimum`, :func:`saturate`, :func:`nan_to_zero`,
  :func:`zeros_like`, :func:`anyof`, :func:`allof`.

The laws (thesis ch. 6; τ in N·m, θ in rad, positive towards +θ; the knob
torque τ_knob is what the mode hands to the passivity and safety layers):

* :func:`disk_reference`, the linear environment ``τ_ref = I·θ̈ + b·θ̇ + k·(θ − θ₀)``
  (eq. 6.11), summed in that order;
* :func:`impedance`, open-loop impedance ``τ_knob = −τ_ref`` (6.4.1);
* :func:`force_feedback`, ``τ_knob = −(τ_ref + K_p·(τ_ref − τ_meas))`` (6.4.2);
* admittance (6.4.3): :func:`discretise_admittance` gives the exact zero-order-hold
  discretisation ``x⁺ = Φ·x + Γ·τ`` of ``I·θ̈_r + b·θ̇_r + k·(θ_r − θ₀) = τ`` (at
  construction, never per tick); :func:`zoh2_position`, :func:`zoh2_velocity`,
  :func:`zoh1_position`, :func:`first_order_velocity`, :func:`static_position`
  step it (its input through :func:`deadband` when the mode has one), and :func:`pd`
  makes the knob follow,
  ``τ_knob = K_p·(θ_r − θ̂) + K_d·(θ̇_r − θ̂̇)``.

No function here builds a container on a float (tests/target/loop/test_realtime_path.py
reads their bytecode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, TypeVar, cast

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]
#: a float (the tick) or a float64 array (the batch): every law takes and returns one kind
V = TypeVar("V", float, Array)


# --- elementwise primitives: a float path and an array path of one operation --------------
# ``type(x) is np.ndarray``, not isinstance: the cheapest test on the tick's float path (a
# float, bool or numpy scalar takes the float path; an ndarray subclass is not expected)


def where(cond: Any, a: V, b: V | float) -> V:
    """``a`` where ``cond`` holds, else ``b``: ``a if cond else b`` on floats, ``np.where`` on arrays.

    Both ``a`` and ``b`` are evaluated (as ``np.where`` evaluates them): neither may raise."""
    if type(cond) is np.ndarray:
        return cast("V", np.where(cond, a, b))
    return a if cond else b  # type: ignore[return-value]  # a float b stands for its array


def minimum(a: V, b: float) -> V:
    """``min(a, b)`` elementwise; a NaN ``a`` stays NaN (``np.minimum``; on a float ``b if a > b else a``)."""
    if type(a) is np.ndarray:
        return cast("V", np.minimum(a, b))
    return b if a > b else a  # type: ignore[return-value]  # a float here


def saturate(x: V, limit: float) -> V:
    """``x`` clipped to ``[−limit, limit]`` (``np.clip``; on a float the same comparisons). NaN stays NaN."""
    if type(x) is np.ndarray:
        return cast("V", np.clip(x, -limit, limit))
    return limit if x > limit else -limit if x < -limit else x  # type: ignore[return-value]  # a float here


def nan_to_zero(x: V) -> V:
    """``x``, or 0 where it is NaN (a missing reading contributes nothing)."""
    if type(x) is np.ndarray:
        return cast("V", np.where(x == x, x, 0.0))
    return x if x == x else 0.0  # type: ignore[return-value]  # a float here


def zeros_like(x: Any) -> Any:
    """0.0 for a scalar, an array of zeros shaped as ``x`` for an array."""
    if type(x) is np.ndarray:
        return np.zeros(x.shape)
    return 0.0


def anyof(cond: Any) -> bool:
    """Does ``cond`` hold anywhere (a bool, or any element of a bool array)?"""
    if type(cond) is np.ndarray:
        return bool(cond.any())
    return bool(cond)


def allof(cond: Any) -> bool:
    """Does ``cond`` hold everywhere (a bool, or every element of a bool array)?"""
    if type(cond) is np.ndarray:
        return bool(cond.all())
    return bool(cond)


# --- impedance ----------------------------------------------------------------------------
def disk_reference(I: V, b: V, k: V, rest: float, theta: V, omega: V, alpha: V) -> V:
    """τ_ref = I·θ̈ + b·θ̇ + k·(θ − θ₀), N·m (eq. 6.11), summed in that order.

    I in N·m·s²/rad, b in N·m·s/rad, k in N·m/rad, θ₀ = ``rest`` in rad. Where
    I = 0 the inertial term is exactly 0, so a NaN θ̈ (an estimator without
    acceleration) is harmless there."""
    inertial = where(I != 0.0, I * alpha, 0.0)
    return inertial + b * omega + k * (theta - rest)


def impedance(tau_ref: V) -> V:
    """Open-loop impedance (thesis 6.4.1): τ_knob = −τ_ref, N·m."""
    return -tau_ref


def force_feedback(tau_ref: V, tau_meas: V, kp: float) -> V:
    """Impedance with force feedback (thesis 6.4.2): τ_knob = −(τ_ref + K_p·(τ_ref − τ_meas)), N·m.

    ``tau_meas`` is the filtered transducer torque (the operator's torque into the
    shaft), K_p dimensionless."""
    return -(tau_ref + kp * (tau_ref - tau_meas))


# --- admittance ---------------------------------------------------------------------------
@dataclass(frozen=True)
class AdmittanceZOH:
    """The exact zero-order-hold discretisation of I·θ̈_r + b·θ̇_r + k·x = τ, x = θ_r − θ₀, per point.

    With the state (x, θ̇_r) and τ held over the period T::

        order 2 (I > 0):          [x; θ̇_r]⁺ = Φ·[x; θ̇_r] + Γ·τ,   [Φ Γ; 0 1] = exp([A B; 0 0]·T),
                                  A = [[0, 1], [−k/I, −b/I]], B = [0; 1/I]
        order 1 (I = 0, b > 0):   x⁺ = a·x + g·τ,   a = e^{−k·T/b},   g = (1 − a)/k  (k > 0)  or  T/b,
                                  θ̇_r = (τ − k·x⁺)/b  (from the model, never a noisy difference)
        order 0 (I = b = 0, k > 0): x = τ/k,  θ̇_r = 0
        order −1 (I = b = k = 0): nothing to render

    Φ is stored as ``p00 p01 p10 p11`` (order 1: ``p00`` = a), Γ as ``g0 g1`` (order 1
    and 0: ``g0`` = g or 1/k); unused entries are 0. Shapes ``(G,)``.
    """

    order: npt.NDArray[np.int64]
    p00: Array
    p01: Array
    p10: Array
    p11: Array
    g0: Array
    g1: Array


def discretise_admittance(I: float | Array, b: float | Array, k: float | Array, T: float) -> AdmittanceZOH:
    """:class:`AdmittanceZOH` for I, b, k ≥ 0 (scalars or arrays of one shape) at the period T, s.

    The sequential controller takes element 0 of a one-point call; the batch takes
    the arrays. A coefficient that is not finite (an inertia too small for T) is
    returned as it is: the caller decides (the sequential mode refuses it).
    Construction only: it allocates and calls scipy.
    """
    Ia = np.atleast_1d(np.asarray(I, dtype=float))
    ba = np.atleast_1d(np.asarray(b, dtype=float))
    ka = np.atleast_1d(np.asarray(k, dtype=float))
    n = Ia.shape[0]
    o2 = Ia > 0.0
    o1 = ~o2 & (ba > 0.0)
    o0 = ~o2 & ~o1 & (ka > 0.0)
    order = np.where(o2, 2, np.where(o1, 1, np.where(o0, 0, -1))).astype(np.int64)
    p00, p01, p10, p11, g0, g1 = (np.zeros(n) for _ in range(6))
    if o2.any():
        from scipy.linalg import expm

        idx = np.flatnonzero(o2)
        M = np.zeros((idx.size, 3, 3))
        M[:, 0, 1] = 1.0
        M[:, 1, 0] = -ka[idx] / Ia[idx]
        M[:, 1, 1] = -ba[idx] / Ia[idx]
        M[:, 1, 2] = 1.0 / Ia[idx]
        with np.errstate(all="ignore"):  # a tiny I overflows: not finite, the caller's to refuse
            E = expm(M * T)  # a stack of 3×3: each matrix exactly as expm of it alone
        p00[idx], p01[idx] = E[:, 0, 0], E[:, 0, 1]
        p10[idx], p11[idx] = E[:, 1, 0], E[:, 1, 1]
        g0[idx], g1[idx] = E[:, 0, 2], E[:, 1, 2]
    for i in np.flatnonzero(o1):  # math.exp per point: the float the sequential mode always had
        kk, bb = float(ka[i]), float(ba[i])
        a = math.exp(-kk / bb * T)
        p00[i] = a
        g0[i] = (1.0 - a) / kk if kk > 0.0 else T / bb
    idx0 = np.flatnonzero(o0)
    g0[idx0] = 1.0 / ka[idx0]
    return AdmittanceZOH(order, p00, p01, p10, p11, g0, g1)


def zoh2_position(x: V, v: V, tau: V, p00: V, p01: V, g0: V) -> V:
    """Order 2: x⁺ = Φ₀₀·x + Φ₀₁·θ̇_r + Γ₀·τ, rad."""
    return p00 * x + p01 * v + g0 * tau


def zoh2_velocity(x: V, v: V, tau: V, p10: V, p11: V, g1: V) -> V:
    """Order 2: θ̇_r⁺ = Φ₁₀·x + Φ₁₁·θ̇_r + Γ₁·τ, rad/s (x is the state before the step)."""
    return p10 * x + p11 * v + g1 * tau


def zoh1_position(x: V, tau: V, p00: V, g0: V) -> V:
    """Order 1: x⁺ = a·x + g·τ, rad."""
    return p00 * x + g0 * tau


def first_order_velocity(x: V, tau: V, k: V, b: V) -> V:
    """Order 1: θ̇_r = (τ − k·x)/b, rad/s, with x the new state (b·θ̇_r + k·x = τ)."""
    return (tau - k * x) / b


def static_position(tau: V, g0: V) -> V:
    """Order 0: x = τ/k (``g0`` = 1/k), rad."""
    return g0 * tau


def deadband(x: V, width: float) -> V:
    """The measured torque less a dead band of ±``width`` N·m: x − w where x > w, x + w where
    x < −w, else 0 (continuous: no step at the band's edge). The admittance's input: torque
    below the transducer's noise is no torque (a free knob is not pushed around by noise).
    NaN stays NaN on arrays and becomes 0 on a float (callers pass a NaN-free x)."""
    if type(x) is np.ndarray:
        return cast("V", np.where(x > width, x - width, np.where(x < -width, x + width, 0.0)))
    return x - width if x > width else x + width if x < -width else 0.0  # type: ignore[return-value]


def pd(kp: float, kd: float, theta_ref: V, theta: V, omega_ref: V, omega: V) -> V:
    """The admittance's position loop: τ_knob = K_p·(θ_r − θ̂) + K_d·(θ̇_r − θ̂̇), N·m.

    K_p in N·m/rad, K_d in N·m·s/rad."""
    return kp * (theta_ref - theta) + kd * (omega_ref - omega)
