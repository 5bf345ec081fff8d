"""Seqlock slots of float64: one writer, one reader, no lock, in shared memory or local.

A slot is ``[version, field_0, …, field_{n−1}]``. The writer makes ``version`` odd,
stores the fields, makes it even again; the reader copies the fields between two reads of
``version`` and keeps the copy only when both are the same even number (else it tries
again, a bounded number of times). On x86-64 an aligned 8-byte store is atomic and stores
are seen in program order (TSO), so a reader in another process never keeps a torn state.
Neither side allocates a container, logs or blocks: the loop's tick may read one, and a
Zenoh callback may write one, without either waiting for the other.

:class:`TeleopPort` is the pair a teleoperating loop uses, plus one flag word:

* ``own``: this side's state, written by the loop at each tick, read by the daemon
  (which publishes it);
* ``peer``: the peer's latest state, written by the daemon (its subscriber or its delay
  line), read by the loop;
* ``link``: 1.0 while the peer's liveliness token is seen, 0.0 once it went away (one
  word: a plain store).
"""

from __future__ import annotations

import math
from collections.abc import MutableSequence
from typing import Final, cast

#: the fields of a side's state, in slot order (see docs/protocol.md "Teleoperation")
FIELDS: Final = (
    "seq",
    "t",
    "position",
    "velocity",
    "force",
    "energy_in",
    "energy_out",
    "safety_state",
    "echo_t",
    "peer_age",
)
SEQ, T, POSITION, VELOCITY, FORCE, ENERGY_IN, ENERGY_OUT, SAFETY_STATE, ECHO_T, PEER_AGE = range(len(FIELDS))
N_FIELDS: Final = len(FIELDS)
#: tries a reader makes before it gives up for this tick (the writer is mid-store every time)
READ_TRIES: Final = 4
_SLOT_WORDS: Final = 1 + N_FIELDS
#: float64 words of a port: two slots and the link flag
PORT_WORDS: Final = 2 * _SLOT_WORDS + 1
#: bytes of a port
PORT_BYTES: Final = 8 * PORT_WORDS


class Slot:
    """One seqlock slot of :data:`N_FIELDS` float64 over ``words`` (a float64 view)."""

    def __init__(self, words: MutableSequence[float], base: int) -> None:
        self.w = words
        self.base = base  # the version word's index; the fields follow it
        self._scratch = [math.nan] * N_FIELDS  # a copy being checked (built once, here)

    def begin(self) -> None:
        """Start a write: the version turns odd (readers retry)."""
        v = self.w[self.base]
        self.w[self.base] = v + 1.0 if v % 2.0 == 0.0 else v + 2.0

    def set(self, i: int, value: float) -> None:
        self.w[self.base + 1 + i] = value

    def end(self) -> None:
        """End a write: the version turns even (the fields are whole)."""
        self.w[self.base] += 1.0

    def read_into(self, out: MutableSequence[float]) -> bool:
        """Copy the fields into ``out`` (preallocated, N_FIELDS long); False if every try saw
        the writer mid-store (``out`` is then left as the last whole copy it held)."""
        w = self.w
        b = self.base
        c = self._scratch
        for _ in range(READ_TRIES):
            v = w[b]
            if v % 2.0 != 0.0:
                continue
            for i in range(N_FIELDS):
                c[i] = w[b + 1 + i]
            if w[b] == v:
                for i in range(N_FIELDS):
                    out[i] = c[i]
                return True
        return False

    @property
    def version(self) -> float:
        return self.w[self.base]


class TeleopPort:
    """The two slots and the link flag, over ``buffer`` (``PORT_BYTES``; a local one if None).

    ``attach``: the buffer's contents are kept (the loop process attaching to the daemon's
    segment); otherwise the slots start empty (seq −1, fields NaN) with the link up.
    """

    def __init__(self, buffer: memoryview | None = None, attach: bool = False) -> None:
        if buffer is None:
            self._bytes = bytearray(PORT_BYTES)
            buffer = memoryview(self._bytes)
        self.words = cast("MutableSequence[float]", buffer.cast("B")[:PORT_BYTES].cast("d"))
        self.own = Slot(self.words, 0)
        self.peer = Slot(self.words, _SLOT_WORDS)
        self._link = 2 * _SLOT_WORDS
        if not attach:
            for base in (0, _SLOT_WORDS):
                self.words[base] = 0.0
                for i in range(N_FIELDS):
                    self.words[base + 1 + i] = math.nan
                self.words[base + 1 + SEQ] = -1.0
            self.words[self._link] = 1.0

    @property
    def link_up(self) -> bool:
        """The peer's liveliness token is seen (or was never watched)."""
        return self.words[self._link] != 0.0

    def set_link(self, up: bool) -> None:
        self.words[self._link] = 1.0 if up else 0.0
