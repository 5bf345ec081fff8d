"""The ``hbox/<id>/teleop/state`` payload: one side's state as a msgpack array.

``[version, seq, t, position, velocity, force, energy_in, energy_out, safety_state, echo_t,
peer_age, rate, units]`` (docs/protocol.md "Teleoperation": units s, rad, rad/s, N·m, J,
Hz). An array, not a map: it is sent once per tick. :func:`decode` refuses anything else
with :class:`~hapticbox.common.errors.MessageError` naming the field and the reason.
"""

from __future__ import annotations

import math
from collections.abc import MutableSequence, Sequence
from typing import Final

import msgpack
from hapticbox.common.errors import MessageError
from hapticbox.target.teleop.slot import FIELDS, N_FIELDS

#: the payload's version (its first item)
VERSION: Final = 1
#: a rotary knob's units, as a state carries them (a peer with other units is refused)
ROTARY_UNITS: Final = "rad N·m"
#: items in a payload: version, the slot's fields, rate, units
N_ITEMS: Final = 1 + N_FIELDS + 2
#: the largest payload accepted, bytes
MAX_BYTES: Final = 512


def encode(fields: Sequence[float], rate: float, units: str = ROTARY_UNITS) -> bytes:
    """A state (the slot's fields, in order) as the wire payload."""
    out: bytes = msgpack.packb([VERSION, *(float(v) for v in fields), float(rate), units], use_bin_type=True)
    return out


def decode(data: bytes, out: MutableSequence[float]) -> tuple[float, str]:
    """Decode ``data`` into ``out`` (the slot's fields); ``(rate, units)``; MessageError if bad."""
    if len(data) > MAX_BYTES:
        raise MessageError(f"teleop state: {len(data)} bytes is over the {MAX_BYTES}-byte limit")
    try:
        items = msgpack.unpackb(data, raw=False)
    except Exception as e:
        raise MessageError(f"teleop state: not msgpack ({type(e).__name__})") from None
    if not isinstance(items, list) or len(items) != N_ITEMS:
        raise MessageError(f"teleop state: expected an array of {N_ITEMS} items")
    if items[0] != VERSION:
        raise MessageError(f"teleop state: version {items[0]!r}: expected {VERSION}")
    for i, name in enumerate(FIELDS):
        v = items[1 + i]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise MessageError(f"teleop state: {name}: {v!r} is not a number")
        out[i] = float(v)
    rate, units = items[-2], items[-1]
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
        raise MessageError(f"teleop state: rate: {rate!r} is not a rate > 0")
    if not isinstance(units, str):
        raise MessageError(f"teleop state: units: {units!r} is not a string")
    return float(rate), units
