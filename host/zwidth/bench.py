"""Speed of a Z-width sweep: the batch loop on a 100 × 100 grid against the sequential Loop.

Measures, in one run: the wall time of ``repeats`` sweeps of the
100 × 100 (b, I) grid (b = 0:3, I = 0:0.01, k = 0) for 2 s each
(open-loop impedance, kf_ca_thesis, operator ``firm``, every excitation of the
case: three 2 s runs per cell since issue 15's criterion) on the batch loop
with the default workers, and the sequential
:class:`~hapticbox.target.loop.loop.Loop` on SimDevice on ``sample`` cells
spread over the same grid (each cell its three runs too); the sequential time
for the whole grid is the median per cell × 10 000 (extrapolated). Run
``python -m hapticbox.host.zwidth.bench``.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np
from hapticbox.host.zwidth import grid, sweep


def main(repeats: int = 3, sample: int = 10) -> int:
    g = grid.parse("b=0:3:100,I=0:0.01:100")
    cells = g.cells()
    cfg = sweep.Config(mode="impedance", estimator="kf_ca_thesis", case="firm", seconds=2.0)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sweep.run(cfg, cells)
        walls.append(time.perf_counter() - t0)
    idx = np.linspace(0, g.size() - 1, sample).astype(int)
    seq = []
    for i in idx:
        cell = {n: float(cells[n][i]) for n in ("k", "b", "I")}
        t0 = time.perf_counter()
        sweep.run_sequential(cfg, cell)
        seq.append(time.perf_counter() - t0)
    batch = statistics.median(walls)
    per_cell = statistics.median(seq)
    seq_total = per_cell * g.size()
    runs = ", ".join(f"{w:.3f}" for w in walls)
    print(f"batch 100x100 x 2 s: median {batch:.3f} s over {repeats} runs ({runs})")
    print(
        f"sequential: median {per_cell:.4f} s per cell over {sample} cells "
        f"-> {seq_total:.0f} s for 10000 (extrapolated)"
    )
    print(f"speed-up: {seq_total / batch:.0f}x")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
