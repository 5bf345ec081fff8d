"""Device events as numbers: a fixed ring the tick writes and another thread or process reads.

A device backend that has something to tell (the serial backend: its device watchdog tripped,
the device was re-armed, it reported an error, its stream stopped or came back) must not build
a string, a list or a message on the real-time path. It writes one record of four float64
instead,

    record k = [ code, a, b, c ]        (code: one of the ``CODES`` below; a, b, c: its numbers)

into a ring of :data:`CAPACITY` records, and then bumps the ring's write count ``n`` (the
record's sequence number + 1). The layout, in one float64 block that may be shared memory::

    [ n ] [ record 0 ] [ record 1 ] ... [ record CAPACITY-1 ]        (1 + 4·CAPACITY float64)

Record ``seq`` is at slot ``seq mod CAPACITY`` (the newest ``CAPACITY - 1`` are readable: the
oldest slot is the one the next record overwrites). One writer (the loop's thread); readers
(:meth:`DeviceEvents.since`, off the tick: the daemon's side of the loop process, or a test)
copy the records between what they saw and ``n``, and format them with :func:`describe`. A
reader more than ``CAPACITY`` records behind has lost the oldest ones (counted, never
misread: the count is read again after the copy, and records overwritten meanwhile are
dropped).

Numbers and units of each code (``a``, ``b``, ``c``):

* ``CONNECTED``: rate 1/T (Hz), device watchdog (ms), stall bound (periods);
* ``WATCHDOG``: t_zero − t_last_cmd (ms, on the device's clock), the SAMPLE seq of the tick that
  tripped, the configured watchdog (ms);
* ``REARMED``: (none);
* ``DEVICE_ERROR``: the ERROR frame's code, detail and tag (docs/device-protocol.md §5);
* ``LINK_LOST``: why (:data:`LOST_STALL`, :data:`LOST_READ`, :data:`LOST_WRITE`), the stall bound
  (periods, for a stall), 0;
* ``LINK_BACK``: (none);
* ``ARM_REFUSED``: the ERROR frame's code and detail;
* ``ARM_TIMEOUT``: the periods waited for the ARM's acknowledgement.
"""

from __future__ import annotations

import math
from collections.abc import MutableSequence
from dataclasses import dataclass
from typing import cast

#: records kept (a reader that falls further behind loses the oldest)
CAPACITY = 64
RECORD = 4  # float64 per record: code, a, b, c
#: bytes of a ring's block (for a shared-memory layout)
EVENT_BYTES = 8 * (1 + RECORD * CAPACITY)

CONNECTED, WATCHDOG, REARMED, DEVICE_ERROR, LINK_LOST, LINK_BACK, ARM_REFUSED, ARM_TIMEOUT = range(1, 9)
#: LINK_LOST's reason (its ``a``)
LOST_STALL, LOST_READ, LOST_WRITE = 1, 2, 3

#: code → the event's short name (an Event's kind, after ``device-``)
CODES: dict[int, str] = {
    CONNECTED: "connected",
    WATCHDOG: "watchdog",
    REARMED: "rearmed",
    DEVICE_ERROR: "error",
    LINK_LOST: "link-lost",
    LINK_BACK: "link-back",
    ARM_REFUSED: "arm-refused",
    ARM_TIMEOUT: "arm-timeout",
}


@dataclass(frozen=True)
class DeviceEvent:
    """One record, read off the tick: its sequence number, code and numbers, and its text."""

    seq: int
    code: int
    a: float
    b: float
    c: float

    @property
    def name(self) -> str:
        return CODES.get(self.code, f"code {self.code}")

    @property
    def text(self) -> str:
        return describe(self.code, self.a, self.b, self.c)


def _error_text(code: float, detail: float, tag: float) -> str:
    from hapticbox.target.device import wire  # off the tick only

    return wire.ErrorReport(tag=int(tag), code=int(code), detail=int(detail)).describe()


