"""What a fit refuses, and what a free knob alone can and cannot tell."""

from __future__ import annotations

import numpy as np
import pytest
from hapticbox.common.errors import IdentificationError
from hapticbox.common.params import ParameterSet
from hapticbox.host.identify import fit, session, signals
from hapticbox.host.identify.driver import Record, SimPlayer, nominal_torque_per_volt
from hapticbox.target.device.plant import PlantModel


def _record(seconds: float, u: np.ndarray | None = None, count: np.ndarray | None = None) -> Record:
    x = signals.design(torque_limit=2.5, velocity_limit=30.0)
    n = int(seconds * 1000)
    t = np.arange(n) * 1e-3
    uu = np.sin(2 * np.pi * 10 * t) if u is None else u
    cc = (1000 * np.sin(2 * np.pi * 10 * t)).astype(np.int64) if count is None else count
    return Record(
        t=t,
        tau_cmd=uu * -0.274,
        u=uu,
        count=cc,
        edge_time=np.full(n, np.nan),
        transducer=None,
        period=1e-3,
        counts_per_rev=14222.2,
        torque_per_volt_declared=-0.274,
        excitation=x,
    )


def test_too_short_a_record_is_refused() -> None:
    with pytest.raises(IdentificationError, match=r"free record: 500 samples \(0.50 s\) is too short"):
        fit.identify(_record(0.5))


def test_a_constant_signal_is_refused() -> None:
    with pytest.raises(IdentificationError, match="the reference u is constant"):
        fit.identify(_record(5.0, u=np.full(5000, 0.3)))


def test_a_knob_that_did_not_move_is_refused() -> None:
    with pytest.raises(IdentificationError, match="the knob did not move"):
        fit.identify(_record(5.0, count=np.zeros(5000, dtype=np.int64)))


def test_a_held_record_as_the_free_one_is_refused() -> None:
    held = signals.design(torque_limit=2.5, velocity_limit=30.0, held=True)
    r = _record(5.0)
    with pytest.raises(IdentificationError, match="it is a held play"):
        fit.identify(Record(**{**{f: getattr(r, f) for f in r.__slots__}, "excitation": held}))


@pytest.mark.slow
def test_without_a_transducer_only_ratios_are_measured() -> None:
    pset = ParameterSet.default().with_values(
        {
            "sim.seed": 7,
            "sim.plant.amp_gain": -0.7,
            "sim.plant.viscous_friction": 0.002,
            "sim.plant.rotor_inertia": 1.6e-5,
        }
    )
    player = SimPlayer(pset.sim, transducer=False)
    ident, _, held = session.run(player, pset, held=False)
    assert held is None
    assert ident.absolute == "none"
    assert ident.inertia is None
    assert ident.torque_per_volt is None
    assert ident.knob_inertia is None
    assert any("only K_τ/J" in n for n in ident.notes)
    m = PlantModel(pset.sim)
    J = sum(m.J)
    assert ident.ratios["K/J"].value == pytest.approx(m.torque_per_volt() / J, rel=0.02)
    assert ident.ratios["b/J"].value == pytest.approx(0.002 / J, rel=0.05)
    fc = pset.sim.plant.motor_friction + pset.sim.plant.chain_friction
    assert ident.ratios["f+/J"].value == pytest.approx(fc / J, rel=0.05)
    # an assumed torque per volt gives absolute values, marked as assumed (here: off by the gain)
    free = _free_from(player, pset)
    assumed = fit.identify(free, assume_torque_per_volt=nominal_torque_per_volt())
    assert assumed.absolute == "assumed"
    assert assumed.inertia is not None
    assert assumed.inertia.value == pytest.approx(
        J * nominal_torque_per_volt() / m.torque_per_volt(), rel=0.03
    )


def _free_from(player: SimPlayer, pset: ParameterSet) -> Record:
    free_x, _ = session.plays(pset)
    return player.play(free_x)
