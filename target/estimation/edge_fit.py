"""Edge fit: a polynomial least-squares fit to the latest time-stamped encoder edges.

Each exact edge (see :mod:`~hapticbox.target.estimation.edges`) is an exact
pair ``(t_i, θ_i)``: the knob was at the boundary θ_i (rad) at the time stamp
t_i (s, 12.5 ns resolution at 80 MHz). The estimator keeps the last
``max_edges`` of them in a preallocated ring and, at every new edge, fits

    θ(t) ≈ θ_e + Δ·Σ_{k=0..m} c_k·x^k,    x = (t − t_e)/s,

by least squares (``t_e``, ``θ_e`` the latest edge, ``s`` the span of the
ring in s, ``Δ`` the encoder step in rad, ``m = min(order, n − 1)`` for ``n``
edges used). The window is adaptive (FOAW-like): starting from the newest
edges it grows towards the oldest while the fit's RMS residual stays
≤ ``tolerance`` counts, and never beyond ``window`` seconds (at least
``min_edges`` edges are kept whatever their age). At the sample time t the
estimate is the fit and its derivatives::

    θ̂ = θ_e + Δ·p(x),   ω̂ = Δ/s·p'(x)   [rad/s],   α̂ = Δ/s²·p''(x)   [rad/s²].

"No edge since t_e" is information, used on every tick:

* *cell*: the knob is still inside the count cell entered at t_e, so θ̂ is
  clamped to it; if the fit would have left the cell forwards, the knob is
  slower than the fit: ``ω̂`` is bounded so that, decelerating uniformly from
  the fit's velocity at the edge ``ω_e``, it covers less than one step since
  t_e (``d·ω̂ ≤ 2Δ/τ − d·ω_e``, ``τ = t − t_e``, ``d`` the edge's direction),
  and ``α̂ = (ω̂ − ω_e)/τ``;
* *stop*: when the fit (or that bound) reaches zero velocity without a new
  edge, the knob has stopped (a reversal needs zero velocity first, where
  friction holds it): the estimator goes to *rest*, with ω̂ = α̂ = 0 exactly
  and θ̂ held where the fit stopped, until the next edge;
* *timeout*: ``timeout`` seconds without an edge is rest in any case. This is
  the standstill rule: ω̂ and α̂ are exactly 0 at most ``timeout`` after the
  last edge, and stay 0 (no drift) until an edge arrives.

Leaving rest (the first edges after a stop, stop time t_s and rest position
θ_r, both from the fit that stopped): the first edge (t₁, θ₁) alone cannot
tell when the knob started; the estimator assumes uniform acceleration from
rest, ``α̂ = max(2|θ₁ − θ_r|/(t₁ − t_s)², α_b)``, ``ω̂(t₁) = √(2α̂|θ₁ − θ_r|)``,
``ω̂ = ω̂(t₁) + α̂·(t − t₁)`` (cell-bounded as above). The first term is the
smallest acceleration consistent with a start at or after t_s; α_b
(``learn_breakaway``, else 0) is the acceleration measured at the previous
start. Two edges give the uniform acceleration from rest at θ_r with the
start time t₀ solved (``√(|θ_i − θ_r|/Δ) = k·(t_i − t₀)``, α = 2Δk², two
equations; α_b is this α). From three edges on, while no more than
``anchor_edges`` edges have come since the rest and they span at most
``window``, the *start fit*: the knob left θ_r at rest at t₀, so

    θ(t) = θ_r + d·Δ·(a₂·τ² + a₃·τ³),    τ = t − t₀ ≥ 0,

(zero velocity at t₀; a₂, a₃ in counts/s², counts/s³) is fitted to all edges since
the rest by Gauss–Newton on (t₀, a₂, a₃), started from the previous t₀ (four
iterations, one 3×3 solve each). It is kept if its RMS residual is at most
2·``tolerance`` counts, else (and after ``anchor_edges`` edges) the polynomial fit,
which knows nothing of the rest and needs more edges to be as good. Before
the first edge after a stop nothing can be known of the motion (the knob
moves inside a count): the estimate stays exactly 0 — that blind interval
is the floor of any encoder-only estimator at stick-slip starts.

Cost: a new edge costs one accumulation over the ring and one small
(≤ 4×4) normal-equation solve per candidate window length; a tick without
an edge evaluates one polynomial. Plain floats, buffers allocated at
construction.
"""

