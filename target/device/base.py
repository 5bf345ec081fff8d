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

Optional hooks (no-ops by default) let the loop drive any backend without
knowing which it is: :meth:`Device.open` / :meth:`Device.close` (the hardware,
and arming a device-side watchdog), :meth:`Device.commit` (once at the end of
every tick, after the safety layer's writes: a serial backend sends its
command frame here, which also kicks the device's watchdog),
:meth:`Device.prepare` / :meth:`Device.reconfigure` (a deploy's device-side
part, validated off the tick and swapped in on it) and
:meth:`Device.ground_truth` (a simulator's truth, for telemetry only),
:meth:`Device.withhold_commands` (the device-watchdog drill: a backend whose device has a
watchdog stops commanding it for a bounded number of periods). A
device that paces the loop itself (it streams one sample per period from its
own timer, and :meth:`read` blocks until the next one) sets :attr:`paced`. A
backend that detects a fault of its own (a device watchdog trip, a lost link)
calls :meth:`fault` with the reason; the safety layer then gives zero torque.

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
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hapticbox.common.errors import DeviceStateError

if TYPE_CHECKING:
    from hapticbox.common.params import ParameterSet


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


class GroundTruth:
    """A simulator's true knob motion (rad, rad/s, rad/s²), for telemetry and benches only."""

    __slots__ = ("alpha", "omega", "theta")

    def __init__(self) -> None:
        self.theta = 0.0
        self.omega = 0.0
        self.alpha = 0.0


@dataclass(frozen=True)
class DeviceInfo:
    """What a device says about itself at connect (picklable: it crosses the process boundary).

    The estimators and the safety limit take these figures from the device, never
    from the Haptic Box constants; the host gets them over Zenoh (the ``device``
    queryable, :class:`~hapticbox.common.messages.DeviceMessage`) and ``hbox
    record`` stores them with every recording (``device_*`` attributes).
    """

    backend: str
    description: str
    counts_per_rev: float  # position encoder, 4X counts per knob revolution
    timebase_hz: float  # edge time stamp clock, Hz
    torque_per_volt: float  # knob torque per reference volt, N·m/V
    transducer_gain: float  # K_t, N·m/V
    reference_limit: float  # ±V
    paced: bool = False  # the device's own timer paces the loop
    simulated: bool = False  # ground truth is available
    extra: tuple[tuple[str, str], ...] = ()  # backend-specific (firmware version, port, ...)

    @property
    def torque_limit(self) -> float:
        """The largest knob torque the device can apply, N·m (|N·m per V| × reference range)."""
        return abs(self.torque_per_volt) * self.reference_limit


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
    #: the registry name of the backend.
    backend: str = ""
    #: the device's own timer paces the loop (read() blocks until the next sample).
    paced: bool = False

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

    # --- optional hooks (see the module docstring) ---------------------------
    def open(self) -> None:  # noqa: B027 - an optional hook, a no-op by default
        """Connect to the hardware and arm its watchdog. Raise DeviceError on failure."""

    def commit(self) -> None:  # noqa: B027 - an optional hook
        """End of a tick: send what the safety layer wrote (it has written, or left the outputs safe)."""

    def prepare(self, pset: ParameterSet, running: ParameterSet) -> object | None:
        """A deploy's device-side part, off the tick: validate (raise ParameterError naming the
        field) and build what :meth:`reconfigure` swaps in; None when nothing changes."""
        return None

    def reconfigure(self, prepared: object) -> None:  # noqa: B027 - an optional hook
        """On the tick: swap in what :meth:`prepare` built (reference assignments only)."""

    def start_stream(self) -> None:  # noqa: B027 - an optional hook
        """A paced device: start streaming (its clock calls this just before the first tick)."""

    def wait_sample(self) -> float:
        """A paced device: block until its next sample is in; the lateness on its clock, s."""
        return 0.0

    def withhold_commands(self) -> int:
        """The device-watchdog drill (``hbox check``), off the tick: stop sending the device its
        commands for a bounded number of periods, so that the device's own watchdog zeroes its
        outputs (the loop goes on reading; the outputs held meanwhile are the last ones the
        safety layer wrote). The periods withheld; DeviceStateError saying why when there is
        nothing to drill (by default: no device watchdog, as on the simulator)."""
        raise DeviceStateError(
            f"not applicable (no device watchdog): the {self.backend or type(self).__name__} backend has none"
        )

    def ground_truth(self) -> GroundTruth | None:
        """The true motion now (simulators only; never on the control path), else None."""
        return None

    def info(self) -> DeviceInfo:
        """The device's own figures."""
        doc = type(self).__doc__
        return DeviceInfo(
            backend=self.backend,
            description=doc.splitlines()[0] if doc else type(self).__name__,
            counts_per_rev=self.counts_per_rev,
            timebase_hz=self.timebase_hz,
            torque_per_volt=self.torque_per_volt,
            transducer_gain=self.transducer_gain,
            reference_limit=self.reference_limit,
            paced=self.paced,
            simulated=self.ground_truth() is not None,
        )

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
