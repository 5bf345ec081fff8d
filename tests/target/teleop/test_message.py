"""The teleop state payload: round trip, and what is refused names the field."""

from __future__ import annotations

import math

import msgpack
import pytest
from hapticbox.common.errors import MessageError
from hapticbox.target.teleop.message import N_ITEMS, ROTARY_UNITS, decode, encode
from hapticbox.target.teleop.slot import N_FIELDS


def test_round_trip() -> None:
    fields = [float(i) * 0.5 for i in range(N_FIELDS)]
    fields[3] = math.nan
    out = [0.0] * N_FIELDS
    rate, units = decode(encode(fields, 1000.0), out)
    assert (rate, units) == (1000.0, ROTARY_UNITS)
    assert out[:3] == fields[:3]
    assert math.isnan(out[3])
    assert out[4:] == fields[4:]


@pytest.mark.parametrize(
    ("payload", "words"),
    [
        (b"\xc1", "not msgpack"),
        (msgpack.packb([1, 2, 3]), f"array of {N_ITEMS}"),
        (msgpack.packb([2] + [0.0] * (N_ITEMS - 1)), "version 2"),
        (msgpack.packb([1, "x"] + [0.0] * (N_ITEMS - 2)), "seq: 'x' is not a number"),
        (msgpack.packb([1] + [0.0] * N_FIELDS + [-5.0, "rad N·m"]), "rate: -5.0"),
        (msgpack.packb([1] + [0.0] * N_FIELDS + [1000.0, 3]), "units: 3"),
        (b"\x00" * 600, "over the 512-byte limit"),
    ],
)
def test_refused(payload: bytes, words: str) -> None:
    with pytest.raises(MessageError, match=words):
        decode(payload, [0.0] * N_FIELDS)
