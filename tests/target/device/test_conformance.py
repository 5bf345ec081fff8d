"""Every device backend passes the one conformance suite (hapticbox.target.device.conformance).

Each installed backend enters with a factory and a way to raise its fault
and e-stop lines (on hardware, a test jig; on the simulator, fault
injection). The suite itself is also checked: it must catch a backend that
breaks the contract.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import pytest
from hapticbox.common.errors import ConformanceError
from hapticbox.common.params import ParameterSet
from hapticbox.target.device import conformance, registry
from hapticbox.target.device.base import Device, DeviceReading
from hapticbox.target.device.sim import SimDevice


@dataclass
class Backend:
    name: str
    make: Callable[[], Device]
    raise_line: conformance.RaiseLine | None


def _sim_line(dev: Device, line: str, on: bool) -> None:
    if not isinstance(dev, SimDevice):
        raise TypeError(dev)
    dev.inject(line, on)


def _from_registry(name: str, **fields: object) -> Callable[[], Device]:
    def make() -> Device:
        pset = ParameterSet.default().with_values({"device.name": name, **fields})
        dev = registry.create(pset)
        dev.open()
        return dev

    return make


BACKENDS = [Backend("sim", _from_registry("sim", **{"sim.operator.script": "release"}), _sim_line)]


def test_every_builtin_backend_is_in_the_suite() -> None:
    builtin = {n for n, b in registry.backends().items() if b.source == "hapticbox"}
    assert builtin <= {b.name for b in BACKENDS}


@pytest.mark.parametrize("check", conformance.names())
@pytest.mark.parametrize("backend", BACKENDS, ids=lambda b: b.name)
def test_conformance(backend: Backend, check: str) -> None:
    assert conformance.run(check, backend.make, backend.raise_line) == "passed"


def test_check_reports_every_check_and_skips_without_a_jig() -> None:
    report = conformance.check(BACKENDS[0].make)
    assert [n for n, _ in report.results] == conformance.names()
    skipped = [n for n, r in report.results if r.startswith("skipped")]
    assert skipped == ["amp-fault line: fault with safe outputs", "e-stop line: fault with safe outputs"]
    assert not report.passed  # a skip is not a pass
    assert conformance.check(BACKENDS[0].make, _sim_line).passed


class _Careless(SimDevice):
    """Breaks the contract: a new reading object every read."""

    def _read(self) -> DeviceReading:
        super()._read()
        return self._reading.copy()


class _Leaky(SimDevice):
    """Breaks the contract: close() forgets to zero the outputs."""

    def close(self) -> None:
        pass


@pytest.mark.parametrize(
    ("cls", "check", "match"),
    [
        (_Careless, "read fills one preallocated reading", "preallocated"),
        (_Leaky, "optional hooks", "close\\(\\) left outputs on"),
    ],
)
def test_the_suite_catches_a_broken_backend(cls: type[SimDevice], check: str, match: str) -> None:
    def make() -> Device:
        dev = cls()
        dev.backend = "broken"
        return dev

    with pytest.raises(ConformanceError, match=f"broken: {check}: .*{match}"):
        conformance.run(check, make)
