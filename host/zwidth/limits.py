"""The largest stable k, b and I of a configuration: one batch of three 1-D sweeps.

Each limit sweeps one parameter with the other two at 0 (the damper alone,
the inertia alone, the spring alone), on the grids :data:`B_VALUES`,
:data:`I_VALUES` and :data:`K_VALUES`. The limit is the last value before the
first unstable cell (so a stable island above an unstable value does not
count); ``inf`` when every value of the grid is stable (reported as
"≥ the grid's top"). Admittance cannot render k = b = I = 0: that cell is
skipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from hapticbox.host.zwidth import sweep

Array = npt.NDArray[np.float64]

B_VALUES: Array = np.round(np.arange(0.0, 8.0 + 1e-9, 0.05), 10)  # N·m·s/rad
I_VALUES: Array = np.round(np.arange(0.0, 0.03 + 1e-12, 0.00025), 10)  # N·m·s²/rad
K_VALUES: Array = np.round(
    np.concatenate([np.arange(0.0, 50.0, 1.0), np.arange(50.0, 500.0 + 1e-9, 10.0)]), 10
)


@dataclass(frozen=True)
class Limits:
    b_max: float
    I_max: float
    k_max: float
    b_top: float
    I_top: float
    k_top: float


def limit_of(values: Array, stable: npt.NDArray[np.bool_]) -> float:
    """The last value before the first unstable one (inf if none is unstable)."""
    bad = np.flatnonzero(~stable)
    if bad.size == 0:
        return math.inf
    return float(values[bad[0] - 1]) if bad[0] > 0 else 0.0


def limits(
    cfg: sweep.Config,
    b_values: Array = B_VALUES,
    I_values: Array = I_VALUES,
    k_values: Array = K_VALUES,
    workers: int | None = None,
) -> Limits:
    nb, nI, nk = len(b_values), len(I_values), len(k_values)
    z = np.zeros
    cells = {
        "b": np.concatenate([b_values, z(nI), z(nk)]),
        "I": np.concatenate([z(nb), I_values, z(nk)]),
        "k": np.concatenate([z(nb), z(nI), k_values]),
    }
    res = sweep.run(cfg, cells, workers=workers)
    st = res.stable
    valid = res.valid

    def lim(values: Array, sl: slice) -> float:
        keep = valid[sl]
        return limit_of(values[keep], st[sl][keep])

    return Limits(
        b_max=lim(b_values, slice(0, nb)),
        I_max=lim(I_values, slice(nb, nb + nI)),
        k_max=lim(k_values, slice(nb + nI, nb + nI + nk)),
        b_top=float(b_values[-1]),
        I_top=float(I_values[-1]),
        k_top=float(k_values[-1]),
    )
