"""A delay line and loss model for the peer path: a test facility, seeded.

Each sample that arrives at time t_a (s, the daemon's monotonic clock) is dropped with
probability p (``teleop.loss``), else released at

    t_r = t_a + d/2 + U(0, j)

with d the round-trip delay (``teleop.delay``: half on each side's receiving path, so a
round trip takes d more) and j the one-way jitter bound (``teleop.jitter``). Draws come
from one :class:`random.Random` seeded with ``teleop.seed``: the same arrivals give the
same drops and delays. With jitter a later sample may overtake an earlier one, as on a
network; the receiver keeps the newest (by the sender's device time). Runs in the daemon's
teleoperation thread, never in the loop's tick.
"""

from __future__ import annotations

import heapq
import random
from typing import Generic, TypeVar

Item = TypeVar("Item")


class DelayLine(Generic[Item]):
    """Delays and drops items; :meth:`push` on arrival, :meth:`due` to take the released ones."""

    def __init__(self, delay: float = 0.0, jitter: float = 0.0, loss: float = 0.0, seed: int = 0) -> None:
        self.one_way = delay / 2.0
        self.jitter = jitter
        self.loss = loss
        self._rng = random.Random(seed)
        self._heap: list[tuple[float, int, Item]] = []
        self._n = 0
        self.dropped = 0
        self.passed = 0

    @property
    def transparent(self) -> bool:
        """No delay, no jitter, no loss: items may bypass the line."""
        return self.one_way == 0.0 and self.jitter == 0.0 and self.loss == 0.0

    def push(self, arrival: float, item: Item) -> None:
        """An item arrived at ``arrival`` s: dropped, or scheduled for release."""
        if self.loss > 0.0 and self._rng.random() < self.loss:
            self.dropped += 1
            return
        extra = self._rng.uniform(0.0, self.jitter) if self.jitter > 0.0 else 0.0
        self._n += 1
        heapq.heappush(self._heap, (arrival + self.one_way + extra, self._n, item))

    def due(self, now: float) -> list[Item]:
        """The items whose release time is ≤ ``now``, in release order."""
        out: list[Item] = []
        heap = self._heap
        while heap and heap[0][0] <= now:
            out.append(heapq.heappop(heap)[2])
        self.passed += len(out)
        return out

    def __len__(self) -> int:
        return len(self._heap)
