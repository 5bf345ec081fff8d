"""The registry's "gives acceleration" declarations cannot lie: every estimator is run, with its
default settings and with every value of each integer ``order`` and each choice of a string
setting, and gives a finite θ̈ exactly when the registry says it does."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from hapticbox.common.settings import SettingValue
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.base import EncoderSpec


def _variants() -> Iterator[tuple[str, dict[str, SettingValue]]]:
    for info in registry.available():
        yield info.name, {}
        for s in info.settings:
            if s.name == "impl":
                continue  # the filterpy reference is checked against the fast path elsewhere
            if s.kind == "int" and s.name == "order":
                assert s.minimum is not None
                assert s.maximum is not None
                for v in range(int(s.minimum), int(s.maximum) + 1):
                    yield info.name, {s.name: v}
            elif s.kind == "str":
                for c in s.choices:
                    yield info.name, {s.name: c}


def _runs_with_acceleration(name: str, settings: dict[str, SettingValue]) -> bool:
    """Feed a steady ramp, then a speed-up (an edge every 3, then every 2 ticks), with edge time
    stamps: does any tick give a finite θ̈?"""
    spec = EncoderSpec()
    est = registry.make(name, spec, settings)
    r = DeviceReading()
    count = 0
    for k in range(1, 1500):
        r.t = k * spec.period
        if k % (3 if k < 700 else 2) == 0:
            count += 1
            r.count = count
            r.edge_count = count
            r.edge_ticks = round(r.t * spec.timebase_hz)
        if math.isfinite(est.update(r).acceleration):
            return True
    return False


@pytest.mark.parametrize(("name", "settings"), list(_variants()))
def test_the_declaration_matches_what_the_estimator_does(
    name: str, settings: dict[str, SettingValue]
) -> None:
    declared = registry.gives_acceleration(name, settings)
    assert _runs_with_acceleration(name, settings) == declared, (
        name,
        settings,
        registry.info(name).acceleration,
    )


def test_every_estimator_declares_it_in_its_listing() -> None:
    texts = {i.name: i.acceleration for i in registry.available()}
    assert texts["kf_ca"] == "yes"
    assert texts["kf_cv"] == "no"
    assert texts["bde"] == "when order >= 2"
    assert texts["kf_edge"] == "when model = 'ca'"
    assert not registry.gives_acceleration("no-such-estimator")


def test_hbox_estimators_says_it(capsys: pytest.CaptureFixture[str]) -> None:
    from hapticbox.host.cli.main import main

    assert main(["estimators"]) == 0
    out = capsys.readouterr().out
    assert "\nbde: " in out
    assert "[gives acceleration: when order >= 2]" in out
