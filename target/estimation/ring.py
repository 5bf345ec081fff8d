"""A preallocated ring buffer of floats: the last ``size`` samples, no growth."""

from __future__ import annotations

from hapticbox.common.errors import EstimatorError


class Ring:
    """The last ``size`` values pushed; ``back(j)`` is the value ``j`` pushes ago.

    ``filled`` counts the valid entries (at most ``size``). The storage is one
    list allocated at construction and overwritten in place.
    """

    __slots__ = ("buf", "filled", "head", "size")

    def __init__(self, size: int) -> None:
        if size < 1:
            raise EstimatorError([("estimator", f"ring size must be >= 1, got {size}")])
        self.size = size
        self.buf = [0.0] * size
        self.head = -1
        self.filled = 0

    def clear(self) -> None:
        self.head = -1
        self.filled = 0

    def push(self, value: float) -> None:
        h = self.head + 1
        if h == self.size:
            h = 0
        self.head = h
        self.buf[h] = value
        if self.filled < self.size:
            self.filled += 1

    def fill(self, value: float) -> None:
        """Make every entry ``value`` (as if it had been pushed ``size`` times)."""
        for i in range(self.size):
            self.buf[i] = value
        self.head = self.size - 1
        self.filled = self.size

    def back(self, j: int) -> float:
        """The value pushed ``j`` pushes ago (``back(0)`` is the latest); ``j < filled``."""
        return self.buf[(self.head - j) % self.size]
