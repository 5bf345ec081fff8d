"""Passivity observer and controller (Hannaford and Ryu 2002), on top of any mode.

The observer integrates the energy that flows *into* the device port from
the operator, with the knob torque τ_knob the device applies and the knob
velocity θ̇::

    E(n) = −T·Σ_{j≤n} τ_knob(j)·θ̇(j)           [J]

A passive rendering never gives back more than it received, so E ≥ 0. When
a tick would make E negative, the controller adds just enough damping::

    α(n) = −E(n)/(T·θ̇(n)²),  capped at α_max,   τ_knob ← τ_knob − α·θ̇

and credits the energy it dissipated, E(n) += T·α·θ̇². Energy (J) and the
damping (N·m·s/rad) are kept for telemetry. θ̇ is the estimate: the device
has no other.
"""

from __future__ import annotations


class PassivityController:
    __slots__ = ("T", "alpha", "alpha_max", "energy")

    def __init__(self, period: float, max_damping: float) -> None:
        self.T = period
        self.alpha_max = max_damping
        self.reset()

    def reset(self) -> None:
        self.energy = 0.0  # E, J
        self.alpha = 0.0  # added damping, N·m·s/rad

    def apply(self, tau_knob: float, omega: float) -> float:
        """The knob torque after the PC, N·m."""
        T = self.T
        e = self.energy - T * tau_knob * omega
        alpha = 0.0
        w2 = omega * omega
        if e < 0.0 and w2 > 0.0:
            alpha = -e / (T * w2)
            if alpha > self.alpha_max:
                alpha = self.alpha_max
            tau_knob -= alpha * omega
            e += T * alpha * w2
        self.energy = e
        self.alpha = alpha
        return tau_knob
