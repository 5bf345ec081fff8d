"""The device interface every backend implements.

A backend has an explicit lifecycle, like a ros2_control hardware component::

    INACTIVE --activate()--> ACTIVE --deactivate()--> INACTIVE
        ^                      |
        |                 fault line, e-stop line, or fault()
        +--clear_fault()-- FAULT

It offers exactly two writes, the amplifier reference voltage (V) and the
amplifier enable line, and refuses both unless it is ACTIVE. Leaving ACTIVE
(deactivate or fault) zeroes the reference and drops the enable line first.

One :meth:`Device.read` per tick fills the backend's own preallocated
:class:`DeviceReading` and returns it; the object is overwritten by the next
read, so nothing is allocated on the real-time path.

What software cannot cover: a process that is killed (SIGKILL) or stuck in a tick
never runs its zeroing path. The target daemon notices a loop that stops ticking
and kills it (``TargetDaemon.stall_timeout``), but on hardware the amplifier would
hold the last reference. A hardware backend must therefore arm a watchdog in the
device itself, e.g. an enable line driven by a counter output that the tick
refreshes (the PCI-6602 has counters to spare), so that no refresh for a few
periods drops the enable. The simulator has nothing to protect and needs none.
"""

from __future__ import annotations

import abc
import enum

from hapticbox.common.errors import DeviceStateError


class Lifecycle(enum.Enum):
    """Lifecycle state of a device backend."""

    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"


class DeviceReading:
    """What one read of the device returns.

    Attributes:
        t: device time of the read, s (the counter card's clock).
        count: position encoder count, 4X decoded (integer counts).
        edge_ticks: time stamp of the latest encoder edge, in ticks of the
            counter card's timebase (``timebase_hz``, 80 MHz on the PCI-6602),
            on the same clock as ``t``; -1 before the first edge.
        edge_count: the count just after that edge; equal to ``count`` at
            power-up before the first edge.
        transducer_v: torque transducer voltage after the ADC, V.
        amp_fault: the amplifier's fault output is asserted.
        estop: the e-stop line is asserted (button pressed).
    """

    __slots__ = ("amp_fault", "count", "edge_count", "edge_ticks", "estop", "t", "transducer_v")

    def __init__(self) -> None:
        self.t = 0.0
        self.count = 0
        self.edge_ticks = -1
        self.edge_count = 0
        self.transducer_v = 0.0
        self.amp_fault = False
        self.estop = False

    def copy(self) -> DeviceReading:
        """A detached copy (allocates: not for the real-time path)."""
        other = DeviceReading()
        for name in self.__slots__:
            setattr(other, name, getattr(self, name))
        return other

    def __repr__(self) -> str:
        fields = ", ".join(f"{n}={getattr(self, n)!r}" for n in self.__slots__)
        return f"DeviceReading({fields})"


class Device(abc.ABC):
    """A 1-DOF haptic device: encoder in, amplifier reference out.

    Subclasses implement the ``_``-prefixed hooks; the public methods enforce
    the lifecycle, so no backend can accept a write outside ACTIVE.
    """

    #: encoder counts per knob revolution (position encoder, 4X).
    counts_per_rev: float
    #: the edge time stamp clock, Hz.
    timebase_hz: float
    #: knob torque per reference volt, N·m/V (negative on the Haptic Box).
    torque_per_volt: float
    #: transducer gain K_t, N·m/V.
    transducer_gain: float
    #: the largest reference the device accepts, ±V.
    reference_limit: float

    def __init__(self) -> None:
        self._lifecycle = Lifecycle.INACTIVE
        self.fault_reason = ""
        #: the last reference (V) and enable actually passed to the hardware.
        self.output_reference = 0.0
        self.output_enable = False

    # --- lifecycle ----------------------------------------------------------
    @property
    def lifecycle(self) -> Lifecycle:
        return self._lifecycle

    def activate(self) -> None:
        """INACTIVE → ACTIVE. Refused from FAULT (clear the fault first)."""
        if self._lifecycle is Lifecycle.FAULT:
            raise DeviceStateError(f"cannot activate: device is in fault ({self.fault_reason})")
        if self._lifecycle is Lifecycle.ACTIVE:
            return
        self._lifecycle = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        """ACTIVE → INACTIVE: reference to 0 V and enable off, then refuse writes."""
        self._safe_outputs()
        if self._lifecycle is Lifecycle.ACTIVE:
            self._lifecycle = Lifecycle.INACTIVE

    def fault(self, reason: str) -> None:
        """Enter FAULT: outputs go safe at once. Idempotent."""
        self._safe_outputs()
        if self._lifecycle is not Lifecycle.FAULT:
            self._lifecycle = Lifecycle.FAULT
            self.fault_reason = reason

    def clear_fault(self) -> None:
        """FAULT → INACTIVE, refused while a fault or e-stop line is still asserted."""
        if self._lifecycle is not Lifecycle.FAULT:
            return
        if self._fault_lines_asserted():
            raise DeviceStateError(
                f"cannot clear fault: a fault or e-stop line is still asserted ({self.fault_reason})"
            )
        self._lifecycle = Lifecycle.INACTIVE
        self.fault_reason = ""

    # --- I/O ----------------------------------------------------------------
    def read(self) -> DeviceReading:
        """Read every input once. A raised fault or e-stop line moves the device to FAULT."""
        reading = self._read()
        if (reading.amp_fault or reading.estop) and self._lifecycle is not Lifecycle.FAULT:
            self.fault("amplifier fault line" if reading.amp_fault else "e-stop line")
        return reading

    def write_reference(self, volts: float) -> None:
        """Set the amplifier reference, V. Refused unless ACTIVE; clipped to ±reference_limit."""
        if self._lifecycle is not Lifecycle.ACTIVE:
            raise DeviceStateError(f"write refused: device is {self._lifecycle.value}, not active")
        if volts != volts:  # NaN never reaches a DAC
            raise DeviceStateError("write refused: reference is NaN")
        lim = self.reference_limit
        volts = lim if volts > lim else -lim if volts < -lim else volts
        self._write_reference(volts)
        self.output_reference = volts

    def write_enable(self, enabled: bool) -> None:
        """Set the amplifier enable line. Refused unless ACTIVE."""
        if self._lifecycle is not Lifecycle.ACTIVE:
            raise DeviceStateError(f"write refused: device is {self._lifecycle.value}, not active")
        self._write_enable(bool(enabled))
        self.output_enable = bool(enabled)

    def close(self) -> None:
        """Outputs safe and INACTIVE; release resources."""
        self.deactivate()

    # --- backend hooks ------------------------------------------------------
    @abc.abstractmethod
    def _read(self) -> DeviceReading: ...

    @abc.abstractmethod
    def _write_reference(self, volts: float) -> None: ...

    @abc.abstractmethod
    def _write_enable(self, enabled: bool) -> None: ...

    @abc.abstractmethod
    def _fault_lines_asserted(self) -> bool: ...

    def _safe_outputs(self) -> None:
        """Zero the reference and drop enable, bypassing the lifecycle check."""
        self._write_reference(0.0)
        self._write_enable(False)
        self.output_reference = 0.0
        self.output_enable = False
