"""The loop in a thread of this process: for tests, notebooks and the in-process rig.

Same interface as :class:`~hapticbox.target.loop.process.LoopProcess`, with
the same control block and ring, but no process boundary: other Python
threads share its GIL, so use it with the virtual clock, or accept the
extra lateness (CPython's switch interval is 5 ms).
"""

from __future__ import annotations

import threading

from hapticbox.common.errors import LoopProcessError
from hapticbox.common.params import ParameterSet
from hapticbox.target.device import registry
from hapticbox.target.device.base import DeviceInfo
from hapticbox.target.device.events import DeviceEvent, DeviceEvents
from hapticbox.target.loop.loop import Loop
from hapticbox.target.loop.process import device_fault_detail, with_watchdog_figures
from hapticbox.target.loop.telemetry import TelemetryRing


class LoopThread:
    """The loop on a thread (the set's ``[device]``, built and opened here)."""

    def __init__(
        self, pset: ParameterSet, *, revision: int = 1, realtime: bool = False, capacity: int = 1 << 15
    ) -> None:
        self.pset = pset
        self.revision = revision
        self.ring = TelemetryRing(capacity)
        self.device = registry.create(pset)
        self.device.open()
        try:
            self.loop = Loop(self.device, pset, realtime=realtime, revision=revision, ring=self.ring)
        except BaseException:
            self.device.close()
            raise
        self._device_info = self.device.info()
        ring = getattr(self.device, "device_events", None)
        #: the device's events ring, if its backend has one (see LoopProcess.events)
        self.events: DeviceEvents | None = ring if isinstance(ring, DeviceEvents) else None
        self.control = self.loop.control
        self.report: list[str] = []
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="hbox-loop", daemon=True)

    def _main(self) -> None:
        try:
            self.loop.run(on_started=self._started.set)
        except BaseException as e:  # the loop made its outputs safe before this
            self._error = e
            self._started.set()
        finally:
            self.loop.shutdown()
            self.device.close()

    def start(self, timeout: float = 10.0) -> None:
        self._thread.start()
        if not self._started.wait(timeout) or self._error is not None:
            raise LoopProcessError(f"loop thread did not start: {self._error!r}")
        self.report = list(self.loop.clock.report)

    #: no process of its own, no shared segment (see LoopProcess.pid and .segment)
    pid: int | None = None
    segment = ""

    def alive(self) -> bool:
        return self._thread.is_alive()

    def kill(self) -> None:
        """A thread cannot be killed: ask it to exit (it ends at its next tick boundary)."""
        self.control.exit()

    @property
    def device_info(self) -> DeviceInfo:
        """What the device says of itself, with its last watchdog trip (see LoopProcess)."""
        return with_watchdog_figures(self._device_info, self.events)

    def device_events(self, since: int = 0) -> tuple[list[DeviceEvent], int, int]:
        """The device's events from ``since`` (see LoopProcess.device_events)."""
        if self.events is None:
            return [], since, 0
        return self.events.since(since)

    def deploy(self, pset: ParameterSet, revision: int, timeout: float = 10.0) -> None:
        self.loop.deploy(pset, revision)  # validates and compiles here; swapped at a tick
        self.pset = pset
        self.revision = revision

    def stats(self, timeout: float = 5.0) -> tuple[dict[str, float], str, str]:
        return self.loop.stats(), self.loop.safety.state.name, self.loop.safety.fault.name

    def device_fault_reason(self, timeout: float = 2.0) -> str:
        """Why the device is in fault ("" when it is not)."""
        return device_fault_detail(self.device)

    def close(self, timeout: float = 5.0) -> None:
        self.control.exit()
        if self._thread.is_alive():
            self._thread.join(timeout)
        elif self._thread.ident is None:  # never started: the device was opened all the same
            self.device.close()
