"""One Z-width cell run both ways, for the tests that hold the batch loop to the sequential one
tick by tick: the sequential loop's telemetry rows, and a one-point :class:`BatchLoop` built for
the same set, cell and operator case (not yet run)."""

from __future__ import annotations

import numpy as np
from hapticbox.host.zwidth import sweep
from hapticbox.target.batch.loop import BatchLoop


def sequential_rows(cfg: sweep.Config, cell: dict[str, float]) -> np.ndarray:
    """The sequential loop's recorded rows for ``cell`` (k, b, I) under ``cfg``."""
    _, rows = sweep.run_sequential(cfg, cell, record=True)
    if rows is None:
        raise AssertionError("run_sequential recorded no rows")
    return rows


def batch_loop(cfg: sweep.Config, cell: dict[str, float], record: tuple[str, ...]) -> BatchLoop:
    """A one-point batch loop for ``cell`` under ``cfg`` (its set, its operator case's hand and
    script), recording ``record``."""
    case = cfg.operator()
    return BatchLoop(
        cfg.pset(),
        1,
        stiffness=cell["k"],
        damping=cell["b"],
        inertia=cell["I"],
        hand_inertia=case.hand_inertia,
        grasp_damping=case.grasp_damping,
        grasp_stiffness=case.grasp_stiffness,
        script=case.script(),
        record=record,
    )
