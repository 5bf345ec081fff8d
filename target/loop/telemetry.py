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
from hapticbox.common.telemetry import INDEX as INDEX
from hapticbox.common.telemetry import N_CHANNELS as N_CHANNELS
from hapticbox.common.telemetry import NAMES

#: the channels of one telemetry sample, in row order: defined once, in the wire schema
CHANNELS: Final = NAMES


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
        #: every row is NaN (made here, not attached): a channel never stored reads NaN
        self.cleared = not attach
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
