"""The one conformance test every device backend passes.

A backend enters this suite by adding a :class:`Backend` to ``BACKENDS``: a
factory and a way to raise its fault and e-stop lines (on hardware, a test
jig; on the simulator, fault injection).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import pytest
from hapticbox.common.errors import DeviceStateError
from hapticbox.target.device.base import Device, DeviceReading, Lifecycle
from hapticbox.target.device.sim import SimDevice

from .conftest import make_device


@dataclass
class Backend:
    name: str
    make: Callable[[], Device]
    raise_line: Callable[[Device, str, bool], None]  # (device, "amp-fault" | "estop", on)


def _sim_line(dev: Device, line: str, on: bool) -> None:
    assert isinstance(dev, SimDevice)
    dev.inject(line, on)


BACKENDS = [Backend("sim", lambda: make_device(), _sim_line)]


@pytest.fixture(params=BACKENDS, ids=lambda b: b.name)
def backend(request: pytest.FixtureRequest) -> Backend:
    b: Backend = request.param
    return b


def test_starts_inactive_and_refuses_writes(backend: Backend) -> None:
    dev = backend.make()
    assert dev.lifecycle is Lifecycle.INACTIVE
    with pytest.raises(DeviceStateError, match="write refused: device is inactive"):
        dev.write_reference(1.0)
    with pytest.raises(DeviceStateError, match="write refused: device is inactive"):
        dev.write_enable(True)
    assert dev.output_reference == 0.0
    assert dev.output_enable is False


def test_describes_itself(backend: Backend) -> None:
    dev = backend.make()
    assert dev.counts_per_rev > 0
    assert dev.timebase_hz > 0
    assert dev.reference_limit > 0
    assert dev.transducer_gain > 0
    assert dev.torque_per_volt != 0


def test_active_accepts_writes_and_clips_the_reference(backend: Backend) -> None:
    dev = backend.make()
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(1e6)
    assert dev.output_reference == dev.reference_limit
    dev.write_reference(-1e6)
    assert dev.output_reference == -dev.reference_limit
    with pytest.raises(DeviceStateError, match="NaN"):
        dev.write_reference(float("nan"))
    assert dev.output_reference == -dev.reference_limit


def test_deactivate_makes_outputs_safe(backend: Backend) -> None:
    dev = backend.make()
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(2.0)
    dev.deactivate()
    assert dev.lifecycle is Lifecycle.INACTIVE
    assert dev.output_reference == 0.0
    assert dev.output_enable is False
    with pytest.raises(DeviceStateError, match="inactive"):
        dev.write_reference(1.0)


def test_read_fills_one_preallocated_reading(backend: Backend) -> None:
    dev = backend.make()
    r1 = dev.read()
    t1 = r1.t
    r2 = dev.read()
    assert r1 is r2
    assert isinstance(r2, DeviceReading)
    assert r2.t > t1
    assert isinstance(r2.count, int)
    assert isinstance(r2.edge_count, int)
    assert isinstance(r2.edge_ticks, int)
    assert isinstance(r2.transducer_v, float)
    assert r2.amp_fault is False
    assert r2.estop is False
    copy = r2.copy()
    dev.read()
    assert copy is not r2
    assert copy.t < r2.t


@pytest.mark.parametrize("line", ["amp-fault", "estop"])
def test_a_fault_line_moves_to_fault_with_safe_outputs(backend: Backend, line: str) -> None:
    dev = backend.make()
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(3.0)
    backend.raise_line(dev, line, True)
    r = dev.read()
    assert (r.amp_fault if line == "amp-fault" else r.estop) is True
    assert dev.lifecycle is Lifecycle.FAULT
    assert dev.output_reference == 0.0
    assert dev.output_enable is False
    with pytest.raises(DeviceStateError, match="write refused: device is fault"):
        dev.write_reference(1.0)
    with pytest.raises(DeviceStateError, match="cannot activate: device is in fault"):
        dev.activate()
    with pytest.raises(DeviceStateError, match="still asserted"):
        dev.clear_fault()
    backend.raise_line(dev, line, False)
    dev.read()
    dev.clear_fault()
    assert dev.lifecycle is Lifecycle.INACTIVE
    dev.activate()
    assert dev.lifecycle is Lifecycle.ACTIVE


def test_software_fault_latches_until_cleared(backend: Backend) -> None:
    dev = backend.make()
    dev.activate()
    dev.fault("test")
    assert dev.lifecycle is Lifecycle.FAULT
    assert dev.fault_reason == "test"
    dev.fault("second")
    assert dev.fault_reason == "test"
    dev.clear_fault()
    assert dev.lifecycle is Lifecycle.INACTIVE
