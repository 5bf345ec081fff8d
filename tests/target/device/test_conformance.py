"""Every device backend passes the one conformance suite (hapticbox.target.device.conformance).

Each installed backend enters with a factory and a way to raise its fault
and e-stop lines (on hardware, a test jig; on the simulator, fault
injection). The suite itself is also checked: it must catch a backend that
breaks the contract.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from hapticbox.common.errors import ConformanceError
from hapticbox.common.params import ParameterSet
from hapticbox.target.device import conformance, registry, wire
from hapticbox.target.device.base import Device, DeviceReading
from hapticbox.target.device.emulator import Emulator
from hapticbox.target.device.serial_device import SerialDevice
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
#: backends whose suite needs a device running beside the test: built by the fixture below
DEVICES = ["serial"]


@pytest.fixture(params=[*(b.name for b in BACKENDS), *DEVICES])
def backend(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Backend]:
    name: str = request.param
    if name != "serial":
        yield next(b for b in BACKENDS if b.name == name)
        return
    # the serial backend against the firmware core in software-in-the-loop, on a real pty
    emu = Emulator(
        ParameterSet.default().with_values({"sim.operator.script": "release"}), link=tmp_path / "link"
    ).start()
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)  # the device thread shares this process's GIL
    try:
        # generous device-side timings: the suite's steps are slower than a loop's ticks
        yield Backend(
            "serial",
            _from_registry(
                "serial",
                **{
                    "device.arg": str(tmp_path / "link"),
                    "device.settings.watchdog_ms": 1000.0,
                    "device.settings.stall_periods": 500,
                },
            ),
            lambda dev, line, on: _emulator_line(emu, dev, line, on),
        )
    finally:
        sys.setswitchinterval(old)
        emu.close()


def _emulator_line(emu: Emulator, dev: Device, line: str, on: bool) -> None:
    """Raise or clear a line in the plant, and wait until the device has sent two samples that
    show it (a backend serves the newest sample it has)."""
    if isinstance(dev, SerialDevice) and not dev.streaming:
        dev.start_stream()  # the jig needs samples flowing (the loop's clock starts them)
    emu.inject(line, on)
    bit = wire.Status.ESTOP if line == "estop" else wire.Status.AMP_FAULT
    deadline = time.monotonic() + 30.0
    while bool(emu.status & bit) != on:
        if time.monotonic() > deadline:
            pytest.fail(f"the emulator never showed {line}={on}")
        time.sleep(0.001)
    n = emu.counters()["samples"]
    while emu.counters()["samples"] < n + 2:
        if time.monotonic() > deadline:
            pytest.fail("the emulator stopped streaming")
        time.sleep(0.001)


def test_every_builtin_backend_is_in_the_suite() -> None:
    builtin = {n for n, b in registry.backends().items() if b.source == "hapticbox"}
    assert builtin <= {b.name for b in BACKENDS} | set(DEVICES)


@pytest.mark.parametrize("check", conformance.names())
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
