"""The batch loop against the sequential Loop on SimDevice: trajectories and verdicts."""

from __future__ import annotations

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.host.zwidth import sweep
from hapticbox.target.batch.loop import BatchLoop
from hapticbox.target.batch.script import PiecewiseScript
from hapticbox.target.control import modes, registry
from hapticbox.target.device.operator import OperatorScript
from hapticbox.target.estimation.base import Estimate
from hapticbox.target.loop.telemetry import INDEX
from hbox_batch import batch_loop, sequential_rows

SECONDS = 1.0


def test_piecewise_script_matches_the_simulators_csv_script(tmp_path: object) -> None:
    from pathlib import Path

    sc = PiecewiseScript([(0.0, 0.0, True), (0.1, 0.0, True), (0.15, 0.2, False), (5.0, 0.2, False)])
    # as rows in a set (what the loop process gets), and through a CSV beside a user's set file
    via_rows = ParameterSet.default().with_values(sc.settings()).sim.operator
    sc.write_csv(Path(str(tmp_path)) / "s.csv")
    (Path(str(tmp_path)) / "set.toml").write_text('[sim.operator]\nscript = "csv"\ncsv = "s.csv"\n')
    via_file = ParameterSet.load(Path(str(tmp_path)) / "set.toml").sim.operator
    assert via_rows.rows == via_file.rows == sc.rows()
    assert via_rows.csv == via_file.csv == ""
    ref = OperatorScript("csv", 1.0, via_rows.rows)
    back = PiecewiseScript.from_rows(via_file.rows)
    for t in np.linspace(0.0, 0.3, 301):
        assert sc(float(t)) == ref(float(t)) == back(float(t))


def test_piecewise_script_is_bounded_and_finite() -> None:
    from hapticbox.common.params import MAX_OPERATOR_ROWS

    with pytest.raises(ValueError, match=f"at most {MAX_OPERATOR_ROWS} rows"):
        PiecewiseScript([(float(i), 0.0, True) for i in range(MAX_OPERATOR_ROWS + 1)])
    with pytest.raises(ValueError, match="finite"):
        PiecewiseScript([(0.0, float("nan"), True)])
    with pytest.raises(ValueError, match="increase"):
        PiecewiseScript([(1.0, 0.0, True), (0.5, 0.0, True)])


@pytest.mark.parametrize("mode", ["impedance", "impedance-ff", "admittance"])
@pytest.mark.parametrize("rest", [0.0, 0.1])  # 0.1: a torque from the first tick (soft start, bumpless)
def test_batch_trajectory_follows_the_sequential_loop(mode: str, rest: float) -> None:
    cfg = sweep.Config(
        mode=mode, estimator="kf_ca_thesis", seconds=0.5, overrides={"environment.rest_angle": rest}
    )
    cell = {"k": 2.0, "b": 0.3, "I": 0.001}
    rows = sequential_rows(cfg, cell)
    loop = batch_loop(cfg, cell, ("omega_true", "tau_out", "count"))
    loop.run(500)
    tr = loop.traces()
    np.testing.assert_array_equal(tr["count"][:, 0], rows[:, INDEX["count"]])
    np.testing.assert_allclose(tr["omega_true"][:, 0], rows[:, INDEX["omega_true"]], atol=1e-9)
    np.testing.assert_allclose(tr["tau_out"][:, 0], rows[:, INDEX["tau_out"]], atol=1e-9)
    assert np.abs(rows[:, INDEX["omega_true"]]).max() > 0.2  # the flick really moved the knob
    if rest:  # the soft start acted: the first ticks' torque climbs at the switch rate
        first = np.abs(rows[:5, INDEX["tau_out"]])
        assert 0.0 < first.max() <= 5 * 2.5 * 1e-3 / 0.05 + 1e-12


@pytest.mark.parametrize(
    ("mode", "passivity", "port"),
    [("impedance", False, "motor"), ("impedance-ff", True, "motor"), ("impedance", True, "transducer")],
)
def test_batch_and_sequential_classify_a_grid_identically(mode: str, passivity: bool, port: str) -> None:
    b = np.array([0.0, 1.0, 2.5, 4.0])
    I = np.array([0.0, 0.003, 0.007, 0.012])
    bb, II = np.meshgrid(b, I)
    cells = {"k": np.full(bb.size, 1.0), "b": bb.ravel(), "I": II.ravel()}
    cfg = sweep.Config(
        mode=mode, estimator="kf_ca_thesis", passivity=passivity, passivity_port=port, seconds=SECONDS
    )
    res = sweep.run(cfg, cells, workers=1)
    seq = np.array(
        [
            bool(sweep.run_sequential(cfg, {"k": 1.0, "b": float(bi), "I": float(Ii)})[0].stable[0])
            for bi, Ii in zip(cells["b"], cells["I"], strict=True)
        ]
    )
    np.testing.assert_array_equal(res.stable, seq)
    assert seq.any()
    assert not seq.all()  # the grid spans the boundary: the comparison can fail


