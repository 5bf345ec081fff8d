"""The identification against the simulator's truth: random plants (not the defaults), rigid and
chain-compliant, three seeds each. Tolerances from issue 12: J, b and f_c within 5 %, torque
per volt within 2 %, the compliant mode's frequency within 10 %."""

from __future__ import annotations

import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.host.identify import session, twin

pytestmark = pytest.mark.slow

CASES = [(seed, chain) for chain in (False, True) for seed in (1, 2, 3)]


def _rel(value: float, truth: float) -> float:
    return abs(value / truth - 1.0)


@pytest.mark.parametrize(("seed", "chain"), CASES)
def test_rigid_body_figures_within_tolerance(identified, seed: int, chain: bool) -> None:
    pset, out = identified.get(seed, chain)
    tr = session.truth(pset)
    i = out.identified
    assert i.absolute == "held"
    assert i.inertia is not None
    assert i.torque_per_volt is not None
    assert i.viscous is not None
    assert i.coulomb_pos is not None
    assert i.coulomb_neg is not None
    assert _rel(i.inertia.value, tr["J"]) < 0.05, (i.inertia, tr["J"])
    assert _rel(i.viscous.value, tr["b"]) < 0.05, (i.viscous, tr["b"])
    assert _rel(i.coulomb_pos.value, tr["f_c"]) < 0.05, (i.coulomb_pos, tr["f_c"])
    assert _rel(i.coulomb_neg.value, tr["f_c"]) < 0.05, (i.coulomb_neg, tr["f_c"])
    assert _rel(i.torque_per_volt.value, tr["K"]) < 0.02, (i.torque_per_volt, tr["K"])
    # not in the list; looser, but they must be in the right place
    assert _rel(i.lag.value, tr["lag"]) < 0.15, (i.lag, tr["lag"])
    for b in (i.breakaway_pos, i.breakaway_neg):
        assert b is not None
        if not chain:
            assert _rel(b.value, tr["breakaway"]) < 0.10, (b, tr["breakaway"])
        else:
            # per body: the rotor breaks away first and its momentum frees the sprocket below
            # the sum of the stictions, which is only the rigid plant's figure: an upper bound
            assert 0.95 * tr["f_c"] <= b.value <= 1.05 * tr["breakaway"], (b, tr["f_c"], tr["breakaway"])


@pytest.mark.parametrize(("seed", "chain"), CASES)
def test_compliant_mode_found_when_there_and_only_then(identified, seed: int, chain: bool) -> None:
    pset, out = identified.get(seed, chain)
    mode = out.identified.mode
    if not chain:
        assert mode is None
        return
    tr = session.truth(pset)
    assert mode is not None
    assert _rel(mode.frequency.value, tr["f_n"]) < 0.10, (mode.frequency, tr["f_n"])
    assert mode.stiffness is not None
    assert _rel(mode.stiffness.value, tr["k"]) < 0.25, (mode.stiffness, tr["k"])


@pytest.mark.parametrize(("seed", "chain"), CASES)
def test_confidence_intervals_are_finite_and_positive(identified, seed: int, chain: bool) -> None:
    _, out = identified.get(seed, chain)
    i = out.identified
    for e in (i.inertia, i.torque_per_volt, i.viscous, i.coulomb_pos, i.coulomb_neg, i.lag, i.knob_inertia):
        assert e is not None
        assert 0.0 < e.se < abs(e.value), e


@pytest.mark.parametrize(("seed", "chain"), [(1, False), (2, True)])
def test_fragment_loads_and_its_twin_reproduces_the_response(identified, seed: int, chain: bool) -> None:
    pset, out = identified.get(seed, chain)
    alone = ParameterSet.from_toml(out.fragment)  # merged onto the defaults
    fields = twin.plant_fields(out.identified, pset)
    for key, value in fields.items():
        assert getattr(alone.sim.plant, key) == pytest.approx(value, rel=1e-12), key
        assert getattr(out.twin.sim.plant, key) == pytest.approx(value, rel=1e-12), key
    assert out.twin.sim.plant.chain_compliance is chain
    # the twin's replay of the same excitation: velocity error a few percent of the motion
    assert out.error < 0.03
    # and the default plant's replay is measurably worse (the check can fail)
    default_twin = twin.replay(ParameterSet.default().with_values({"sim.seed": pset.sim.seed}), out.free)
    assert twin.response_error(out.free, default_twin) > 2.0 * out.error


def test_report_has_every_figure_and_the_png(identified, tmp_path) -> None:
    pset, out = identified.get(2, True)
    png = tmp_path / "r.png"
    twin.figure(out.free, out.replay, png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = twin.report(
        out.identified, fragment_text=out.fragment, error=out.error, truth=session.truth(pset), png="r.png"
    )
    for needle in ("K_τ", "f_n", "± ", "[sim.plant]", "r.png", "twin replay", "simulator's truth"):
        assert needle in text, needle
