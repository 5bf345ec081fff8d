"""The batch loop's edge-timestamp estimators (kf_edge, edge_fit) against the sequential Loop on
SimDevice: the plant's edge time stamps, the estimates and the written torque, tick by tick."""

from __future__ import annotations

import numpy as np
import pytest
from hapticbox.host.zwidth import sweep
from hapticbox.target.loop.telemetry import INDEX
from hbox_batch import batch_loop, sequential_rows

TICKS = 600


def _both(estimator: str, case: str, cell: dict[str, float]) -> tuple[dict[str, np.ndarray], np.ndarray]:
    cfg = sweep.Config(mode="impedance", estimator=estimator, case=case, seconds=TICKS / 1000.0)
    rows = sequential_rows(cfg, cell)
    loop = batch_loop(cfg, cell, ("count", "position", "velocity", "acceleration", "tau_out", "omega_true"))
    edges: list[int] = []
    loop.run(TICKS, lambda lp: edges.append(int(lp.plant.edge_ticks[0])))
    out = loop.traces()
    out["edge_ticks"] = np.array(edges, dtype=float)
    return out, rows


@pytest.mark.parametrize("estimator", ["kf_edge", "edge_fit"])
@pytest.mark.parametrize("case", ["firm", "released"])
def test_batch_edge_estimators_follow_the_sequential_loop(estimator: str, case: str) -> None:
    cell = {"k": 3.0, "b": 0.2, "I": 0.0005}
    tr, rows = _both(estimator, case, cell)
    np.testing.assert_array_equal(tr["count"][:, 0], rows[:, INDEX["count"]])
    np.testing.assert_array_equal(tr["edge_ticks"], rows[:, INDEX["edge_ticks"]])  # the plant's stamps
    assert len(set(tr["edge_ticks"].tolist())) > 20  # many edges were stamped
    for name in ("position", "velocity", "acceleration"):
        np.testing.assert_allclose(tr[name][:, 0], rows[:, INDEX[name]], atol=1e-9, rtol=1e-9, err_msg=name)
    np.testing.assert_allclose(tr["tau_out"][:, 0], rows[:, INDEX["tau_out"]], atol=1e-9)
    moving = np.abs(rows[:, INDEX["velocity"]]) > 0.1
    assert moving.sum() > 50  # the flick moved the knob and the estimator saw it (the check can fail)
    assert (rows[:, INDEX["velocity"]] == 0.0).any()  # and it stood still at times (the edge rules)