@pytest.mark.parametrize("port", ["motor", "transducer"])
@pytest.mark.parametrize("mode", ["impedance", "impedance-ff", "admittance"])
def test_batch_passivity_controller_follows_the_sequential_one(mode: str, port: str) -> None:
    """A damper the PC acts on: torque, observed energy and added damping tick by tick."""
    cfg = sweep.Config(mode=mode, estimator="kf_ca_thesis", passivity=True, passivity_port=port, seconds=0.5)
    cell = {"k": 1.0, "b": 2.0, "I": 0.001}
    rows = sequential_rows(cfg, cell)
    loop = batch_loop(cfg, cell, ("tau_out", "pc_energy", "pc_damping"))
    loop.run(500)
    tr = loop.traces()
    np.testing.assert_allclose(tr["tau_out"][:, 0], rows[:, INDEX["tau_out"]], atol=1e-9)
    np.testing.assert_allclose(tr["pc_energy"][:, 0], rows[:, INDEX["pc_energy"]], atol=1e-12)
    np.testing.assert_allclose(tr["pc_damping"][:, 0], rows[:, INDEX["pc_damping"]], atol=1e-9)
    assert np.abs(rows[:, INDEX["pc_energy"]]).max() > 0.0  # the observer saw the port


def test_grid_arrays_are_per_point() -> None:
    pset = ParameterSet.default().with_values({"safety.watchdog": False, "estimator.name": "kf_ca"})
    loop = BatchLoop(pset, 3, damping=np.array([0.0, 0.1, 0.2]), hand_inertia=np.array([1e-4, 2e-4, 3e-4]))
    np.testing.assert_array_equal(loop.b, [0.0, 0.1, 0.2])
    np.testing.assert_array_equal(loop.plant.hand_J, [1e-4, 2e-4, 3e-4])
    with pytest.raises(ValueError, match="shape"):
        BatchLoop(pset, 3, damping=np.zeros(4))


def test_refusals() -> None:
    pset = ParameterSet.default().with_values({"safety.watchdog": False, "estimator.name": "lpp"})
    with pytest.raises(ParameterError, match=r"estimator\.name: .*acceleration"):
        BatchLoop(pset, 2, inertia=0.001)
    wall = pset.with_values({"environment.kind": "wall"})
    with pytest.raises(ParameterError, match=r"environment\.kind: 'wall'"):
        BatchLoop(wall, 2)
    cet = pset.with_values({"estimator.name": "cet"})  # no batch version (kf_edge and edge_fit have one)
    with pytest.raises(ParameterError, match="batch"):
        BatchLoop(cet, 2)


class _Spring(modes.Controller):
    """A test mode without a batch version: τ_knob = −θ̂."""

    name = "batchless-spring"
    description = "a test mode the batch loop has no version of"
    code = 42

    def update(self, est: Estimate, tau_meas: float) -> float:
        self.tau_ref = est.position
        return -self.tau_ref


@pytest.mark.parametrize("declares_batch", [False, True])
def test_a_mode_without_a_batch_version_is_refused_by_name(declares_batch: bool) -> None:
    """Refused by name, never run with another mode's law; declaring ``batch`` without a batch
    law (BATCH_LAWS) is refused as well."""
    cls = type("Spring", (_Spring,), {"batch": declares_batch})
    registry.register(cls)
    try:
        pset = ParameterSet.default().with_values(
            {"safety.watchdog": False, "controller.mode": "batchless-spring"}
        )
        with pytest.raises(
            ParameterError,
            match=r"controller\.mode: 'batchless-spring' has no batch-loop version "
            r"\(the batch loop runs impedance, impedance-ff, admittance\)",
        ):
            BatchLoop(pset, 2)
    finally:
        registry.unregister("batchless-spring")
    for mode, law in (("impedance", "_impedance"), ("impedance-ff", "_force_feedback")):
        loop = BatchLoop(pset.with_values({"controller.mode": mode}), 2)
        assert loop._law.__name__ == law  # each known mode runs its own law


def test_force_feedback_runs_its_own_law_on_the_batch() -> None:
    """Force feedback differs from open-loop impedance where τ_meas ≠ τ_ref (K_p ≠ 0): the batch
    does not fall through to one law for every mode."""
    cfg = sweep.Config(mode="impedance-ff", estimator="kf_ca_thesis", seconds=0.3)
    case = cfg.operator()
    outs = {}
    for mode in ("impedance", "impedance-ff"):
        loop = BatchLoop(
            cfg.pset().with_values({"controller.mode": mode}),
            1,
            stiffness=2.0,
            hand_inertia=case.hand_inertia,
            grasp_damping=case.grasp_damping,
            grasp_stiffness=case.grasp_stiffness,
            script=case.script(),
            record=("tau_ref", "tau_meas", "tau_cmd"),
        )
        loop.run(300)
        outs[mode] = loop.traces()
    imp, ff = outs["impedance"], outs["impedance-ff"]
    np.testing.assert_array_equal(imp["tau_cmd"], -imp["tau_ref"])
    kp = cfg.pset().controller.kp_force
    np.testing.assert_array_equal(ff["tau_cmd"], -(ff["tau_ref"] + kp * (ff["tau_ref"] - ff["tau_meas"])))
    assert np.abs(ff["tau_cmd"] + ff["tau_ref"]).max() > 1e-3  # the feedback term acted
