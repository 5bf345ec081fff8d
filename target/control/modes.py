"""The control modes: open-loop impedance, impedance with force feedback, admittance.

Each mode is one :class:`Controller` subclass that declares what the rest of
the system needs to know of it (its registry name, one line of description,
its telemetry ``mode`` code, the settings it takes, whether the batch loop
has a vectorised version of it, whether it reads the acceleration estimate),
and implements ``update(estimate, tau_meas) -> knob torque`` (N·m, positive
towards +θ); none allocates per update. :mod:`hapticbox.target.control.registry`
lists the modes by name. See :mod:`hapticbox.target.control` for the sign
convention.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping
from typing import ClassVar

from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ControllerParams
from hapticbox.common.settings import Setting, SettingValue
from hapticbox.target.control import laws
from hapticbox.target.control.environment import Environment
from hapticbox.target.estimation.base import Estimate


class Controller(abc.ABC):
    """Base of every control mode: the last τ_ref and θ_ref are kept for telemetry.

    A mode declares (class attributes, read by the registry without building it):

    * ``name``: the registry name, the value of ``controller.mode`` in a set;
    * ``description``: one line for help texts;
    * ``code``: the telemetry ``mode`` channel's value (unique; the built-ins' are
      :data:`hapticbox.common.telemetry.MODE_CODES`);
    * ``settings``: the ``[controller.settings]`` it takes, checked with
      :func:`hapticbox.common.settings.resolve` and passed to the constructor as
      keyword arguments (a built-in's gains are ``[controller]`` fields instead, see
      ``gains`` and :meth:`from_params`);
    * ``gains``: the ``[controller]`` fields it reads (for help texts);
    * ``batch``: the batch loop (:mod:`hapticbox.target.batch`) has a vectorised
      version of it, so ``hbox zwidth`` and ``hbox stability`` can run it;
    * ``uses_acceleration``: it reads θ̈ from the estimate when the environment has
      inertia (I > 0), so an estimator that gives none is refused.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    code: ClassVar[int] = -1
    settings: ClassVar[tuple[Setting, ...]] = ()
    gains: ClassVar[tuple[str, ...]] = ()
    batch: ClassVar[bool] = False
    uses_acceleration: ClassVar[bool] = True

    def __init__(self, env: Environment, period: float) -> None:
        self.env = env
        self.period = period
        self.tau_ref = 0.0
        self.theta_ref = math.nan

    @classmethod
    def from_params(
        cls, p: ControllerParams, settings: Mapping[str, SettingValue], env: Environment, period: float
    ) -> Controller:
        """The controller for a set's ``[controller]``: ``settings`` are its checked
        ``[controller.settings]``, defaults filled in (by default: constructor keywords)."""
        return cls(env, period, **settings)

    def reset(self) -> None:
        self.tau_ref = 0.0

    def carry_over(self, previous: Controller) -> None:
        """A live deploy replaces ``previous`` by this controller at a tick boundary, without a
        START: keep whatever must not restart (nothing, by default; called on the real-time
        path: no allocation)."""
        return None

    @abc.abstractmethod
    def update(self, est: Estimate, tau_meas: float) -> float:
        """One tick: the knob torque to apply, N·m (positive towards +θ)."""

    def internals(self) -> dict[str, float]:
        return {"tau_ref": self.tau_ref, "theta_ref": self.theta_ref}


class OpenLoopImpedance(Controller):
    """Thesis 6.4.1: τ_ref = I·θ̈ + b·θ̇ + k·θ from the estimates (eq. 6.11); τ_knob = −τ_ref."""

    name = "impedance"
    description = "open-loop impedance: τ_knob = −(I·θ̈ + b·θ̇ + k·θ) from the estimates (thesis 6.4.1)"
    code = 0
    batch = True

    @classmethod
    def from_params(
        cls, p: ControllerParams, settings: Mapping[str, SettingValue], env: Environment, period: float
    ) -> Controller:
        return cls(env, period)

    def update(self, est: Estimate, tau_meas: float) -> float:
        self.tau_ref = self.env.reference(est.position, est.velocity, est.acceleration)
        return laws.impedance(self.tau_ref)


