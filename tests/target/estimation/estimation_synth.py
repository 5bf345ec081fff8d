"""Synthetic encoder traces from analytic motion, exactly quantized (test helper).

Independent of the simulator: ``count = floor(θ/Δ + φ)`` at each sample, and
the latest edge before each sample found by bisection on the analytic θ(t)
(to 1e-13 s), then latched at the next tick of the 80 MHz timebase.

Run as a script to print the velocity RMS error table of every registered
estimator on the low- and high-speed traces::

    .venv/bin/python tests/target/estimation/estimation_synth.py
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from hapticbox.common import constants as C
from hapticbox.common.trace import Trace
from hapticbox.target.estimation.base import EncoderSpec

Arr = npt.NDArray[np.float64]
Fn = Callable[[Arr], Arr]


@dataclass(frozen=True)
class Motion:
    """θ(t), ω(t), α(t) at the knob (rad, rad/s, rad/s²)."""

    theta: Fn
    omega: Fn
    alpha: Fn
    label: str = ""


def constant_velocity(omega: float, theta0: float = 0.0) -> Motion:
    return Motion(
        theta=lambda t: theta0 + omega * t,
        omega=lambda t: np.full_like(t, omega),
        alpha=lambda t: np.zeros_like(t),
        label=f"constant {omega:g} rad/s",
    )


def sine(amplitude: float, freq: float, theta0: float = 0.0) -> Motion:
    w = 2 * math.pi * freq
    return Motion(
        theta=lambda t: theta0 + amplitude * np.sin(w * t),
        omega=lambda t: amplitude * w * np.cos(w * t),
        alpha=lambda t: -amplitude * w * w * np.sin(w * t),
        label=f"sine {amplitude:g} rad at {freq:g} Hz",
    )


def move_then_stop(omega: float, t_stop: float) -> Motion:
    """Constant velocity until ``t_stop``, then at rest (a velocity step to zero)."""
    return Motion(
        theta=lambda t: omega * np.minimum(t, t_stop),
        omega=lambda t: np.where(t < t_stop, omega, 0.0),
        alpha=lambda t: np.zeros_like(t),
        label=f"{omega:g} rad/s, stop at {t_stop:g} s",
    )


LOW_SPEED = sine(0.05, 0.5)  # peak 0.157 rad/s = 0.36 counts per ms
HIGH_SPEED = sine(1.0, 2.0)  # peak 12.6 rad/s = 28 counts per ms, 158 rad/s²


def make_trace(
    motion: Motion,
    duration: float,
    spec: EncoderSpec | None = None,
    *,
    phase: float = C.ENCODER_PHASE,
    substeps: int = 16,
    edges: bool = True,
) -> Trace:
    """Sample ``motion`` every ``spec.period`` for ``duration`` s (t = 0, T, 2T, …)."""
    spec = spec or EncoderSpec()
    T = spec.period
    step = spec.step
    n = round(duration / T)
    t = np.arange(n) * T
    count = np.floor(motion.theta(t) / step + phase).astype(np.int64)
    edge_time = None
    edge_count = None
    if edges:
        tg = np.arange((n - 1) * substeps + 1) * (T / substeps)
        cg = np.floor(motion.theta(tg) / step + phase).astype(np.int64)
        cg[::substeps] = count  # the sample instants exactly as sampled
        changed = np.nonzero(np.diff(cg))[0]  # interval g: cg[g] != cg[g+1]
        c_after = cg[changed + 1]
        up = c_after > cg[changed]
        bound = np.where(up, (c_after - phase) * step, (c_after + 1 - phase) * step)
        lo = tg[changed].copy()
        hi = tg[changed + 1].copy()
        sign_hi = np.where(up, 1.0, -1.0)  # θ − bound has this sign at hi
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            above = (motion.theta(mid) - bound) * sign_hi >= 0
            hi = np.where(above, mid, hi)
            lo = np.where(above, lo, mid)
        crossing = np.ceil(hi * spec.timebase_hz - 1e-6) / spec.timebase_hz
        # latest change at or before each sample's grid index
        idx = np.searchsorted(changed + 1, np.arange(n) * substeps, side="right") - 1
        safe = np.append(crossing, np.nan)  # index -1: no edge yet
        edge_time = np.where(idx >= 0, safe[idx], np.nan)
        edge_count = np.where(idx >= 0, count, count[0]).astype(np.int64)
    return Trace(
        t=t,
        count=count,
        counts_per_rev=spec.counts_per_rev,
        timebase_hz=spec.timebase_hz,
        period=T,
        edge_time=edge_time,
        edge_count=edge_count,
        theta_true=motion.theta(t),
        omega_true=motion.omega(t),
        alpha_true=motion.alpha(t),
        meta={"motion": motion.label},
    )


def rms(a: Arr) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def velocity_rms(
    name: str, trace: Trace, warmup: float = 0.2, settings: dict[str, object] | None = None
) -> float:
    from hapticbox.target.estimation import registry
    from hapticbox.target.estimation.replay import replay, spec_of

    est = registry.make(name, spec_of(trace), settings)  # type: ignore[arg-type]
    out = replay(est, trace)
    k = round(warmup / trace.period)
    assert trace.omega_true is not None
    return rms(out.velocity[k:] - trace.omega_true[k:])


def main() -> None:
    from hapticbox.target.estimation import registry

    low = make_trace(LOW_SPEED, 4.0)
    high = make_trace(HIGH_SPEED, 2.0)
    print(
        f"velocity RMS error, rad/s, after 0.2 s warm-up; exact quantization at "
        f"{low.counts_per_rev:.1f} counts/rev, T = {low.period * 1e3:g} ms"
    )
    print(f"low:  {LOW_SPEED.label}, 4 s;  high: {HIGH_SPEED.label}, 2 s")
    print(f"{'estimator':<16}{'low':>12}{'high':>12}")
    for info in registry.available():
        print(f"{info.name:<16}{velocity_rms(info.name, low):12.5f}{velocity_rms(info.name, high):12.5f}")


if __name__ == "__main__":
    main()
