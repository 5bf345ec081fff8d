"""Experiment (issue 15, item 3): an energy-bounded motor-port passivity controller.

The motor-port passivity controller (:mod:`hapticbox.target.control.passivity`)
damps as soon as the observed energy would go below zero. On this plant the
observer's energy dips below zero on every count of a stiff spring (one count is
4.4e-4 rad; the damping needed for one count in one period is an impulse), and
those impulses cost stiffness under a grasp (k_max 21 N·m/rad firm with the PC,
37 without). The energy-bounded variant tolerates a bounded deficit: it damps
only what would take the energy below ``−E_b``, so the device injects at most
E_b joules net (the rendering is passive up to a bounded energy):
α = min((−E_b − E_next) / (T·v²), α_max) when E_next < −E_b. E_b = 0 is the
stock controller, bit for bit (a test checks it).

This is a measurement, not a deployable controller: the batch loop's PC
(``target/batch/loop.py``) and the parameter set (``common/params.py``,
``passivity.energy_bound``) are not this module's to change; :func:`patched`
swaps the batch loop's PC for the duration of a ``with`` block. Run
``python -m hapticbox.host.zwidth.energy_bound [E_b ...]`` to print b_max, I_max
and k_max for our best configuration (impedance-ff K_p = −0.2,
``kf_ca_thesis(q=0.01)``, motor-port PC, max damping 2 N·m·s/rad) in every
operator case, criterion and grids of :mod:`hapticbox.host.zwidth.limits`.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt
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


def main(argv: list[str]) -> int:
    bounds = [float(a) for a in argv] or [0.0, 1e-3, 1e-2]
    print("E_b [J] | case | b_max | I_max | k_max")
    for eb in bounds:
        with patched(eb):
            for case in table.ALL_CASES:
                L = limits.limits(best_config(case))
                print(f"{eb:g} | {case} | {L.b_max:g} | {L.I_max:g} | {L.k_max:g}", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