class ForceFeedbackImpedance(Controller):
    """Thesis 6.4.2: τ_cmd = τ_ref + K_p·(τ_ref − τ_meas), τ_knob = −τ_cmd.

    ``τ_meas`` is the filtered transducer torque (the operator's torque into
    the shaft, positive towards +θ). With the knob's dynamics
    J·θ̈ = τ_knob + τ_meas, this gives ``J/(1 + K_p)·θ̈ = τ_meas − τ_ref``:
    the environment is rendered exactly and the device's own inertia (and
    friction) is divided by 1 + K_p. K_p > 0 is the textbook force loop that
    hides the device; the thesis' K_p = −0.2 makes it feel 1.25× heavier,
    which scales the loop gain of the rendered impedance by 0.8: consistent
    with the ×1.25 higher b and I limits the thesis measured (1.5 → 2,
    0.0045 → 0.005).
    """

    name = "impedance-ff"
    description = "impedance with force feedback: τ_cmd = τ_ref + K_p·(τ_ref − τ_meas) (thesis 6.4.2)"
    code = 1
    gains = ("kp_force",)
    batch = True

    @classmethod
    def from_params(
        cls, p: ControllerParams, settings: Mapping[str, SettingValue], env: Environment, period: float
    ) -> Controller:
        return cls(env, period, p.kp_force)

    def __init__(self, env: Environment, period: float, kp: float) -> None:
        super().__init__(env, period)
        self.kp = kp

    def update(self, est: Estimate, tau_meas: float) -> float:
        ref = self.env.reference(est.position, est.velocity, est.acceleration)
        self.tau_ref = ref
        return laws.force_feedback(ref, tau_meas, self.kp)


