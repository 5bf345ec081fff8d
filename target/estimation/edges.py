"""Edge time stamps: which edge was crossed, when, and where.

The encoder model (``hapticbox.common.constants.ENCODER_PHASE`` = φ)::

    count = floor(θ/Δ + φ)

so count ``c`` covers ``θ ∈ [(c − φ)Δ, (c + 1 − φ)Δ)``, and with φ = 0.5 count 0
at power-up is position 0 and ``c·Δ`` is the centre of count ``c``. An edge
*into* ``c``

* moving up (from ``c − 1``) happens at ``θ = (c − φ)Δ``;
* moving down (from ``c + 1``) happens at ``θ = (c + 1 − φ)Δ``.

A :class:`~hapticbox.target.device.base.DeviceReading` carries only the latest
edge of the tick (``edge_ticks``, ``edge_count``). The direction of that edge
is the sign of ``edge_count − count_at_previous_tick``; when they are equal
(the knob crossed an edge and came back within one tick) the last edge's
direction is unknown and its position is one of two boundaries: the tracker
then reports the edge as *ambiguous* and edge estimators do not use its
position.
"""

from __future__ import annotations

import math

from hapticbox.common import constants as C
from hapticbox.common.errors import EstimatorError
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation.base import EncoderSpec


class EdgeTracker:
    """Follows the latest edge from one reading to the next (no allocation per tick).

    After :meth:`update`:

    * ``new`` is True if the reading carries an edge not seen before;
    * ``exact`` is True if that edge's direction (hence position) is known;
    * ``time`` (s, on the clock of ``t``) and ``position`` (rad) describe the
      latest exact edge, ``direction`` is +1 or -1 (0 before any edge);
    * ``seen`` is True once any edge has been seen.

    Raises :class:`EstimatorError` when the reading has no edge but the count
    moved since power-up (``edge_ticks == -1`` and ``count != edge_count``):
    the input has no edge time stamps at all.
    """

    __slots__ = (
        "_inv_timebase",
        "_last_ticks",
        "_prev_count",
        "_started",
        "direction",
        "exact",
        "new",
        "phase",
        "position",
        "seen",
        "step",
        "time",
    )

    def __init__(self, spec: EncoderSpec, phase: float = C.ENCODER_PHASE) -> None:
        self.step = spec.step
        self.phase = phase
        self._inv_timebase = 1.0 / spec.timebase_hz
        self.reset()

    def reset(self) -> None:
        self._last_ticks = -1
        self._prev_count = 0
        self._started = False
        self.new = False
        self.exact = False
        self.seen = False
        self.direction = 0
        self.time = math.nan
        self.position = math.nan

    def edge_position(self, edge_count: int, direction: int) -> float:
        """θ of the edge into ``edge_count`` crossed moving ``direction`` (+1 up, -1 down), rad."""
        if direction > 0:
            return (edge_count - self.phase) * self.step
        return (edge_count + 1 - self.phase) * self.step

    def update(self, sample: DeviceReading) -> bool:
        """Take one reading; return ``self.new and self.exact``."""
        ticks = sample.edge_ticks
        count = sample.count
        if not self._started:
            self._started = True
            self._prev_count = count
            # An edge already present at the first reading predates our history:
            # remember it so it is not mistaken for a new one.
            self._last_ticks = ticks
            if ticks < 0 and count != sample.edge_count:
                raise self._no_edges(sample)
            self.new = False
            self.exact = False
            return False
        if ticks < 0:
            if count != sample.edge_count:
                raise self._no_edges(sample)
            self.new = False
            self.exact = False
            self._prev_count = count
            return False
        if ticks == self._last_ticks:
            self.new = False
            self.exact = False
            self._prev_count = count
            return False
        self._last_ticks = ticks
        self.new = True
        self.seen = True
        ec = sample.edge_count
        d = ec - self._prev_count
        self._prev_count = count
        if d == 0:
            self.exact = False
            return False
        direction = 1 if d > 0 else -1
        self.direction = direction
        self.exact = True
        self.time = ticks * self._inv_timebase
        self.position = self.edge_position(ec, direction)
        return True

    @staticmethod
    def _no_edges(sample: DeviceReading) -> EstimatorError:
        return EstimatorError(
            [
                (
                    "estimator.name",
                    "this estimator needs edge time stamps, but the reading has none "
                    f"(edge_ticks = -1 while count = {sample.count} != edge_count = {sample.edge_count}); "
                    "use a fixed-time estimator or a source with edge time stamps",
                )
            ]
        )
