"""Clocks that pace the loop: real-time (sleep, then spin), virtual (as fast as possible) and
paced by the device (it streams one sample per period from its own timer).

Both offer ``start()``, ``wait() -> lateness`` (s, how late the tick woke
after its deadline) and ``stop()``; the loop code is the same for both.

The real-time clock follows the field notes for this kind of machine:
sleep until ``spin`` seconds (200 µs) before the deadline, then spin on
``perf_counter``; freeze and disable the garbage collector; pin the thread
to one CPU, claimed so that two targets' loops do not share one
(:mod:`~hapticbox.target.loop.cpus`); run it SCHED_FIFO when permitted. Each of those that is not
permitted falls back and is reported in :attr:`RealtimeClock.report`. The
spin share stays at spin/T (20 % at 1 kHz), well under the kernel's 95 %
real-time throttle. A tick that wakes more than one period late re-anchors
the schedule instead of bursting to catch up.
"""

from __future__ import annotations

import contextlib
import gc
import os
import time
from collections.abc import Callable

from hapticbox.target.loop.cpus import CpuClaim, claim_cpu


class VirtualClock:
    """Deterministic: every tick is exactly on time, and nothing waits."""

    realtime = False

    def __init__(self, period: float) -> None:
        self.period = period
        self.report: list[str] = ["virtual clock: no waiting, no scheduling changes"]

    def start(self) -> None:
        pass

    def wait(self) -> float:
        return 0.0

    def stop(self) -> None:
        pass


class RealtimeClock:
    """Sleep to ``spin`` s before each deadline, then spin; optional SCHED_FIFO and CPU pin."""

    realtime = True

    def __init__(
        self,
        period: float,
        *,
        spin: float = 200e-6,
        cpu: int | None = None,
        fifo_priority: int = 80,
        freeze_gc: bool = True,
        claim: bool = True,
    ) -> None:
        self.period = period
        self.spin = min(spin, 0.5 * period)
        self.cpu = cpu  # None: the last free CPU, claimed by start() and given back by stop()
        # claim=False: pin to ``cpu`` without claiming it (a device emulator, not a target's loop)
        self._claiming = claim
        self._claim: CpuClaim | None = None
        if claim and cpu is not None:  # a taken --cpu fails here, when the loop is built
            probe = self._claim_cpu()
            if probe is not None:
                probe.release()
        self.fifo_priority = fifo_priority
        self.freeze_gc = freeze_gc
        self.report: list[str] = []
        self._deadline = 0.0
        self._gc_was_enabled = True
        self._old_policy: tuple[int, int] | None = None
        self._old_affinity: set[int] | None = None

    def _claim_cpu(self) -> CpuClaim | None:
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        if not cpus:
            return None
        if not self._claiming:
            cpu = self.cpu if self.cpu in cpus else cpus[-1]
            return CpuClaim(cpu, None, False, f"cpu {cpu} (not claimed)")
        return claim_cpu(self.cpu, cpus)

    def start(self) -> None:
        """Apply the real-time settings to the calling thread and set the first deadline."""
        self.report = []
        if self._claim is None or (self._claiming and not self._claim.held and not self._claim.shared):
            self._claim = self._claim_cpu()  # held only while the loop runs
        if self.freeze_gc:
            self._gc_was_enabled = gc.isenabled()
            gc.collect()
            gc.freeze()
            gc.disable()
            self.report.append("gc: frozen and disabled")
        claim = self._claim
        if claim is not None:
            try:
                self._old_affinity = set(os.sched_getaffinity(0))
                os.sched_setaffinity(0, {claim.cpu})
                self.report.append(f"cpu: pinned to {claim.note}")
            except OSError as e:
                self.report.append(f"cpu: not pinned ({e.strerror})")
        try:
            self._old_policy = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.fifo_priority))
            self.report.append(f"scheduler: SCHED_FIFO priority {self.fifo_priority}")
        except (OSError, AttributeError) as e:
            self._old_policy = None
            self.report.append(f"scheduler: SCHED_FIFO not permitted, normal scheduling ({e})")
        self._deadline = time.perf_counter() + self.period

    def wait(self) -> float:
        """Wait for the next deadline; return the lateness, s."""
        deadline = self._deadline
        remaining = deadline - time.perf_counter() - self.spin
        if remaining > 0.0:
            time.sleep(remaining)
        now = time.perf_counter()
        while now < deadline:
            now = time.perf_counter()
        late = now - deadline
        if late > self.period:
            self._deadline = now + self.period  # re-anchor: never burst to catch up
        else:
            self._deadline = deadline + self.period
        return late

    def stop(self) -> None:
        """Undo the settings on the calling thread, and give the CPU back."""
        if self._claim is not None:
            self._claim.release()
        if self._old_policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, self._old_policy[0], os.sched_param(self._old_policy[1]))
            self._old_policy = None
        if self._old_affinity is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, self._old_affinity)
            self._old_affinity = None
        if self.freeze_gc:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()


class PacedClock:
    """The device paces the loop: :meth:`wait` blocks until the device's next sample is in.

    As xPC Target woke on its DAQ card's interrupt, a device-paced loop (a
    backend with ``paced = True``, e.g. ``serial``) wakes on each sample the
    device streams from its own timer. ``wait_sample`` is the device's
    :meth:`~hapticbox.target.device.base.Device.wait_sample`: it returns the
    lateness measured on the device's clock (the samples already queued behind
    the one being served, times the period). With ``realtime`` the thread gets
    the real-time clock's settings (gc frozen, pinned, SCHED_FIFO when permitted).
    """

    def __init__(
        self,
        period: float,
        wait_sample: Callable[[], float],
        *,
        realtime: bool = True,
        start_stream: Callable[[], None] | None = None,
        cpu: int | None = None,
    ) -> None:
        self.period = period
        self.realtime = realtime
        self._wait_sample = wait_sample
        self._start_stream = start_stream
        self._settings = RealtimeClock(period, cpu=cpu) if realtime else None
        self.report: list[str] = []

    def start(self) -> None:
        self.report = ["clock: paced by the device (lateness on the device's clock)"]
        if self._settings is not None:
            self._settings.start()
            self.report += self._settings.report
        if self._start_stream is not None:
            self._start_stream()  # last: nothing slow between the first sample and the first tick

    def wait(self) -> float:
        return self._wait_sample()

    def stop(self) -> None:
        if self._settings is not None:
            self._settings.stop()