class Admittance(Controller):
    """Thesis 6.4.3: the measured torque drives I·θ̈_r + b·θ̇_r + k·(θ_r − θ₀) = τ_meas
    (eq. 6.12); a PD loop makes the knob follow, τ_knob = K_p·(θ_r − θ̂) + K_d·(θ̇_r − θ̂̇).

    The virtual dynamics are discretised exactly for a zero-order-held τ
    (x⁺ = Φ·x + Γ·τ, Φ = e^{AT}, Γ = ∫₀ᵀ e^{As} ds·B), stable for any I, b,
    k ≥ 0 and any period. With I = 0 the first-order b·θ̇_r + k·θ_r = τ is used
    (also exact, with θ̇_r = (τ − k·θ_r)/b); with I = b = 0, the static
    θ_r = θ₀ + τ/k with θ̇_r = 0. θ̇_r always comes from the model, never from
    differencing the (noisy) measured torque. In a steady state the PD leaves
    the error τ/K_p, so the knob feels k in series with K_p:
    1/k_felt = 1/k + 1/K_p.

    ``controller.admittance_deadband`` = w (N·m, 0: none) feeds the model τ_meas less
    a dead band, τ − w·sign(τ) for |τ| > w, else 0 (:func:`laws.deadband`). On a released
    knob the transducer reads only its noise (0.02 N·m rms raw) and the knob's own inertial
    torque, and a light environment renders that noise as motion (a damper b = 0.05 turns
    5 mN·m into 0.1 rad/s): the band keeps a free knob still. The operator feels it as a
    breakaway torque of w. It is not friction: the band acts on the torque, not the velocity,
    so it is not passive at the operator's port (a push past w sets the virtual mass moving,
    and a light push back within the band no longer brakes it: the device returns energy it
    was not given). With the band on, use the passivity controller (``passivity.enabled``) for a
    passivity claim; without it the band makes none.
    """

    name = "admittance"
    description = "admittance: τ_meas drives the virtual dynamics, a PD makes the knob follow (thesis 6.4.3)"
    code = 2
    gains = ("position_kp", "position_kd", "admittance_deadband")
    batch = True
    uses_acceleration = False  # θ̈_r comes from the model, never from the estimator

    @classmethod
    def from_params(
        cls, p: ControllerParams, settings: Mapping[str, SettingValue], env: Environment, period: float
    ) -> Controller:
        return cls(env, period, p.position_kp, p.position_kd, p.admittance_deadband)

    def __init__(self, env: Environment, period: float, kp: float, kd: float, deadband: float = 0.0) -> None:
        super().__init__(env, period)
        if not (deadband >= 0.0 and math.isfinite(deadband)):
            raise ParameterError(
                [("controller.admittance_deadband", f"{deadband!r}: must be a finite torque ≥ 0 N·m")]
            )
        self.deadband = deadband  # N·m
        if not env.linear:
            raise ParameterError(
                [("environment.kind", f"{env.kind!r} is not linear: admittance renders disk or rack")]
            )
        I, b, k = env.I, env.b, env.k
        if I == 0.0 and b == 0.0 and k == 0.0:
            raise ParameterError([("environment", "admittance needs inertia, damping or stiffness > 0")])
        self.kp, self.kd = kp, kd
        T = period
        zoh = laws.discretise_admittance(I, b, k, T)  # construction only, never per tick
        self._phi = (float(zoh.p00[0]), float(zoh.p01[0]), float(zoh.p10[0]), float(zoh.p11[0]))
        self._gam = (float(zoh.g0[0]), float(zoh.g1[0]))
        self._order = int(zoh.order[0])  # 2: I > 0; 1: I = 0, b > 0; 0: the static spring
        if not all(math.isfinite(c) for c in (*self._phi, *self._gam)):
            raise ParameterError(
                [
                    (
                        "environment",
                        f"I {I:g}, b {b:g}, k {k:g}: the admittance model cannot be discretised at "
                        f"T = {T:g} s (not finite); an inertia this small is no inertia: use 0",
                    )
                ]
            )
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._x = 0.0  # θ_r − θ₀, rad
        self._v = 0.0  # θ̇_r, rad/s
        self.theta_ref = self.env.rest
        self._fresh = True  # the first update starts the reference where the knob is

    def update(self, est: Estimate, tau_meas: float) -> float:
        if self._fresh:
            # bumpless start: θ_r(0) = θ̂, θ̇_r(0) = 0, not the rest angle (a reference
            # away from the knob would make the position controller jump by kp·(θ₀ − θ̂))
            self._fresh = False
            pos = est.position
            self._x = laws.where(pos == pos, pos - self.env.rest, self._x)
        tau = laws.nan_to_zero(tau_meas)
        if self.deadband > 0.0:  # torque within the transducer's noise is no torque
            tau = laws.deadband(tau, self.deadband)
        p00, p01, p10, p11 = self._phi
        g0, g1 = self._gam
        x, v = self._x, self._v
        if self._order == 2:
            x, v = laws.zoh2_position(x, v, tau, p00, p01, g0), laws.zoh2_velocity(x, v, tau, p10, p11, g1)
        elif self._order == 1:  # θ̇_r from the model itself: (τ − k·x)/b, never a noisy difference
            x = laws.zoh1_position(x, tau, p00, g0)
            v = laws.first_order_velocity(x, tau, self.env.k, self.env.b)
        else:  # static spring: no velocity reference
            x = laws.static_position(tau, g0)
            v = 0.0
        self._x, self._v = x, v
        self.theta_ref = self.env.rest + x
        self.tau_ref = tau
        return laws.pd(self.kp, self.kd, self.theta_ref, est.position, v, est.velocity)

    def internals(self) -> dict[str, float]:
        return {"tau_ref": self.tau_ref, "theta_ref": self.theta_ref, "omega_ref": self._v}
