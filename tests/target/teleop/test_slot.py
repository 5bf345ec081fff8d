"""The seqlock slots: a whole state crosses; a torn one (the writer mid-store) never does."""

from __future__ import annotations

import math

from hapticbox.target.teleop.slot import FIELDS, N_FIELDS, POSITION, SEQ, TeleopPort


def test_a_written_state_is_read_whole() -> None:
    port = TeleopPort()
    out = [math.nan] * N_FIELDS
    assert port.peer.read_into(out)
    assert out[SEQ] == -1.0  # empty: seq −1
    port.peer.begin()
    for i in range(N_FIELDS):
        port.peer.set(i, float(i + 10))
    port.peer.end()
    assert port.peer.read_into(out)
    assert out == [float(i + 10) for i in range(len(FIELDS))]


def test_a_write_in_progress_is_not_read() -> None:
    port = TeleopPort()
    out = [math.nan] * N_FIELDS
    port.own.begin()
    port.own.set(SEQ, 1.0)
    port.own.set(POSITION, 0.25)
    port.own.end()
    assert port.own.read_into(out)
    port.own.begin()  # the writer stops half-way
    port.own.set(POSITION, 9.0)
    assert not port.own.read_into(out)
    assert out[POSITION] == 0.25  # the last whole copy is kept
    port.own.end()
    assert port.own.read_into(out)
    assert out[POSITION] == 9.0


def test_two_views_of_one_buffer_share_the_state_and_the_link_flag() -> None:
    buf = bytearray(1024)
    a = TeleopPort(memoryview(buf))
    b = TeleopPort(memoryview(buf), attach=True)  # the loop process's view of the segment
    a.peer.begin()
    a.peer.set(SEQ, 7.0)
    a.peer.end()
    out = [math.nan] * N_FIELDS
    assert b.peer.read_into(out)
    assert out[SEQ] == 7.0
    assert b.link_up
    a.set_link(False)
    assert not b.link_up
