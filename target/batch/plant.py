"""The Haptic Box's physics over G grid points at once: :func:`hapticbox.target.device.plant.step` in numpy.

Every per-point quantity is an array of shape ``(G,)``; the physics, the
integrator and the sub-steps are those of the sequential step (see
:mod:`hapticbox.target.device.plant`): the same groups of rigidly joined
bodies and compliant links, velocity Verlet (kick–drift–kick) at
:func:`~hapticbox.target.device.plant.substeps_for` sub-steps per tick, the
Karnopp-style Coulomb impulse (``np.where`` instead of ``if``), the amplifier
(DAC, current command K_av·u, peak current with I²t fold-back, bus voltage,
first-order lag), the encoder count ⌊θ_rotor·c/2π + φ⌋ and the transducer
(the knob's torque into the shaft, /K_t, noise, ADC).

Documented equivalences (not bit-identical, equal up to rounding):

* With breakaway = Coulomb friction (``stiction_ratio = 1``, the default) the
  two branches of the friction kick are one soft threshold,
  ``v⁺ = sign(v̂)·max(|v̂| − h·f_c/J, 0)`` with ``v̂ = v + h·F/J``: from rest,
  ``|F| ≤ f_c`` ⇔ ``|v̂| ≤ h·f_c/J``. Otherwise the two branches are kept.
* The current limits are evaluated only when they can bind: when the largest
  current the DAC can command, |K_av|·u_max, is within the continuous current
  (so I²t never accrues: it stays exactly 0) and the bus voltage leaves room
  for it at the tick's largest rotor speed, the current command is the
  reference exactly, which is what the clip would return.
* Transducer noise comes from the same counter-based generator
  (:mod:`hapticbox.target.device.noise`): one seed per batch, so every point
  sees the noise the sequential simulator with that seed sees.

**Edge time stamps** (``edges=True``, for the edge-timestamp estimators
``kf_edge`` and ``edge_fit``): as the sequential step does, after every sub-step
whose drift moved a point's rotor count, the crossed boundary's time on that
sub-step's quadratic, floored to the counter clock
(:func:`hapticbox.target.device.plant.edge_tick`, called per point that crossed, so
the arithmetic is the sequential step's own): ``edge_ticks`` (−1 before the first
edge) and ``edge_count`` (the count just after it) per point. Off by default: it
costs a comparison per sub-step and a Python call per edge.

The intended angle may differ per point (a
:class:`~hapticbox.target.batch.script.ScriptSet`: θ_i, ω_i arrays), with one grasp
schedule for the batch.

Not carried over (the Z-width sweeps need none of them): the monitor encoder,
scheduled and injected faults (refused), and a grasp schedule per point (one per
batch; the hand's inertia, damping and stiffness and its intended angle are per point).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import SimParams
from hapticbox.target.device import noise
from hapticbox.target.device.plant import PlantModel, edge_tick, substeps_for

Array = npt.NDArray[np.float64]
#: the hand's intent at t: θ_i (rad) and ω_i (rad/s), scalars or one per point, and the grasp
Intent = tuple[float | Array, float | Array, bool]
Script = Callable[[float], Intent]


def _same(a: Intent, b: Intent) -> bool:
    """The two intents are equal (identity first: a ScriptSet returns the same tuple again)."""
    if a is b:
        return True
    if a[2] != b[2]:
        return False
    return bool(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]))


_NOISE_TRANSDUCER = 1  # as plant._NOISE_TRANSDUCER


def _as_array(v: float | Array, n: int) -> Array:
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"expected a scalar or shape ({n},), got {a.shape}")
    return a.astype(float, copy=True)


class BatchPlant:
    """G simulated Haptic Boxes sharing a plant and an operator script.

    ``hand_inertia``, ``grasp_damping`` and ``grasp_stiffness`` may be arrays
    (one hand per point); everything else comes from ``sim``. ``script`` gives
    ``(θ_i, ω_i, grasped)`` at t for every point (default: the one ``sim``
    names). State after :meth:`step`: ``x``, ``v`` (per group), ``current``,
    ``count``, ``transducer_v``, ``alpha`` (knob), ``omega_knob``,
    ``theta_knob``, ``tau_hand`` and ``t``.
    """

    def __init__(
        self,
        sim: SimParams,
        n: int,
        period: float,
        *,
        script: Script | None = None,
        hand_inertia: float | Array | None = None,
        grasp_damping: float | Array | None = None,
        grasp_stiffness: float | Array | None = None,
        edges: bool = False,
    ) -> None:
        if sim.faults:
            raise ParameterError([("sim.faults", "must be empty: the batch plant runs no scheduled faults")])
        m = PlantModel(sim)
        self.model = m
        self.n = n
        self.edges = edges
        self.dt = period
        self.n_sub = substeps_for(m, period)
        self.h = period / self.n_sub
        self.script: Script = script if script is not None else m.script
        op = sim.operator
        self.hand_J = _as_array(op.hand_inertia if hand_inertia is None else hand_inertia, n)
        self.grasp_b = _as_array(op.grasp_damping if grasp_damping is None else grasp_damping, n)
        self.grasp_k = _as_array(op.grasp_stiffness if grasp_stiffness is None else grasp_stiffness, n)
        G = m.n_groups
        gk = m.g_knob
        self.J_free = [np.full(n, m.J[g]) for g in range(G)]
        self.J_grasp = [self.J_free[g] + (self.hand_J if g == gk else 0.0) for g in range(G)]
        h = self.h
        hh = 0.5 * h
        # per-group half-kick factors for both grasp states: h/2·1/J and the Coulomb jump h/2·f_c/J
        self._soft = [m.fs[g] == m.fc[g] for g in range(G)]
        self._kick: dict[bool, list[tuple[Array, Array]]] = {
            g_state: [(hh / Jg, hh * m.fc[g] / Jg) for g, Jg in enumerate(J)]
            for g_state, J in ((False, self.J_free), (True, self.J_grasp))
        }
        self.front_J = m.knob_front_inertia
        # the current limits can bind only above this rotor speed (see module doc)
        i_max_ref = abs(m.amp_gain) * m.ref_limit
        self._limits_idle = i_max_ref <= m.i_cont
        self._v_safe = (m.V_bus - m.R * i_max_ref) / m.back_emf if m.back_emf > 0 else math.inf
        self.decay = math.exp(-h / m.lag) if m.lag > 0.0 else 0.0
        self._dec = [self.decay ** (j + 1) for j in range(self.n_sub)]  # current lag after j + 1 sub-steps
        # the fast path: a rigid plant (one group) with breakaway = Coulomb friction (see _step_rigid)
        self._rigid = G == 1 and self._soft[0] and m.lag > 0.0
        self._uniform_hand = all(
            float(a.min()) == float(a.max()) for a in (self.hand_J, self.grasp_b, self.grasp_k)
        )
        self._rigid_coef: dict[bool, tuple[float | Array, ...]] = {}
        if self._rigid:
            for g_state in (False, True):
                J = self.J_grasp[0] if g_state else self.J_free[0]
                Kg = self.grasp_k if g_state else np.zeros(n)
                Bg = self.grasp_b if g_state else np.zeros(n)
                a = hh / J
                coef: tuple[Any, ...] = (a, 1.0 - a * (m.visc[0] + Bg), a * Kg, a * Bg, hh * m.fc[0] / J)
                if self._uniform_hand:
                    coef = tuple(float(np.asarray(c).ravel()[0]) for c in coef)
                self._rigid_coef[g_state] = coef
        self.reset()

    def reset(self) -> None:
        m = self.model
        n = self.n
        G = m.n_groups
        self.k = 0
        self.t = 0.0
        self.x = [np.zeros(n) for _ in range(G)]
        self.v = [np.zeros(n) for _ in range(G)]
        self.current = np.zeros(n)
        self.i2t = np.zeros(n)
        _, _, g0 = self.script(0.0)
        self.grasped = g0
        self.count = np.full(n, float(math.floor(m.phase)))
        self._raw = self.count.copy()  # the rotor count after the last sub-step
        self.edge_ticks = np.full(n, -1, dtype=np.int64)
        self.edge_count = self.count.astype(np.int64)
        self.transducer_v = np.zeros(n)
        self.alpha = np.zeros(n)
        self.tau_hand = np.zeros(n)
        self.tau_transducer = np.zeros(n)

    @property
    def theta_knob(self) -> Array:
        return self.x[self.model.g_knob]

    @property
    def omega_knob(self) -> Array:
        return self.v[self.model.g_knob]

    # --- one tick ------------------------------------------------------------------
    def step(self, reference: Array, enable: Array) -> None:
        """Advance every point by one period under ``reference`` [V] (held) and ``enable`` (bool)."""
        m = self.model
        n_sub = self.n_sub
        h = self.h
        dt = self.dt
        t0 = self.t
        k1 = self.k + 1
        t1 = k1 * dt if abs(k1 * dt - (t0 + dt)) < 1e-9 else t0 + dt
        # DAC: clip and quantize the held reference (round half to even, as Python's round)
        code = np.round(np.clip(reference, -m.ref_limit, m.ref_limit) / m.dac_lsb)
        np.clip(code, -m.dac_code_max - 1, m.dac_code_max, out=code)
        i_ref = np.where(enable, m.amp_gain * code * m.dac_lsb, 0.0)
        decay = self.decay
        G = m.n_groups
        gk = m.g_knob
        x = self.x
        v = self.v
        i = self.current
        grasped = self.grasped
        kick = self._kick[grasped]
        # the limits cannot bind this tick: the command is the reference (module doc)
        fast_amp = self._limits_idle and float(np.max(np.abs(v[0]))) < self._v_safe * 0.999
        if fast_amp and self._rigid:
            times = [t0 + j * h for j in range(n_sub)]
            at_start = [self.script(ts) for ts in times]
            at_end = [self.script(ts + h) for ts in times]
            if all(sc[2] == grasped for sc in at_start):
                self._step_rigid(i_ref, at_start, at_end)
                self._finish(k1, t1)
                return
        tau_h = self.tau_hand
        v_prev_knob = v[gk]
        tpa = m.torque_per_amp
        links = m.links

        def forces(x: list[Array], v: list[Array], t: float, i: Array) -> tuple[list[Array], Array | None]:
            F = [v[g] * (-m.visc[g]) if m.visc[g] != 0.0 else np.zeros(self.n) for g in range(G)]
            F[0] += tpa * i
            th = None
            if grasped:
                th_i, om_i, _ = self.script(t)
                th = self.grasp_k * (th_i - x[gk]) + self.grasp_b * (om_i - v[gk])
                F[gk] += th
            for p, q, kk, cc in links:
                tl = kk * (x[p] - x[q]) + cc * (v[p] - v[q])
                F[p] -= tl
                F[q] += tl
            return F, th

        def kick_(v: list[Array], F: list[Array]) -> list[Array]:
            out = []
            for g in range(G):
                a, jmp = kick[g]
                vn = v[g] + F[g] * a
                if m.fc[g] == 0.0:
                    out.append(vn)
                elif self._soft[g]:
                    mag = np.abs(vn)
                    mag -= jmp
                    np.maximum(mag, 0.0, out=mag)
                    out.append(np.copysign(mag, vn))
                else:  # the two branches of plant.step
                    hh = 0.5 * h
                    Fg = F[g]
                    Jg = (self.J_grasp if grasped else self.J_free)[g]
                    from_rest = np.where(
                        np.abs(Fg) <= m.fs[g], 0.0, hh * (Fg - np.copysign(m.fc[g], Fg)) / Jg
                    )
                    moving = np.where(np.abs(vn) <= jmp, 0.0, vn - np.copysign(jmp, vn))
                    out.append(np.where(v[g] == 0.0, from_rest, moving))
            return out

        for j in range(n_sub):
            ts = t0 + j * h
            _, om_i, g_now = self.script(ts)
            if g_now != grasped:  # grasp (perfectly inelastic) or release
                if g_now:
                    v[gk] = (m.J[gk] * v[gk] + self.hand_J * om_i) / self.J_grasp[gk]
                grasped = g_now
                kick = self._kick[grasped]
            if fast_amp:
                i_cmd = i_ref
            else:
                i_lim = np.where(self.i2t >= m.i2t_budget, m.i_cont, m.i_peak)
                emf = m.back_emf * v[0]
                lo = np.maximum(np.maximum(i_ref, -i_lim), (-m.V_bus - emf) / m.R)
                i_cmd = np.minimum(np.minimum(lo, i_lim), (m.V_bus - emf) / m.R)
            i_new = i_cmd + (i - i_cmd) * decay
            if decay == 0.0:
                i = i_new
            F0, _ = forces(x, v, ts, i)
            vh = kick_(v, F0)
            x_new = [x[g] + h * vh[g] for g in range(G)]
            if self.edges:
                self._edge(x[0], v[0], x_new[0], ts)
            F1, th = forces(x_new, vh, ts + h, i_new)
            if th is not None:
                tau_h = th
            v_new = kick_(vh, F1)
            if not fast_amp:
                self.i2t = np.maximum(0.0, self.i2t + (i_new * i_new - m.i_cont * m.i_cont) * h)
            v_prev_knob = v[gk]
            x, v, i = x_new, v_new, i_new
        self.grasped = grasped
        self.x, self.v, self.current = x, v, i
        self.alpha = (v[gk] - v_prev_knob) / h
        if not grasped:
            tau_h = np.zeros(self.n)
        self.tau_hand = tau_h
        self._finish(k1, t1)

    def _step_rigid(
        self,
        i_ref: Array,
        at_start: list[Intent],
        at_end: list[Intent],
    ) -> None:
        """The sub-steps of a rigid plant with no grasp change and no binding current limit.

        The same velocity Verlet as the general path, rearranged: with
        ``F = P(x, t, i) − D·v`` (P the motor, the hand's spring and its ω_i
        term; D viscous plus grasp damping) a half kick is
        ``v̂ = v·(1 − a·D) + a·P`` with a = (h/2)/J, and the Coulomb impulse
        ``v⁺ = v̂ − clip(v̂, −j, j)`` with j = (h/2)·f_c/J. a·P at the end of one
        sub-step is the force at the start of the next (same x, i and t), so it
        is formed once. The current follows the lag in closed form,
        ``i_j = i* + (i₀ − i*)·e^{−jh/τ}``.
        """
        m = self.model
        h = self.h
        a, E, aK, aB, jmp = self._rigid_coef[self.grasped]
        tpa = m.torque_per_amp
        x = self.x[0]
        v = self.v[0]
        i0 = self.current
        aA = (a * tpa) * i_ref
        aDm = (a * tpa) * (i0 - i_ref)
        lo = -jmp
        Kg, Bg = (self.grasp_k, self.grasp_b) if self.grasped else (0.0, 0.0)

        def scaled_force(x: Array, sc: Intent, dec: float) -> Array:
            q: Array = aA + aDm * dec
            if self.grasped:
                q += aK * sc[0] + aB * sc[1]
                q -= aK * x
            return q

        Q = scaled_force(x, at_start[0], 1.0)
        vh = v
        v_prev = v
        dec = self._dec
        n_sub = self.n_sub
        edges = self.edges
        t0 = self.t
        for j in range(n_sub):
            if j > 0 and not _same(at_start[j], at_end[j - 1]):
                Q = scaled_force(x, at_start[j], dec[j - 1])
            vn = v * E
            vn += Q
            vh = vn - np.clip(vn, lo, jmp)
            x_old = x
            x = x + h * vh
            if edges:
                self._edge(x_old, v, x, t0 + j * h)
            Q = scaled_force(x, at_end[j], dec[j])
            vn = vh * E
            vn += Q
            v_prev = v
            v = vn - np.clip(vn, lo, jmp)
        th_i, om_i, _ = at_end[-1]
        self.x = [x]
        self.v = [v]
        self.current = i_ref + (i0 - i_ref) * dec[-1]
        self.alpha = (v - v_prev) / h
        if self.grasped:
            self.tau_hand = Kg * (th_i - x) + Bg * (om_i - vh)
        else:
            self.tau_hand = np.zeros(self.n)

    def _edge(self, x0: Array, v0: Array, x1: Array, ts: float) -> None:
        """Edge time stamps of one sub-step from (x0, v0) to x1 at ``ts`` (module doc)."""
        m = self.model
        raw1 = np.floor(x1 * m.enc_scale + m.phase)
        moved = np.flatnonzero(raw1 != self._raw)
        if moved.size:
            raw0 = self._raw
            h = self.h
            for p in moved.tolist():
                r1 = int(raw1[p])
                self.edge_ticks[p] = edge_tick(
                    m, float(x0[p]), float(v0[p]), float(x1[p]), h, ts, r1, int(raw0[p])
                )
                self.edge_count[p] = r1
            self._raw = raw1

    def _finish(self, k1: int, t1: float) -> None:
        m = self.model
        x, v = self.x, self.v
        links = m.links
        grasped = self.grasped
        tau_h = self.tau_hand
        # transducer: the torque the knob puts into the shaft, + noise, through the ADC
        if m.transducer_link:
            p_, q_, kk, cc = links[-1]
            tau_t = kk * (x[q_] - x[p_]) + cc * (v[q_] - v[p_])
        else:
            J_front = self.front_J + (self.hand_J if grasped else 0.0)
            tau_t = tau_h - J_front * self.alpha
        self.tau_transducer = tau_t
        volts = tau_t / m.K_t
        if m.transducer_noise > 0.0:
            volts = volts + m.transducer_noise * noise.gauss(m.seed, k1, _NOISE_TRANSDUCER)
        adc = np.clip(np.round(volts / m.adc_lsb), -m.adc_code_max - 1, m.adc_code_max)
        self.transducer_v = adc * m.adc_lsb
        self.count = np.floor(x[0] * m.enc_scale + m.phase)
        self.k = k1
        self.t = t1