from __future__ import annotations

import math
from typing import ClassVar

from hapticbox.common import constants as C
from hapticbox.common.errors import EstimatorError
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation.base import EncoderSpec, Estimate, Estimator, Setting
from hapticbox.target.estimation.edges import EdgeTracker

#: default settings (see :attr:`EdgeFit.settings`).
ORDER = 3
MAX_EDGES = 16
MIN_EDGES = 3
WINDOW = 0.05
TOLERANCE = 0.02
TIMEOUT = 0.05
ANCHOR_EDGES = 8
#: Gauss–Newton iterations of the start fit
_GN_ITERATIONS = 4

_REST, _MOVING = 0, 1


def _solve(A: list[float], b: list[float], n: int) -> bool:
    """Solve the n×n system ``A x = b`` in place (A row-major n×n, x into b); False if singular.

    Gaussian elimination with partial pivoting; n ≤ 4, no allocation.
    """
    for k in range(n):
        p = k
        big = abs(A[k * n + k])
        for i in range(k + 1, n):
            v = abs(A[i * n + k])
            if v > big:
                big, p = v, i
        if big <= 1e-300:
            return False
        if p != k:
            for j in range(n):
                A[k * n + j], A[p * n + j] = A[p * n + j], A[k * n + j]
            b[k], b[p] = b[p], b[k]
        piv = A[k * n + k]
        for i in range(k + 1, n):
            f = A[i * n + k] / piv
            if f != 0.0:
                for j in range(k, n):
                    A[i * n + j] -= f * A[k * n + j]
                b[i] -= f * b[k]
    for k in range(n - 1, -1, -1):
        s = b[k]
        for j in range(k + 1, n):
            s -= A[k * n + j] * b[j]
        b[k] = s / A[k * n + k]
    return True


