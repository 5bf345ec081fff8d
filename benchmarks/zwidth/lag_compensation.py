"""k_max against the loop rate, with and without the current-lag compensator (issue 15, Rate).

Open-loop impedance, kf_ca_thesis re-derived for the period (host/zwidth/sweep.py ``at_rate``),
no passivity controller, seed 0; the lead is ``controller.lag_compensation`` = 0.3 ms (the
simulated amplifier's [assumed] current lag, ``sim.plant.current_lag``).

``--model``: the friction-free plant of host/zwidth/theory.py (no Coulomb friction, a
1e8-count encoder), firm: the linear model's k_max (with the lead's L(z) in the loop) beside
the simulator's, judged by decay (theory.measured_limit, model × 0.80…1.20 in 2 % steps).

``--criterion``: the default rigid plant, the Z-width criterion of the tree (2 s cells),
k swept alone on 0..500 (the table's grid) then 520..4000 in steps of 20, every case.

``--estimator NAME`` first: another estimator (re-derived for the period the same way).

    .venv/bin/python benchmarks/zwidth/lag_compensation.py --model [RATE ...]
    .venv/bin/python benchmarks/zwidth/lag_compensation.py --criterion [RATE ...]
"""

from __future__ import annotations

import sys
import time

import numpy as np
from hapticbox.host.zwidth import limits, sweep, theory

LEAD = 3e-4  # s
K_WIDE = np.round(np.concatenate([limits.K_VALUES, np.arange(520.0, 4000.0 + 1e-9, 20.0)]), 10)


ESTIMATOR = "kf_ca_thesis"


def cfg(
    rate: float, lead: bool, case: str = "firm", friction_free: bool = False, estimator: str | None = None
) -> sweep.Config:
    over: dict[str, float | int] = dict(theory.FRICTION_FREE) if friction_free else {}
    if lead:
        over["controller.lag_compensation"] = LEAD
    est = estimator or ESTIMATOR
    return sweep.Config(mode="impedance", estimator=est, case=case, overrides=over, rate=rate)


def model(rates: list[float]) -> None:
    print("| rate | lead | k: model / sim (decay) | × thesis at 1 kHz: model, sim |")
    print("|---|---|---|---|")
    ref: tuple[float, float] | None = None
    grid = np.round(np.arange(0.8, 1.2 + 1e-9, 0.02), 4)
    for rate in rates:
        for lead in (False, True):
            c = cfg(rate, lead, friction_free=True)
            km = theory.model_limits(c).k_max
            ks = theory.measured_limit(c, "k", km * grid)
            if ref is None:
                ref = (km, ks)
            print(
                f"| {rate:g} Hz | {'0.3 ms' if lead else 'off'} | {km:.4g} / {ks:.4g} | "
                f"{km / ref[0]:.2f}, {ks / ref[1]:.2f} |",
                flush=True,
            )


def criterion(rates: list[float]) -> None:
    cases = ("firm", "light", "released")
    print("| rate | lead | " + " | ".join(f"{c}: b / I / k" for c in cases) + " |")
    print("|---|---|" + "---|" * len(cases))
    for rate in rates:
        for lead in (False, True):
            t0 = time.perf_counter()
            cells = []
            for c in cases:
                L = limits.limits(cfg(rate, lead, c), k_values=K_WIDE)
                cells.append(f"{L.b_max:g} / {L.I_max:g} / {L.k_max:g}")
            print(
                f"| {rate:g} Hz | {'0.3 ms' if lead else 'off'} | "
                + " | ".join(cells)
                + f" | ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )


def main(argv: list[str]) -> int:
    global ESTIMATOR
    if argv[:1] == ["--estimator"]:
        ESTIMATOR, argv = argv[1], argv[2:]
    what, rest = (argv[0], argv[1:]) if argv else ("--model", [])
    rates = [float(a) for a in rest] or [1000.0, 10000.0]
    if what == "--model":
        model(rates)
    elif what == "--criterion":
        criterion(rates)
    else:
        print(__doc__)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