def describe(code: int, a: float, b: float, c: float) -> str:
    """One line for a person (off the tick: it builds a string)."""
    if code == CONNECTED:
        return f"device connected: {a:g} Hz, device watchdog {b:g} ms, stall after {c:g} periods"
    if code == WATCHDOG:
        return (
            f"device watchdog tripped: outputs zeroed {a:.3f} ms after the last valid command "
            f"(device clock; watchdog {c:g} ms), at sample {int(b)}"
        )
    if code == REARMED:
        return "device re-armed (ARM acknowledged)"
    if code == DEVICE_ERROR:
        return _error_text(a, b, c)
    if code == LINK_LOST:
        if a == LOST_STALL:
            return f"device stream lost: no sample for {b:g} periods"
        return "device line lost: " + ("read failed" if a == LOST_READ else "write failed")
    if code == LINK_BACK:
        return "device streams again (the fault stays until hbox reset)"
    if code == ARM_REFUSED:
        return "device re-arm refused: " + _error_text(a, b, 0)
    if code == ARM_TIMEOUT:
        return f"device re-arm not acknowledged within {a:g} samples: still latched"
    return f"device event {code} ({a:g}, {b:g}, {c:g})"


class DeviceEvents:
    """The ring (see the module's docstring) over ``buffer`` (1 + 4·CAPACITY float64), or its own.

    ``attach=True`` keeps what the buffer holds (a reader over a writer's shared memory);
    otherwise the ring starts empty.
    """

    def __init__(self, buffer: memoryview | None = None, attach: bool = False) -> None:
        if buffer is None:
            self._bytes = bytearray(EVENT_BYTES)
            buffer = memoryview(self._bytes)
        self.slots = cast("MutableSequence[float]", buffer.cast("B")[:EVENT_BYTES].cast("d"))
        if not attach:
            for i in range(len(self.slots)):
                self.slots[i] = 0.0

    @property
    def count(self) -> int:
        """Records written so far (the next record's sequence number)."""
        return int(self.slots[0])

    def push(self, code: int, a: float = 0.0, b: float = 0.0, c: float = 0.0) -> None:
        """Write one record (the tick may call this: index arithmetic and four float stores)."""
        s = self.slots
        n = s[0]
        i = 1 + RECORD * (int(n) % CAPACITY)
        s[i] = code
        s[i + 1] = a
        s[i + 2] = b
        s[i + 3] = c
        s[0] = n + 1.0  # published last: a reader never sees a half-written record as new

    def move_to(self, buffer: memoryview) -> None:
        """Rebind the ring to ``buffer`` (e.g. shared memory), with the records written so far."""
        target = cast("MutableSequence[float]", buffer.cast("B")[:EVENT_BYTES].cast("d"))
        for i in range(len(self.slots)):
            target[i] = self.slots[i]
        self.slots = target

    def since(self, seq: int) -> tuple[list[DeviceEvent], int, int]:
        """The records from sequence number ``seq`` on: ``(events, next seq, lost)`` (off the tick).

        ``lost``: records between ``seq`` and what is still in the ring (overwritten)."""
        s = self.slots
        n = int(s[0])
        # the oldest slot is the one the writer's next record takes: CAPACITY - 1 are readable
        first = max(seq, n - CAPACITY + 1, 0)
        copies = []
        for k in range(first, n):
            i = 1 + RECORD * (k % CAPACITY)
            copies.append((k, s[i], s[i + 1], s[i + 2], s[i + 3]))
        # the writer may have lapped the oldest copies while they were read (the record it writes
        # next, n', takes slot n' - CAPACITY): drop those
        oldest = int(s[0]) - CAPACITY + 1
        out = [
            DeviceEvent(k, int(code), a, b, c)
            for k, code, a, b, c in copies
            if k >= oldest and math.isfinite(code) and code > 0
        ]
        return out, n, max(0, first - seq) + sum(1 for k, *_ in copies if k < oldest)

    def last(self, code: int) -> DeviceEvent | None:
        """The newest record with ``code`` still in the ring (off the tick)."""
        found = [e for e in self.since(0)[0] if e.code == code]
        return found[-1] if found else None
