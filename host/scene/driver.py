"""SceneDriver: any telemetry source in, scene refreshes at a steady rate out.

Sources (the in-process loop's ring, a Zenoh subscriber's callback, a file)
call :meth:`SceneDriver.submit` (one ``(θ, τ)``), :meth:`submit_columns`
(a batch of channels) or :meth:`submit_batch` (a
:class:`~hapticbox.common.messages.TelemetryBatch`) at whatever rate they
have; the driver keeps only the latest sample and a timer thread pushes it
to the scene ``rate`` times a second (30 Hz or more), whatever the loop
rate. A source never waits for meshcat, and meshcat never sees more than
``rate`` frames a second. :class:`RingFeeder` drains a loop's
:class:`~hapticbox.target.loop.telemetry.TelemetryRing` on a host thread.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import ParameterError
from hapticbox.common.telemetry import INDEX

FloatArray = npt.NDArray[np.float64]


class Updatable(Protocol):
    def update(self, theta: float, tau: float) -> int: ...


class SceneDriver:
    """Refresh ``scene`` with the latest submitted sample at ``rate`` Hz on a timer thread.

    ``angle``/``torque`` name the channels used by the batch helpers (the
    measured angle and the output torque by default). Errors from the scene
    (e.g. a meshcat server gone) stop the driver; :attr:`error` keeps the first.
    """

    def __init__(
        self,
        scene: Updatable,
        rate: float = 60.0,
        *,
        angle: str = "position",
        torque: str = "tau_out",
        on_error: Callable[[BaseException], None] | None = None,
    ) -> None:
        if not rate >= 30.0:
            raise ParameterError([("scene rate", f"{rate!r} Hz: must be ≥ 30 Hz")])
        self.scene = scene
        self.rate = rate
        self.angle = angle
        self.torque = torque
        self.on_error = on_error
        self._latest: tuple[float, float, float] | None = None  # (theta, tau, t), replaced atomically
        self._shown: tuple[float, float, float] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.submitted = 0
        self.frames = 0
        self.error: BaseException | None = None

    # --- sources -------------------------------------------------------------------
    def submit(self, theta: float, tau: float, t: float = math.nan) -> None:
        """The latest sample (θ rad, τ N·m, optional device time s). Cheap, never blocks."""
        self._latest = (float(theta), float(tau), float(t))
        self.submitted += 1

    def submit_columns(self, columns: Mapping[str, Any]) -> bool:
        """The last sample of a batch of channels (``angle`` and ``torque`` needed; ``t`` optional)."""
        th = columns.get(self.angle)
        ta = columns.get(self.torque)
        if th is None or ta is None or len(th) == 0:
            return False
        t = columns.get("t")
        self.submit(float(th[-1]), float(ta[-1]), float(t[-1]) if t is not None and len(t) else math.nan)
        return True

    def submit_rows(self, rows: FloatArray, index: Mapping[str, int]) -> bool:
        """The last row of a ring drain (``index`` maps channel names to columns)."""
        if len(rows) == 0:
            return False
        last = rows[-1]
        t = float(last[index["t"]]) if "t" in index else math.nan
        self.submit(float(last[index[self.angle]]), float(last[index[self.torque]]), t)
        return True

    def submit_batch(self, batch: Any) -> bool:
        """A :class:`~hapticbox.common.messages.TelemetryBatch` (its ``channels`` mapping)."""
        return self.submit_columns(batch.channels)

    # --- the timer -------------------------------------------------------------------
    def start(self) -> SceneDriver:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="scene-driver", daemon=True)
            self._thread.start()
        return self

    def refresh(self) -> bool:
        """Push the latest sample now if it is new (the timer calls this; callers may pace it)."""
        latest = self._latest
        if latest is None or latest == self._shown:
            return False
        self.scene.update(latest[0], latest[1])
        self._shown = latest
        self.frames += 1
        return True

    def _run(self) -> None:
        period = 1.0 / self.rate
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.refresh()
            except Exception as e:
                self.error = e
                if self.on_error is not None:
                    with contextlib.suppress(Exception):
                        self.on_error(e)
                return
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # fell behind (a slow scene): re-anchor, don't burst
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(max(delay, 0.0))

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout: float = 7.0) -> None:
        """Stop the timer thread and wait for it: longer than a scene command's own timeout
        (5 s), so that the caller never closes the scene's socket under a command in flight
        (a ZMQ socket is not thread-safe)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._thread = None

    def __enter__(self) -> SceneDriver:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class RingFeeder:
    """Drain a TelemetryRing at ``rate`` Hz on a host thread and submit the last row to ``driver``.

    ``sink`` (optional) receives every drained ``(first_seq, rows)``, e.g. a
    :meth:`~hapticbox.host.recording.Recorder.append_rows`.
    """

    def __init__(
        self,
        ring: Any,
        driver: SceneDriver,
        rate: float = 60.0,
        sink: Callable[[int, FloatArray], object] | None = None,
    ) -> None:
        self.ring = ring
        self.driver = driver
        self.rate = rate
        self.sink = sink
        self.index = dict(INDEX)
        self.rows = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def drain_once(self) -> int:
        first, rows = self.ring.drain()
        if len(rows):
            self.driver.submit_rows(rows, self.index)
            if self.sink is not None:
                self.sink(first, rows)
            self.rows += len(rows)
        return len(rows)

    def _run(self) -> None:
        period = 1.0 / self.rate
        while not self._stop.wait(period):
            self.drain_once()
        self.drain_once()

    def start(self) -> RingFeeder:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="ring-feeder", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._thread = None
