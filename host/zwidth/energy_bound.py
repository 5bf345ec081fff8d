"""The energy-bounded passivity controller in every operator case, and the issue 15 search.

The motor-port passivity controller (:mod:`hapticbox.target.control.passivity`)
damps as soon as the observed energy would go below zero. On this plant the
observer's energy dips below zero on every count of a stiff spring (one count is
4.4e-4 rad; the damping needed for one count in one period is an impulse), and
those impulses cost stiffness under a grasp (k_max 21 N·m/rad firm with the PC,
37 without). ``passivity.energy_bound`` = E_b (J) tolerates a bounded deficit: the
controller damps only what would take the energy below ``−E_b``, so the device
injects at most E_b joules net: α = min((−E_b − Ê)/(T·v²), α_max) when Ê < −E_b.
E_b = 0 is the stock controller, bit for bit.

That parameter is now the target's (the tick and the batch loop). :func:`patched` is
the experiment it started as (the batch loop's PC swapped for a copy of the bounded
controller inside a ``with`` block), kept so a test can check that the target's
controller computes what the experiment did. Run
``python -m hapticbox.host.zwidth.energy_bound [E_b ...]`` to print b_max, I_max and
k_max for our best configuration of the stability table (impedance-ff K_p = −0.2,
``kf_ca_thesis(q=0.01)``, motor-port PC, max damping 2 N·m·s/rad) with each bound in
every operator case; ``--search`` runs :data:`CANDIDATES` against the thesis
configuration, case by case, on the stiffness grid :data:`K_WIDE` (to 1000 N·m/rad:
the stability table's grid ends at 500, below twice the thesis' light-case k_max).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt
from hapticbox.common.params import Scalar
from hapticbox.host.zwidth import limits, sweep, table
from hapticbox.target.batch import loop as batchloop

Array = npt.NDArray[np.float64]


def _bounded(energy_bound: float) -> object:
    def passivity(self: batchloop.BatchLoop, tau: Array, count: Array, tau_meas_raw: Array) -> Array:
        if not self.pc_motor:
            raise ValueError("the energy-bounded experiment is for the motor port only")
        prev = self._pc_count
        self._pc_count = count.copy()
        d = (count - prev) * self.step if prev is not None else np.zeros(self.n)
        e = self.energy - self.tau_out * d
        e_next = e - tau * d
        self.energy = e
        need = (e_next < -energy_bound) & (d != 0.0)
        alpha = np.zeros(self.n)
        if need.any():
            T = self.period
            v = np.where(need, d, 1.0) / T
            alpha = np.where(need, np.minimum((-energy_bound - e_next) / (T * v * v), self.pc_max), 0.0)
            tau = np.where(need, tau - alpha * v, tau)
        self.pc_damping = alpha
        return tau

    return passivity


@contextlib.contextmanager
def patched(energy_bound: float) -> Iterator[None]:
    """The batch loop's motor-port PC is the energy-bounded one (bound ``energy_bound`` J) inside."""
    orig = batchloop.BatchLoop._passivity
    batchloop.BatchLoop._passivity = _bounded(energy_bound)  # type: ignore[method-assign,assignment]
    try:
        yield
    finally:
        batchloop.BatchLoop._passivity = orig  # type: ignore[method-assign]


def best_config(case: str, seconds: float = 2.0, seed: int = 0) -> sweep.Config:
    est, settings = table.BEST
    return sweep.Config(
        mode="impedance-ff",
        estimator=est,
        settings=dict(settings),
        kp_force=table.THESIS_KP,
        passivity=True,
        passivity_port="motor",
        case=case,
        seconds=seconds,
        seed=seed,
    )


#: the stiffness grid of the search: the stability table's (0..500) and on to 1000 N·m/rad
K_WIDE: Array = np.round(np.concatenate([limits.K_VALUES, np.arange(520.0, 1000.0 + 1e-9, 20.0)]), 10)


def bounded_config(case: str, energy_bound: float, seconds: float = 2.0, seed: int = 0) -> sweep.Config:
    """:func:`best_config` with ``passivity.energy_bound`` = ``energy_bound`` J (the target's parameter)."""
    cfg = best_config(case, seconds, seed)
    return dataclasses.replace(cfg, overrides={"passivity.energy_bound": energy_bound})


def thesis_config(case: str, seconds: float = 2.0, seed: int = 0, rate: float | None = None) -> sweep.Config:
    """The thesis configuration: open-loop impedance, ``kf_ca_thesis``, no passivity controller."""
    est, settings = table.THESIS_ESTIMATOR
    return sweep.Config(
        mode="impedance",
        estimator=est,
        settings=dict(settings),
        case=case,
        seconds=seconds,
        seed=seed,
        rate=rate,
    )