class EdgeFit(Estimator):
    """Polynomial least squares on the latest time-stamped edges (see the module docstring)."""

    name: ClassVar[str] = "edge_fit"
    needs_edges: ClassVar[bool] = True
    description: ClassVar[str] = (
        "least-squares polynomial through the latest time-stamped edges, adaptive window, "
        "cell-bounded extrapolation, exact rest"
    )
    settings: ClassVar[tuple[Setting, ...]] = (
        Setting("order", "int", ORDER, "1", "highest polynomial order of the fit", 1, 3),
        Setting("max_edges", "int", MAX_EDGES, "1", "edges kept in the ring (the longest window)", 3, 64),
        Setting("min_edges", "int", MIN_EDGES, "1", "edges always used, whatever the residual", 2, 64),
        Setting("window", "float", WINDOW, "s", "oldest edge age used beyond min_edges", 0.0, 1.0, True),
        Setting(
            "tolerance",
            "float",
            TOLERANCE,
            "counts",
            "RMS fit residual up to which the window grows",
            0.0,
            1.0,
        ),
        Setting("timeout", "float", TIMEOUT, "s", "no edge for this long: rest, velocity 0", 0.0, 10.0, True),
        Setting(
            "phase", "float", C.ENCODER_PHASE, "counts", "encoder phase φ of count = floor(θ/Δ + φ)", 0, 1
        ),
        Setting(
            "anchor_edges",
            "int",
            ANCHOR_EDGES,
            "1",
            "edges since a rest fitted with the start-from-rest model (0: off)",
            0,
            64,
        ),
        Setting(
            "learn_breakaway",
            "bool",
            True,
            "",
            "first edge after rest: assume the last start's acceleration (else the smallest consistent)",
        ),
    )

    def __init__(
        self,
        spec: EncoderSpec,
        order: int = ORDER,
        max_edges: int = MAX_EDGES,
        min_edges: int = MIN_EDGES,
        window: float = WINDOW,
        tolerance: float = TOLERANCE,
        timeout: float = TIMEOUT,
        phase: float = C.ENCODER_PHASE,
        learn_breakaway: bool = True,
        anchor_edges: int = ANCHOR_EDGES,
    ) -> None:
        super().__init__(spec)
        if min_edges > max_edges:
            raise EstimatorError(
                [("estimator.min_edges", f"{min_edges!r} is not allowed: must be <= max_edges ({max_edges})")]
            )
        self.learn_breakaway = learn_breakaway
        self.anchor_edges = anchor_edges
        self.order = order
        self.max_edges = max_edges
        self.min_edges = min_edges
        self.window = window
        self.tolerance = tolerance
        self.timeout = timeout
        self._step = spec.step
        self._edges = EdgeTracker(spec, phase)
        self._ts = [0.0] * max_edges
        self._ps = [0.0] * max_edges
        self._S = [0.0] * 7  # Σ x^k, k = 0..6
        self._B = [0.0] * 4  # Σ x^k y
        self._A = [0.0] * 16
        self._x = [0.0] * 4
        self._c = [0.0] * 4
        self.reset()

    def reset(self) -> None:
        self._edges.reset()
        self._head = -1
        self._n = 0
        self._mode = _REST
        self._started = False
        self._t_rest = math.nan  # when the knob was last taken to be at rest, s
        self._p_rest = 0.0  # where, rad
        self._t_e = math.nan
        self._p_e = 0.0
        self._d = 0
        self._s = 1.0
        self._v_e = 0.0
        self._used = 0
        self._span = 0.0
        self._resid = 0.0
        self._a_break = 0.0  # |α| of the last start from rest (two-edge solution), rad/s²
        self._a1 = 0.0
        self._t0 = math.nan  # start time of the current start fit, s (NaN: none)
        self._anchored_fit = False
        self._m = 0
        self._last_pos = 0.0
        self._since = math.inf
        self._kind = 0  # 0 rest, 1 one edge from rest, 2 two edges from rest, 3 fit
        for k in range(4):
            self._c[k] = 0.0
        self.estimate = Estimate()

    # --- fitting ---------------------------------------------------------------

    def _fit(self) -> None:
        """Least squares over the adaptive window of the ring; sets ``_c``, ``_s``, ``_used``.

        Fast path: the whole allowed window (one accumulation, one solve). Only if
        its residual exceeds the tolerance is the window grown edge by edge from
        the newest (one solve per length) and stopped at the first failure.
        """
        N = self.max_edges
        te = self._t_e
        head = self._head
        ts = self._ts
        # the oldest edge allowed: beyond min_edges, none older than `window`
        limit = te - self.window
        n_max = self._n
        while n_max > self.min_edges and ts[(head - n_max + 1) % N] < limit:
            n_max -= 1
        span = te - ts[(head - n_max + 1) % N]
        s = span if span > 0.0 else 1e-3
        self._s = s
        if self._fit_n(n_max, s, True):
            return
        self._fit_n(n_max, s, False)

    def _fit_n(self, n_max: int, s: float, whole: bool) -> bool:
        """Fit over the newest ``n_max`` edges (``whole``) or grow to the largest passing window.

        Returns False only when ``whole`` and the whole window fails the residual test.
        """
        N = self.max_edges
        te, pe = self._t_e, self._p_e
        head = self._head
        ts, ps = self._ts, self._ps
        inv_s = 1.0 / s
        inv_d = 1.0 / self._step
        A, xs, c = self._A, self._x, self._c
        S, B = self._S, self._B
        tol2 = self.tolerance * self.tolerance
        order = self.order
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = 0.0
        b0 = b1 = b2 = b3 = yy = 0.0
        found = False
        i = head
        for j in range(n_max):
            x = (ts[i] - te) * inv_s
            y = (ps[i] - pe) * inv_d
            i = i - 1 if i > 0 else N - 1
            x2 = x * x
            x3 = x2 * x
            s0 += 1.0
            s1 += x
            s2 += x2
            s3 += x3
            s4 += x2 * x2
            s5 += x2 * x3
            s6 += x3 * x3
            b0 += y
            b1 += x * y
            b2 += x2 * y
            b3 += x3 * y
            yy += y * y
            n = j + 1
            if n < 2 or (whole and n < n_max):
                continue
            m = order if order < n - 1 else n - 1
            d = m + 1
            # the sums into the preallocated buffers, element by element (no tuple per window)
            S[0] = s0
            S[1] = s1
            S[2] = s2
            S[3] = s3
            S[4] = s4
            S[5] = s5
            S[6] = s6
            B[0] = b0
            B[1] = b1
            B[2] = b2
            B[3] = b3
            for r in range(d):
                for q in range(d):
                    A[r * d + q] = S[r + q]
                xs[r] = B[r]
            if not _solve(A, xs, d):
                continue
            dof = n - d
            rss = yy
            for k in range(d):
                rss -= xs[k] * B[k]
            ok = dof <= 0 or rss <= tol2 * dof
            if whole and not ok and n > self.min_edges:
                return False
            if n <= self.min_edges or ok:
                found = True
                self._used = n
                self._span = -x * s
                self._resid = math.sqrt(rss / dof) if dof > 0 and rss > 0.0 else 0.0
                for k in range(4):
                    c[k] = xs[k] if k < d else 0.0
            else:
                break
        if not found:
            for k in range(4):
                c[k] = 0.0
            self._used = 1
            self._span = 0.0
        return True

    # --- per tick --------------------------------------------------------------

    def _to_rest(self, t: float, position: float) -> None:
        """Rest from time t (s) at ``position`` (rad) until the next edge."""
        self._mode = _REST
        self._t_rest = t
        self._p_rest = position
        self._kind = 0

    def update(self, sample: DeviceReading) -> Estimate:
        """One tick: a new edge refits (:meth:`_on_edge`); then the stage's model at
        τ = t − t_e, held inside the count cell, or rest (see the module docstring).

        The moving tick's evaluation is written out here, not in a method of its own:
        it is the common tick of the real-time loop, where a method call added ≈ 0.05 µs
        to the ≈ 0.85 µs median update (measured on the bench's rigid ``regions`` trace).
        """
        t = sample.t
        D = self._step
        if not self._started:
            self._started = True
            self._to_rest(t, sample.count * D)
        edges = self._edges
        if edges.update(sample):
            self._on_edge(edges.time, edges.position, edges.direction)
        elif edges.new:
            # an edge went out and back within the tick: a reversal, the knob is at
            # an edge of this count moving slowly; its position is unknown in the cell.
            self._to_rest(t, sample.count * D)
        e = self.estimate
        if self._mode == _REST:
            self._since = t - self._t_e if self._t_e == self._t_e else math.inf
        else:
            tau = t - self._t_e
            self._since = tau
            if tau >= self.timeout:
                self._to_rest(t, self._last_pos)
            else:
                d = self._d
                kind = self._kind
                if kind == 1:  # uniform acceleration from rest
                    a = self._a1
                    v = self._v_e + a * tau
                    u = d * (self._v_e * tau + 0.5 * a * tau * tau)
                else:  # the fit's polynomial and its derivatives at x = τ/s
                    s = self._s
                    x = tau / s
                    c0, c1, c2, c3 = self._c
                    y = c0 + x * (c1 + x * (c2 + x * c3))
                    u = d * (y - c0) * D
                    v = (c1 + x * (2.0 * c2 + 3.0 * x * c3)) * D / s
                    a = (2.0 * c2 + 6.0 * x * c3) * D / (s * s)
                u = 0.0 if u < 0.0 else D if u > D else u  # inside the cell: no edge came
                vd = d * v
                # the fit stops (and would reverse) without an edge: friction holds the knob
                stopped = vd <= 0.0 and kind != 1
                if not stopped and tau > 0.0:
                    vmax = 2.0 * D / tau - d * self._v_e  # the cell bound on d·ω̂
                    if vd > vmax:
                        if vmax <= 0.0:
                            stopped = True
                        else:
                            v = d * vmax
                            a = (v - self._v_e) / tau
                if not stopped:
                    e.position = self._last_pos = self._p_e + d * u
                    e.velocity = v
                    e.acceleration = a
                    return e
                self._to_rest(t, self._p_e + d * u)
        # at rest: θ̂ = θ_r held, ω̂ = α̂ = 0 exactly
        e.position = self._p_rest
        e.velocity = 0.0
        e.acceleration = 0.0
        return e

    def _on_edge(self, te: float, pe: float, d: int) -> None:
        """A new exact edge (t_e s, θ_e rad, direction d): into the ring, then the stage's model
        (one edge from rest, two edges from rest, or a fit: start fit or free polynomial)."""
        if self._mode == _REST:
            self._n = 0
        N = self.max_edges
        h = self._head + 1
        if h == N:
            h = 0
        self._head = h
        self._ts[h] = te
        self._ps[h] = pe
        if self._n < N:
            self._n += 1
        self._t_e, self._p_e, self._d = te, pe, d
        self._mode = _MOVING
        n = self._n
        if n == 1:
            self._kind = 1
            self._from_rest1(te, pe, d)
        elif n == 2 and self._from_rest2():
            self._kind = 2
        else:
            self._kind = 3
            self._anchored_fit = 3 <= n <= self.anchor_edges and n < N and self._start_fit()
            if not self._anchored_fit:
                self._t0 = math.nan
                self._fit()
            self._v_e = self._c[1] * self._step / self._s

    def _from_rest1(self, te: float, pe: float, d: int) -> None:
        """One edge since rest: uniform acceleration from θ_r, α̂ = max(2|θ₁ − θ_r|/(t₁ − t_s)², α_b)."""
        dt = te - self._t_rest
        dist = abs(pe - self._p_rest)
        if dt > 0.0 and self._t_rest == self._t_rest:
            acc = 2.0 * dist / (dt * dt)
            if self.learn_breakaway and self._a_break > acc:
                acc = self._a_break
                self._v_e = d * math.sqrt(2.0 * acc * dist)
            else:
                self._v_e = d * acc * dt
            self._a1 = d * acc
        else:
            self._v_e = 0.0
            self._a1 = 0.0

    def _from_rest2(self) -> bool:
        """Two edges since rest: uniform acceleration from rest at θ_r, start time solved."""
        N = self.max_edges
        h = self._head
        i1 = h - 1 if h > 0 else N - 1
        t1, p1 = self._ts[i1], self._ps[i1]
        t2, p2 = self._ts[h], self._ps[h]
        D = self._step
        r1 = math.sqrt(abs(p1 - self._p_rest) / D)
        r2 = math.sqrt(abs(p2 - self._p_rest) / D)
        dt = t2 - t1
        if not (r2 > r1 and dt > 0.0) or (p2 - p1) * self._d <= 0.0:
            return False
        k = (r2 - r1) / dt  # √(α/2Δ), 1/s
        t0 = t2 - r2 / k
        # θ = θ_r + d·Δ·k²·(t − t0)²: about t_e = t2 with x = (t − t2)/s, s = dt
        s = dt
        T0 = (t2 - t0) / s
        K = k * k * s * s
        d = self._d
        c = self._c
        c[0] = 0.0
        c[1] = d * 2.0 * K * T0
        c[2] = d * K
        c[3] = 0.0
        self._s = s
        self._used = 2
        self._span = dt
        self._v_e = c[1] * D / s
        self._a_break = 2.0 * K * D / (s * s)
        self._t0 = t0
        return True

    def _start_fit(self) -> bool:
        """All edges since rest: θ = θ_r + d·Δ·(a₂τ² + a₃τ³), τ = t − t₀; Gauss–Newton on (t₀, a₂, a₃).

        Sets ``_c``/``_s`` (the same polynomial about the latest edge as the free fit)
        and returns True if the fit converged inside the window with an RMS residual
        ≤ 2·tolerance counts; False leaves them for the free fit.
        """
        N = self.max_edges
        h = self._head
        D = self._step
        d = self._d
        ts, ps = self._ts, self._ps
        n = self._n
        pr = self._p_rest
        inv_d = 1.0 / D
        t1 = ts[(h - n + 1) % N]
        te = self._t_e
        if te - t1 > self.window:
            return False
        t0 = self._t0
        if not (t0 < t1):  # NaN too: no start time from two edges
            t0 = t1 - 1e-3
        A, b = self._A, self._x
        a2 = a3 = 0.0
        for it in range(_GN_ITERATIONS + 1):
            # residual r_i = y_i − a₂τ_i² − a₃τ_i³ and its Jacobian row (∂/∂t₀, ∂/∂a₂, ∂/∂a₃)
            g00 = g01 = g02 = g11 = g12 = g22 = r0 = r1 = r2 = 0.0
            i = h
            for _ in range(n):
                tau = ts[i] - t0
                if tau <= 0.0:
                    return False
                t2 = tau * tau
                t3 = t2 * tau
                r = d * (ps[i] - pr) * inv_d - a2 * t2 - a3 * t3
                j0 = -(2.0 * a2 * tau + 3.0 * a3 * t2)
                i = i - 1 if i > 0 else N - 1
                g00 += j0 * j0
                g01 += j0 * t2
                g02 += j0 * t3
                g11 += t2 * t2
                g12 += t2 * t3
                g22 += t3 * t3
                r0 += j0 * r
                r1 += t2 * r
                r2 += t3 * r
            if it == 0:  # linear least squares for (a₂, a₃) at the starting t₀
                det = g11 * g22 - g12 * g12
                if not det > 0.0:
                    return False
                a2 = (g22 * r1 - g12 * r2) / det
                a3 = (g11 * r2 - g12 * r1) / det
                continue
            A[0], A[1], A[2] = g00, g01, g02
            A[3], A[4], A[5] = g01, g11, g12
            A[6], A[7], A[8] = g02, g12, g22
            b[0], b[1], b[2] = r0, r1, r2
            if not _solve(A, b, 3):
                return False
            t0 += b[0]
            a2 += b[1]
            a3 += b[2]
            if t0 >= t1:
                t0 = t1 - 1e-6
        rss = 0.0
        i = h
        for _ in range(n):
            tau = ts[i] - t0
            r = d * (ps[i] - pr) * inv_d - tau * tau * (a2 + a3 * tau)
            i = i - 1 if i > 0 else N - 1
            rss += r * r
        tol = 2.0 * self.tolerance
        if not (rss <= tol * tol * n):  # NaN fails too
            return False
        s = te - t1
        T = te - t0
        c = self._c
        c[0] = d * T * T * (a2 + a3 * T) - (self._p_e - pr) * inv_d
        c[1] = d * s * T * (2.0 * a2 + 3.0 * a3 * T)
        c[2] = d * s * s * (a2 + 3.0 * a3 * T)
        c[3] = d * s * s * s * a3
        self._s = s
        self._t0 = t0
        self._used = n
        self._span = s
        self._resid = math.sqrt(rss / n)
        return True

    def internals(self) -> dict[str, float]:
        """Telemetry: ``edges_used`` and ``window`` (s) of the current fit (0 at rest);
        ``stage`` 0 rest, 1/2 one/two edges from rest, 3–6 edges since rest (capped);
        ``fit_residual`` (counts RMS), ``since_edge`` (s), ``breakaway_accel`` (α_b,
        rad/s²), ``resting`` (1 at rest), ``start_fit`` (1 while the start fit is used)."""
        return {
            "edges_used": float(self._used if self._mode == _MOVING else 0),
            "stage": 0.0 if self._mode == _REST else float(self._kind if self._kind < 3 else min(self._n, 6)),
            "window": self._span if self._mode == _MOVING else 0.0,
            "fit_residual": self._resid,
            "since_edge": self._since,
            "breakaway_accel": self._a_break,
            "resting": 1.0 if self._mode == _REST else 0.0,
            "start_fit": 1.0 if self._mode == _MOVING and self._kind == 3 and self._anchored_fit else 0.0,
        }
