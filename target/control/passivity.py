"""Passivity observer and controller (Hannaford and Ryu 2002), on top of any mode.

The observer (PO) integrates the energy that flows *into* the device through
one port; a passive device never gives back more than it received, so that
energy stays ≥ 0. The controller (PC) adds just enough damping to bring it
back when it does not.

**What is measured.** Both ports pair a torque with the knob's displacement
over one period, from the encoder:

    Δθ(n) = Δ·(c(n) − c(n−1))              [rad]   (Δ = 2π/counts per rev)

The torque the loop wrote at tick n−1 is held (zero-order hold) over
[t(n−1), t(n)], so Δθ(n) is exactly the displacement during which that torque
acted, and the work it did is τ·Δθ(n) up to one count of quantisation: no
velocity estimate, and so none of the rendering estimator's lag, enters the
observer. (An observer that integrates τ_knob·ω̂ with the estimate ω̂ the
rendering uses cannot see the estimator's lag: a damper τ = −b·ω̂ gives
−τ·ω̂ = b·ω̂² ≥ 0 whatever the lag, while the true port is active.)

``port = "motor"`` (the default), the port between the rendering and the
mechanism, with τ_out the knob torque the safety layer wrote::

    E(n) = E(n−1) − τ_out(n−1)·Δθ(n)                                [J]

E ≥ 0 says the controller (estimator, virtual environment, ZOH) is passive
as a map from the knob's motion to the motor torque; with the passive
mechanism and a passive operator the loop is then stable. It needs no
transducer and holds with the knob released. It credits none of the
mechanism's own friction, so it is conservative.

``port = "transducer"``, the operator port, with τ_m = K_t·V the transducer's
*raw* reading (the torque the operator puts into the shaft, positive
towards +θ; raw because the Kalman-filtered τ_meas lags by ~15 ms, which
would shift the power's phase)::

    E(n) = E(n−1) + ½·(τ_m(n−1) + τ_m(n))·Δθ(n)                     [J]

the energy the operator put into the device behind the transducer (sprocket,
chain, motor, friction and the rendering): the mechanism's friction and
stored kinetic energy count in the device's favour, so this observer is less
conservative. Without an operator it sees nothing to observe: with the knob
released, τ_m is only the knob's inertia torque (the observer sees the
knob's kinetic energy leave the device, so it still damps a free
oscillation, but through a port that carries no operator power), and with
the transducer absent or disconnected (τ_m NaN or noise) the operator port
is unobservable: a NaN reading is integrated as zero power. Use the motor
port then.

**Controller.** With the port velocity of the last period v(n) = Δθ(n)/T
(the encoder's mean velocity over it: half a period of lag, far less than the
rendering estimator's) and the energy the next period is predicted to end
with,

    motor:       Ê = E(n) − τ(n)·Δθ(n)   (the command about to be written, if
                                          the knob moves as it just did)
    transducer:  Ê = E(n)                (the operator's next torque is unknown)

the PC adds, when Ê < 0 and v(n) ≠ 0,

    α(n) = min(−Ê/(T·v(n)²), α_max)     [N·m·s/rad]
    τ(n) ← τ(n) − α(n)·v(n)             [N·m]

which would dissipate the deficit in one period.

**Energy bound** (``passivity.energy_bound`` = E_b ≥ 0, J; 0 by default: the
controller above, bit for bit). A stiff spring on this encoder makes the motor
port's energy dip below zero on every count (one count is 4.4e-4 rad, and the
damping that takes it back within one period is an impulse of up to
α_max·Δθ/T): those impulses cost stiffness. With E_b > 0 the controller
tolerates a bounded deficit and damps only what would take the energy below
−E_b::

    Ê < −E_b:   α(n) = min((−E_b − Ê)/(T·v(n)²), α_max),   τ(n) ← τ(n) − α(n)·v(n)

so the device gives back at most E_b joules more than it received through the
port (passive up to a bounded energy, the "reference energy" of time-domain
passivity): a free knob can be kicked to at most ω = √(2·E_b/J) by the
rendering before the controller damps (E_b = 10 mJ, J = 8.3e-4 kg·m²: about
5 rad/s). The observer credits
nothing itself: the damping torque is part of the written τ_out (motor port)
or of what the operator feels (transducer port), so its dissipation is
*measured* on the next ticks like any other torque's. Energy E (J) and the
added damping α (N·m·s/rad) are kept for telemetry.
"""

from __future__ import annotations

from hapticbox.common.errors import ParameterError
from hapticbox.target.control.laws import anyof, minimum, nan_to_zero, where, zeros_like

#: the ports the observer can watch (``passivity.port``)
PORTS = ("motor", "transducer")


