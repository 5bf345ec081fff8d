"""The linearised sampled loop (host/zwidth/theory.py) against the simulator, friction-free.

With Coulomb friction off and a 10^8-count encoder the simulated Haptic Box is the
linear plant the model describes, so its stability boundary must be the model's:
for each of three estimators and two operator cases, a cell 10 % inside the model's
b_max, I_max and k_max decays on the batch loop and a cell 10 % beyond grows
(judged by the envelope's growth over the last two of 4 s, theory.growth).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.host.zwidth import sweep, theory

FRICTION_FREE = {
    "sim.plant.motor_friction": 0.0,
    "sim.plant.chain_friction": 0.0,
    "sim.plant.encoder_counts": 100000000,
}


@pytest.mark.parametrize("case", ["firm", "light"])
@pytest.mark.parametrize("estimator", ["kf_ca_thesis", "kf_ca", "lpp"])
def test_the_friction_free_simulator_is_within_10_percent_of_the_linear_model(
    estimator: str, case: str
) -> None:
    cfg = sweep.Config(mode="impedance", estimator=estimator, case=case, overrides=FRICTION_FREE)
    model = theory.model_limits(cfg)
    axes = [("b", model.b_max), ("k", model.k_max)]
    if estimator != "lpp":
        axes.append(("I", model.I_max))
    else:
        assert math.isnan(model.I_max)  # lpp gives no acceleration: no inertia to render
    cells: dict[str, list[float]] = {"k": [], "b": [], "I": []}
    for axis, limit in axes:
        assert 0.0 < limit < math.inf
        for f in (0.9, 1.1):
            for name in cells:
                cells[name].append(f * limit if name == axis else 0.0)
    g, late = theory.growth(cfg, {n: np.array(v) for n, v in cells.items()})
    stable = (g < 1.0) | (late < theory.REST_RMS)
    for i, (axis, limit) in enumerate(axes):
        inside, beyond = 2 * i, 2 * i + 1
        assert stable[inside], f"{axis} = 0.9 × {limit:.4g} grows (growth {g[inside]:.3f})"
        assert not stable[beyond], f"{axis} = 1.1 × {limit:.4g} decays (growth {g[beyond]:.3f})"
        assert late[inside] > 0.0  # the flick moved the knob: the verdict is about a moving knob


def test_the_model_sees_friction_the_simulator_does_not() -> None:
    """With the default Coulomb friction the simulator renders stiffer springs than the linear loop
    allows (friction damps and holds the knob: the model is not friction's), but with issue 15's
    criterion (pushes up to ~1 N·m, decay) by less than 2× (60 vs 40.1 firm; the old single-flick
    criterion gave 130, 3.2×)."""
    cfg = sweep.Config(mode="impedance", estimator="kf_ca_thesis", case="firm")
    k_model = theory.model_limits(cfg).k_max
    from hapticbox.host.zwidth import limits

    k_sim = limits.limits(cfg, b_values=np.array([0.0]), I_values=np.array([0.0])).k_max
    assert k_model < k_sim < 2.0 * k_model


def test_colgate_schenkel_bound() -> None:
    T = 1e-3
    assert theory.passivity_k(0.0, 0.041, T)[()] == pytest.approx(82.0)
    assert theory.passivity_k(0.02, 0.041, T)[()] == pytest.approx(42.0)
    assert theory.passivity_k(0.05, 0.041, T)[()] == 0.0
    cfg = sweep.Config(case="firm")
    assert theory.physical_damping(cfg) == pytest.approx(0.001 + 0.04)
    assert theory.physical_damping(sweep.Config(case="released")) == pytest.approx(0.001)


def test_refusals_name_the_field() -> None:
    with pytest.raises(ParameterError, match="controller.mode"):
        theory.model_limits(sweep.Config(mode="admittance"))
    with pytest.raises(ParameterError, match="sim.plant"):
        theory.model_limits(sweep.Config(overrides={"sim.plant.chain_compliance": True}))


def test_overlay_lines_on_a_1d_and_a_2d_map() -> None:
    from hapticbox.host.zwidth import grid

    cfg = sweep.Config(mode="impedance", estimator="lpp", case="firm")
    one = theory.overlay(cfg, grid.parse("k=0:150:4"))
    (cs_label, cs_x, _), (lin_label, lin_x, _) = one.lines
    assert "Colgate" in cs_label
    assert cs_x[0] == pytest.approx(2 * 0.041 / 1e-3)
    assert "linear" in lin_label
    assert lin_x[0] == pytest.approx(theory.model_limits(cfg).k_max)
    two = theory.overlay(cfg, grid.parse("k=0:150:4,b=0:3:4"))
    (_, cx, cy), (_, lx, ly) = two.lines
    assert cx[0] == pytest.approx(82.0)
    assert cy[0] == 0.0
    assert cy[-1] == pytest.approx(0.041)
    assert cx[-1] == pytest.approx(0.0)
    assert ly[0] == 0.0
    assert lx[0] == pytest.approx(lin_x[0])  # at b = 0 the curve is the 1-D limit
    assert len(lx) == len(ly) > 3
    adm = theory.overlay(sweep.Config(mode="admittance"), grid.parse("k=0:150:4"))
    assert len(adm.lines) == 1  # the passivity bound only
    assert "impedance only" in adm.notes[0]


def test_cli_theory_and_rate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hapticbox.host.cli.main import main

    args = ["zwidth", "--estimator", "lpp", "--grid", "k=0:150:3", "--seconds", "0.6", "--workers", "1"]
    assert main([*args, "-o", str(tmp_path / "plain")]) == 0
    assert main([*args, "--theory", "-o", str(tmp_path / "theory")]) == 0
    plain = (tmp_path / "plain" / "zwidth.png").read_bytes()
    drawn = (tmp_path / "theory" / "zwidth.png").read_bytes()
    assert drawn[:8] == b"\x89PNG\r\n\x1a\n"
    assert drawn != plain  # the boundaries were drawn
    assert main([*args, "--rate", "2000", "-o", str(tmp_path / "fast")]) == 0
    head = (tmp_path / "fast" / "zwidth.csv").read_text()
    assert "2000 Hz" in head
    capsys.readouterr()
    for cmd in (["zwidth", "--grid", "k=0:1:2", "-o", str(tmp_path)], ["stability"]):
        with pytest.raises(SystemExit):
            main([*cmd, "--rate", "10"])
        assert "--rate" in capsys.readouterr().err


def test_rate_rederives_the_estimators_for_the_period() -> None:
    assert sweep.Config(rate=2000.0).pset().loop.rate == 2000.0
    s = sweep.at_rate("kf_ca_thesis", {}, 10000.0)
    assert s["accel_lag"] == 200  # the second difference still spans 20 ms
    assert s["q"] == pytest.approx(0.1 * math.sqrt(0.1))
    assert sweep.at_rate("kf_ca", {}, 5000.0)["q"] == pytest.approx(20.0 * 0.2)
    assert sweep.at_rate("kf_ca", {"q": 7.0}, 5000.0)["q"] == 7.0  # the user's own value is kept
    assert sweep.at_rate("lpp", {}, 5000.0) == {}
    pset = sweep.Config(estimator="kf_ca_thesis", rate=5000.0).pset()
    assert pset.estimator.settings["accel_lag"] == 100