#: configurations of the search (label → (mode, estimator, settings, K_p, PC port or None, overrides))
CANDIDATES: dict[str, tuple[str, str, dict[str, Scalar], float | None, str | None, dict[str, Scalar]]] = {
    "ff q=0.01 motor E_b=10mJ": (
        "impedance-ff",
        "kf_ca_thesis",
        {"q": 0.01},
        -0.2,
        "motor",
        {"passivity.energy_bound": 0.01},
    ),
    "ff q=0.01 motor E_b=20mJ": (
        "impedance-ff",
        "kf_ca_thesis",
        {"q": 0.01},
        -0.2,
        "motor",
        {"passivity.energy_bound": 0.02},
    ),
    "ff q=0.01 transducer E_b=10mJ": (
        "impedance-ff",
        "kf_ca_thesis",
        {"q": 0.01},
        -0.2,
        "transducer",
        {"passivity.energy_bound": 0.01},
    ),
    "ff q=0.03 motor E_b=10mJ": (
        "impedance-ff",
        "kf_ca_thesis",
        {"q": 0.03},
        -0.2,
        "motor",
        {"passivity.energy_bound": 0.01},
    ),
    "ff q=0.03 motor E_b=30mJ": (
        "impedance-ff",
        "kf_ca_thesis",
        {"q": 0.03},
        -0.2,
        "motor",
        {"passivity.energy_bound": 0.03},
    ),
    "ff q=0.05 motor E_b=20mJ": (
        "impedance-ff",
        "kf_ca_thesis",
        {"q": 0.05},
        -0.2,
        "motor",
        {"passivity.energy_bound": 0.02},
    ),
    "ff q=0.01 off": ("impedance-ff", "kf_ca_thesis", {"q": 0.01}, -0.2, None, {}),
    "ff thesis motor E_b=10mJ": (
        "impedance-ff",
        "kf_ca_thesis",
        {},
        -0.2,
        "motor",
        {"passivity.energy_bound": 0.01},
    ),
    "ff q=0.1 off": ("impedance-ff", "kf_ca_thesis", {"q": 0.1}, -0.2, None, {}),
    "ff q=0.01 motor E_b=10mJ alpha_max=1": (
        "impedance-ff",
        "kf_ca_thesis",
        {"q": 0.01},
        -0.2,
        "motor",
        {"passivity.energy_bound": 0.01, "passivity.max_damping": 1.0},
    ),
}


def candidate(label: str, case: str, seconds: float = 2.0, seed: int = 0) -> sweep.Config:
    mode, est, settings, kp, port, over = CANDIDATES[label]
    return sweep.Config(
        mode=mode,
        estimator=est,
        settings=dict(settings),
        kp_force=kp,
        passivity=port is not None,
        passivity_port=port or "motor",
        case=case,
        seconds=seconds,
        seed=seed,
        overrides=dict(over),
    )


def ratios(L: limits.Limits, ref: limits.Limits) -> tuple[float, float, float]:
    """b, I and k of ``L`` over ``ref``'s (a limit at the grid's top counted as the top)."""

    def one(v: float, r: float, top: float) -> float:
        v = top if math.isinf(v) else v
        r = top if math.isinf(r) else r
        return math.inf if r == 0.0 else v / r

    return (
        one(L.b_max, ref.b_max, L.b_top),
        one(L.I_max, ref.I_max, L.I_top),
        one(L.k_max, ref.k_max, L.k_top),
    )


def search(labels: list[str], seconds: float = 2.0, seed: int = 0) -> None:
    """Print each candidate's limits and its ratios to the thesis configuration, case by case."""
    refs = {c: limits.limits(thesis_config(c, seconds, seed), k_values=K_WIDE) for c in table.ALL_CASES}
    for c, L in refs.items():
        print(f"thesis | {c} | {L.b_max:g} / {L.I_max:g} / {L.k_max:g}", flush=True)
    for label in labels:
        worst = math.inf
        for c in table.ALL_CASES:
            L = limits.limits(candidate(label, c, seconds, seed), k_values=K_WIDE)
            rb, rI, rk = ratios(L, refs[c])
            worst = min(worst, rb, rI, rk)
            print(
                f"{label} | {c} | {L.b_max:g} / {L.I_max:g} / {L.k_max:g} | × {rb:.2f} / {rI:.2f} / {rk:.2f}",
                flush=True,
            )
        print(f"{label} | worst {worst:.2f}×", flush=True)


def main(argv: list[str]) -> int:
    if argv[:1] == ["--search"]:
        search(argv[1:] or list(CANDIDATES))
        return 0
    bounds = [float(a) for a in argv] or [0.0, 1e-3, 1e-2]
    print("E_b [J] | case | b_max | I_max | k_max")
    for eb in bounds:
        for case in table.ALL_CASES:
            L = limits.limits(bounded_config(case, eb))
            print(f"{eb:g} | {case} | {L.b_max:g} | {L.I_max:g} | {L.k_max:g}", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
