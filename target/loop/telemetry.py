"""The telemetry ring: every tick's sample in a preallocated buffer that someone else drains.

One writer (the loop) and one reader (a publisher thread, or a process on
shared memory). The writer stores a row of float64 channels into slot
``seq mod capacity`` and only then advances ``seq``; it never waits and never
allocates. The reader copies rows it has not seen; rows the writer has
overwritten before the reader got to them are counted as lost, never
silently skipped.
"""

from __future__ import annotations

from collections.abc import MutableSequence
from typing import Final, cast

import numpy as np
import numpy.typing as npt

#: the channels of one telemetry sample, in row order (units in the names' docs below).
CHANNELS: Final = (
    "seq",  # tick number
    "t",  # s, device time
    "count",  # encoder counts
    "edge_ticks",  # counter timebase ticks of the latest edge (-1: none)
    "position",  # rad, estimated
    "velocity",  # rad/s, estimated
    "acceleration",  # rad/s², estimated (NaN if the method gives none)
    "tau_ref",  # N·m, what the operator should feel (eq. 6.11)
    "tau_cmd",  # N·m, knob torque the controller asked for (after the passivity controller)
    "tau_out",  # N·m, knob torque written, after safety
    "volts",  # V, reference written to the amplifier
    "tau_meas_raw",  # N·m, transducer K_t·V
    "tau_meas",  # N·m, transducer after its Kalman filter
    "theta_ref",  # rad, admittance reference (NaN in other modes)
    "mode",  # 0 impedance, 1 impedance-ff, 2 admittance
    "safety_state",  # SafetyState code
    "fault",  # Fault code
    "lateness",  # s, wake-up lateness of the tick
    "body",  # s, time of the tick's work
    "pc_energy",  # J, passivity observer
    "pc_damping",  # N·m·s/rad, added by the passivity controller
    "revision",  # parameter-set revision in force
    "theta_true",  # rad, simulator ground truth (NaN on hardware)
    "omega_true",  # rad/s
    "alpha_true",  # rad/s²
)
INDEX: Final = {name: i for i, name in enumerate(CHANNELS)}
N_CHANNELS: Final = len(CHANNELS)


#: float64 slots before the rows: the committed row count, then loop counters.
HEADER_SLOTS: Final = 8
SEQ, MISSES, MAX_LATENESS, TICKS = 0, 1, 2, 3
#: e-stop commands the loop has taken, and the ``time.perf_counter()`` (CLOCK_MONOTONIC, one
#: clock for every process of the machine) at which the last one's zero torque was written
ESTOPS, ESTOP_AT = 4, 5
#: watchdog trips so far (no heartbeat for safety.heartbeat_timeout while running)
WATCHDOG_TRIPS = 6


def ring_bytes(capacity: int) -> int:
    """Bytes a ring of ``capacity`` rows needs (for a shared-memory segment)."""
    return 8 * (HEADER_SLOTS + capacity * N_CHANNELS)


class TelemetryRing:
    """``capacity`` rows of :data:`CHANNELS` float64, over a buffer that may be shared memory.

    Layout (float64): ``HEADER_SLOTS`` header slots (``[SEQ]`` = rows committed,
    ``[MISSES]``, ``[MAX_LATENESS]``, ``[TICKS]``, ``[ESTOPS]``, ``[ESTOP_AT]``,
    ``[WATCHDOG_TRIPS]``), then the rows. The writer
    stores a row, then the new ``SEQ``; a reader in another thread or process
    reads ``SEQ`` first, then the rows below it. ``attach=True`` maps an
    existing ring without clearing it.
    """

    def __init__(
        self, capacity: int = 1 << 14, buffer: memoryview | None = None, attach: bool = False
    ) -> None:
        self.capacity = capacity
        size = HEADER_SLOTS + capacity * N_CHANNELS
        if buffer is None:
            self._array = bytearray(8 * size)
            buffer = memoryview(self._array)
        self._mv = buffer.cast("B")[: 8 * size].cast("d")  # flat float64: one store per element
        whole = np.frombuffer(buffer, dtype=np.float64, count=size)
        self.header = whole[:HEADER_SLOTS]
        self.view: npt.NDArray[np.float64] = whole[HEADER_SLOTS:].reshape(capacity, N_CHANNELS)
        if not attach:
            self.view.fill(np.nan)
            self.header.fill(0.0)
        self.write_seq = int(self.header[SEQ])  # the writer's own count (no read-back per tick)
        self._read = self.write_seq if attach else 0
        self.lost = 0

    @property
    def seq(self) -> int:
        """Rows committed so far (as a reader sees it)."""
        return int(self._mv[SEQ])

    def slot(self, seq: int) -> int:
        """Index of the first element of row ``seq`` in the flat buffer."""
        return HEADER_SLOTS + (seq % self.capacity) * N_CHANNELS

    def commit(self) -> None:
        """Publish the row written at :meth:`slot` (``write_seq``)."""
        self.write_seq += 1
        self._mv[SEQ] = self.write_seq

    @property
    def flat(self) -> MutableSequence[float]:
        """The flat float64 memoryview the writer stores into (``flat[slot + i] = x``)."""
        return cast("MutableSequence[float]", self._mv)

    def drain(self, max_rows: int | None = None) -> tuple[int, npt.NDArray[np.float64]]:
        """Rows not read yet: ``(seq of the first, copy of shape (n, N_CHANNELS))``."""
        end = self.seq
        start = self._read
        if end - start > self.capacity:
            self.lost += end - start - self.capacity
            start = end - self.capacity
        if max_rows is not None and end - start > max_rows:
            end = start + max_rows
        n = end - start
        idx = (np.arange(start, end) % self.capacity) if n else np.empty(0, dtype=np.int64)
        rows = self.view[idx].copy()
        # rows the writer may have overwritten while we copied
        overwritten = self.seq - self.capacity - start
        if overwritten > 0:
            self.lost += overwritten
            rows = rows[overwritten:]
            start += overwritten
        self._read = end
        return start, rows

    def latest(self, n: int) -> npt.NDArray[np.float64]:
        """A copy of the last ``n`` rows written (for statistics), oldest first."""
        end = self.seq
        n = min(n, end, self.capacity)
        idx = np.arange(end - n, end) % self.capacity
        return self.view[idx].copy()