class PassivityController:
    """The observer and controller above, for one device (floats) or G grid points (arrays).

    As :class:`~hapticbox.target.estimation.kalman_fast.PlainCore`, the same code runs
    on Python floats in the real-time loop and, in the batch loop
    (:mod:`hapticbox.target.batch.loop`), with ``count``, ``tau_knob``,
    ``tau_meas_raw`` and what :meth:`written` is told being arrays of shape ``(G,)``
    (``energy``, ``alpha`` then become arrays too): the per-value choices go through
    :mod:`hapticbox.target.control.laws`' elementwise primitives, so each point
    computes exactly what the tick computes.
    """

    __slots__ = (
        "T",
        "_count",
        "_meas",
        "_motor",
        "_started",
        "_tau_out",
        "alpha",
        "alpha_max",
        "bound",
        "energy",
        "port",
        "step",
    )

    def __init__(
        self, period: float, max_damping: float, step: float, port: str = "motor", energy_bound: float = 0.0
    ) -> None:
        if port not in PORTS:
            raise ParameterError([("passivity.port", f"{port!r}: one of {', '.join(PORTS)}")])
        if not (energy_bound >= 0.0 and energy_bound < float("inf")):  # NaN fails too
            raise ParameterError(
                [("passivity.energy_bound", f"{energy_bound!r}: must be a finite number of joules ≥ 0")]
            )
        self.bound = energy_bound  # E_b, J
        self.T = period
        self.alpha_max = max_damping
        self.step = step  # Δ, rad/count
        self.port = port
        self._motor = port == "motor"
        self.reset()

    def reset(self) -> None:
        self.energy = 0.0  # E, J
        self.alpha = 0.0  # added damping, N·m·s/rad
        self._started = False  # False: no tick yet, c(n−1) unknown
        self._count = 0.0  # c(n−1)
        self._tau_out = 0.0  # τ_out(n−1), N·m
        self._meas = 0.0  # τ_m(n−1), N·m

    def apply(self, tau_knob: float, count: float, tau_meas_raw: float) -> float:
        """Observe tick n's count (and raw transducer torque); return the knob torque after the PC, N·m."""
        prev = self._count
        self._count = count
        # Δθ(n), rad; on the first tick (c − c)·Δ: a zero of count's kind (a float, or zeros)
        d = (count - prev) * self.step if self._started else (count - count) * self.step
        self._started = True
        e = self.energy
        if self._motor:
            e = e - self._tau_out * d
            e_next = e - tau_knob * d
        else:
            m = nan_to_zero(tau_meas_raw)
            e = e + 0.5 * (self._meas + m) * d
            self._meas = m
            e_next = e
        self.energy = e
        # the deficit beyond the bound, −(Ê + E_b) (E_b = 0: −Ê exactly, since Ê + 0.0 is Ê for Ê < 0)
        e_next = e_next + self.bound
        need = (e_next < 0.0) & (d != 0.0)  # Ê < −E_b and v(n) ≠ 0 (`&`: elementwise on arrays)
        if anyof(need):
            T = self.T
            v = where(need, d, 1.0) / T  # v(n) = Δθ(n)/T where needed (1/T elsewhere, unused)
            alpha = where(need, minimum(-e_next / (T * v * v), self.alpha_max), 0.0)
            tau_knob = where(need, tau_knob - alpha * v, tau_knob)
        else:
            alpha = zeros_like(need)
        self.alpha = alpha
        return tau_knob

    def apply1(self, tau_knob: float, count: float, tau_meas_raw: float) -> float:
        """:meth:`apply` for one device on floats (the tick): the same expressions in the same
        order, bit for bit, as plain ``if``s instead of the elementwise primitives."""
        prev = self._count
        self._count = count
        d = (count - prev) * self.step if self._started else (count - count) * self.step
        self._started = True
        e = self.energy
        if self._motor:
            e = e - self._tau_out * d
            e_next = e - tau_knob * d
        else:
            m = tau_meas_raw if tau_meas_raw == tau_meas_raw else 0.0  # nan_to_zero
            e = e + 0.5 * (self._meas + m) * d
            self._meas = m
            e_next = e
        self.energy = e
        e_next = e_next + self.bound  # Ê + E_b
        if e_next < 0.0 and d != 0.0:  # Ê < −E_b and v(n) ≠ 0
            T = self.T
            v = d / T
            a = -e_next / (T * v * v)
            alpha = self.alpha_max if a > self.alpha_max else a  # minimum(a, α_max)
            tau_knob = tau_knob - alpha * v
        else:
            alpha = 0.0
        self.alpha = alpha
        return tau_knob

    def written(self, tau_out: float) -> None:
        """The knob torque the safety layer wrote on this tick, N·m (held until the next)."""
        self._tau_out = tau_out
