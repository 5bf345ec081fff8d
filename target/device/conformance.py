"""The device conformance suite, as a public helper every backend runs in its own tests.

::

    from hapticbox.target.device import conformance

    def test_my_backend_conforms():
        report = conformance.check(lambda: MyDevice(...), raise_line=my_jig)
        assert report.passed  # every check ran and passed (skips are listed with why)

or one pytest test per check::

    @pytest.mark.parametrize("name", conformance.names())
    def test_conformance(name):
        conformance.run(name, make, raise_line)

``make`` returns a new, *opened* device each call (the suite closes it).
``raise_line(device, line, on)`` raises or clears the ``"amp-fault"`` or
``"estop"`` line (on hardware, a test jig; on the simulator, fault
injection); without it the fault-line check is skipped, and the report says
so. A failed check raises :class:`~hapticbox.common.errors.ConformanceError`
naming the check and what was wrong.

What is checked: the lifecycle (INACTIVE at start, writes refused outside
ACTIVE, deactivate and fault make the outputs safe, a fault latches until
cleared, clearing refused while a line is asserted), the reference clipped
to the device's range and NaN refused, one preallocated reading per read
with increasing time and the documented types, the device's description of
itself, and the optional hooks (commit in every state, prepare of an
unchanged set, ground truth, close leaving the outputs safe).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from hapticbox.common.errors import ConformanceError, DeviceStateError
from hapticbox.common.params import ParameterSet
from hapticbox.target.device.base import Device, DeviceInfo, DeviceReading, GroundTruth, Lifecycle

Factory = Callable[[], Device]
RaiseLine = Callable[[Device, str, bool], None]


class _SkipError(Exception):
    pass


def _expect(cond: bool, what: str) -> None:
    if not cond:
        raise ConformanceError(what)


def _refused(fn: Callable[[], object], match: str, what: str) -> None:
    try:
        fn()
    except DeviceStateError as e:
        _expect(match in str(e), f"{what}: refused, but the message {str(e)!r} lacks {match!r}")
        return
    raise ConformanceError(f"{what}: not refused")


# --------------------------------------------------------------------------- the checks
def _starts_inactive_and_refuses_writes(dev: Device, raise_line: RaiseLine | None) -> None:
    _expect(dev.lifecycle is Lifecycle.INACTIVE, f"a new device is {dev.lifecycle.value}, not inactive")
    _refused(
        lambda: dev.write_reference(1.0), "write refused: device is inactive", "reference while inactive"
    )
    _refused(lambda: dev.write_enable(True), "write refused: device is inactive", "enable while inactive")
    _expect(dev.output_reference == 0.0 and dev.output_enable is False, "outputs not safe at start")


def _describes_itself(dev: Device, raise_line: RaiseLine | None) -> None:
    for name in ("counts_per_rev", "timebase_hz", "reference_limit", "transducer_gain"):
        v = getattr(dev, name)
        _expect(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, f"{name} = {v!r}: must be > 0")
    _expect(
        math.isfinite(dev.torque_per_volt) and dev.torque_per_volt != 0, "torque_per_volt is 0 or not finite"
    )
    info = dev.info()
    _expect(isinstance(info, DeviceInfo), f"info() returned {type(info).__name__}")
    _expect(info.counts_per_rev == dev.counts_per_rev, "info().counts_per_rev differs from the device's")
    _expect(info.torque_per_volt == dev.torque_per_volt, "info().torque_per_volt differs from the device's")
    _expect(info.paced == dev.paced, "info().paced differs from the device's")
    _expect(bool(dev.backend), "backend name is empty")


def _active_accepts_writes_and_clips(dev: Device, raise_line: RaiseLine | None) -> None:
    dev.activate()
    dev.write_enable(True)
    dev.commit()
    dev.write_reference(1e6)
    _expect(dev.output_reference == dev.reference_limit, f"+1e6 V gave {dev.output_reference!r}")
    dev.write_reference(-1e6)
    _expect(dev.output_reference == -dev.reference_limit, f"-1e6 V gave {dev.output_reference!r}")
    dev.commit()
    _refused(lambda: dev.write_reference(math.nan), "NaN", "a NaN reference")
    _expect(dev.output_reference == -dev.reference_limit, "a refused NaN changed the output")


def _deactivate_makes_outputs_safe(dev: Device, raise_line: RaiseLine | None) -> None:
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(0.2 * dev.reference_limit)
    dev.commit()
    dev.deactivate()
    _expect(dev.lifecycle is Lifecycle.INACTIVE, f"deactivate left {dev.lifecycle.value}")
    _expect(dev.output_reference == 0.0 and dev.output_enable is False, "deactivate left outputs on")
    _refused(lambda: dev.write_reference(1.0), "inactive", "reference after deactivate")
    dev.commit()


def _read_fills_one_preallocated_reading(dev: Device, raise_line: RaiseLine | None) -> None:
    r1 = dev.read()
    dev.commit()
    t1 = r1.t
    r2 = dev.read()
    dev.commit()
    _expect(r1 is r2, "read() returned a new object: it must refill one preallocated DeviceReading")
    _expect(isinstance(r2, DeviceReading), f"read() returned {type(r2).__name__}")
    _expect(r2.t > t1, f"time did not increase between reads ({t1!r} → {r2.t!r})")
    for name in ("count", "edge_count", "edge_ticks"):
        _expect(isinstance(getattr(r2, name), int), f"reading.{name} is not an int")
    _expect(isinstance(r2.transducer_v, float), "reading.transducer_v is not a float")
    _expect(r2.amp_fault is False and r2.estop is False, "a line is asserted on a healthy device")
    copy = r2.copy()
    dev.read()
    dev.commit()
    _expect(copy is not r2 and copy.t < r2.t, "copy() is not detached")


def _fault_line(line: str) -> Callable[[Device, RaiseLine | None], None]:
    def check(dev: Device, raise_line: RaiseLine | None) -> None:
        if raise_line is None:
            raise _SkipError("no raise_line given")
        dev.activate()
        dev.write_enable(True)
        dev.write_reference(0.3 * dev.reference_limit)
        dev.commit()
        raise_line(dev, line, True)
        r = dev.read()
        dev.commit()
        _expect((r.amp_fault if line == "amp-fault" else r.estop) is True, f"the {line} line was not read")
        _expect(dev.lifecycle is Lifecycle.FAULT, f"an asserted {line} line left {dev.lifecycle.value}")
        _expect(dev.output_reference == 0.0 and dev.output_enable is False, f"{line}: outputs not safe")
        _refused(lambda: dev.write_reference(1.0), "write refused: device is fault", f"reference in {line}")
        _refused(dev.activate, "cannot activate: device is in fault", f"activate in {line}")
        _refused(dev.clear_fault, "still asserted", f"clear_fault with {line} asserted")
        raise_line(dev, line, False)
        dev.read()
        dev.commit()
        dev.clear_fault()
        _expect(dev.lifecycle is Lifecycle.INACTIVE, f"clear_fault left {dev.lifecycle.value}")
        dev.activate()
        _expect(dev.lifecycle is Lifecycle.ACTIVE, "cannot activate after clearing")

    return check


def _software_fault_latches(dev: Device, raise_line: RaiseLine | None) -> None:
    dev.activate()
    dev.fault("conformance")
    _expect(dev.lifecycle is Lifecycle.FAULT and dev.fault_reason == "conformance", "fault() did not latch")
    dev.fault("second")
    _expect(dev.fault_reason == "conformance", "a second fault() replaced the first reason")
    dev.commit()
    dev.clear_fault()
    _expect(dev.lifecycle is Lifecycle.INACTIVE, f"clear_fault left {dev.lifecycle.value}")


def _optional_hooks(dev: Device, raise_line: RaiseLine | None) -> None:
    pset = ParameterSet.default()
    _expect(dev.prepare(pset, pset) is None, "prepare() of an unchanged set must return None")
    g = dev.ground_truth()
    _expect(g is None or isinstance(g, GroundTruth), f"ground_truth() returned {type(g).__name__}")
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(0.1 * dev.reference_limit)
    dev.commit()
    dev.close()
    _expect(dev.output_reference == 0.0 and dev.output_enable is False, "close() left outputs on")
    _refused(lambda: dev.write_reference(1.0), "write refused", "a write after close()")


CHECKS: dict[str, Callable[[Device, RaiseLine | None], None]] = {
    "starts inactive and refuses writes": _starts_inactive_and_refuses_writes,
    "describes itself": _describes_itself,
    "active accepts writes and clips the reference": _active_accepts_writes_and_clips,
    "deactivate makes the outputs safe": _deactivate_makes_outputs_safe,
    "read fills one preallocated reading": _read_fills_one_preallocated_reading,
    "amp-fault line: fault with safe outputs": _fault_line("amp-fault"),
    "e-stop line: fault with safe outputs": _fault_line("estop"),
    "a software fault latches until cleared": _software_fault_latches,
    "optional hooks": _optional_hooks,
}


def names() -> list[str]:
    return list(CHECKS)


@dataclass
class Report:
    """What :func:`check` ran: each check's name with ``"passed"`` or ``"skipped: why"``."""

    results: list[tuple[str, str]] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        """Every check ran and passed (a skipped check is not a pass)."""
        return all(r == "passed" for _, r in self.results)


def run(name: str, make: Factory, raise_line: RaiseLine | None = None) -> str:
    """Run one check on a fresh device from ``make``; ``"passed"`` or ``"skipped: why"``."""
    if name not in CHECKS:
        raise ConformanceError(f"no conformance check {name!r}: checks are {', '.join(CHECKS)}")
    dev = make()
    try:
        CHECKS[name](dev, raise_line)
    except _SkipError as e:
        return f"skipped: {e}"
    except ConformanceError as e:
        raise ConformanceError(f"{dev.backend or type(dev).__name__}: {name}: {e}") from None
    finally:
        dev.close()
    return "passed"


def check(make: Factory, raise_line: RaiseLine | None = None) -> Report:
    """Run every check, each on a fresh device; the first failure raises ConformanceError."""
    report = Report()
    for name in CHECKS:
        report.results.append((name, run(name, make, raise_line)))
    return report
