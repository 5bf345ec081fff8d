"""The device protocol codec (hapticbox.target.device.wire): framing, frames, the streaming decoder."""

from __future__ import annotations

import dataclasses
import random

import pytest
from hapticbox.common.errors import DeviceError
from hapticbox.target.device import wire as w
from hypothesis import given, settings
from hypothesis import strategies as st

ALL_FRAMES: list[w.Frame] = [
    w.Hello(tag=7, major=1, minor=0),
    w.Config(tag=8, period_ticks=80_000, watchdog_us=3000, flags=int(w.ConfigFlags.DROP_LATE)),
    w.Start(tag=9),
    w.Stop(tag=10),
    w.Arm(tag=11),
    w.Command(seq=0xFFFFFFFF, dac=-32768, flags=1),
    w.StatsRequest(tag=12),
    w.Info(
        tag=7,
        fw_major=1,
        fw_minor=2,
        fw_patch=3,
        board=b"SIL\0\0\0\0\0",
        timer_hz=80_000_000,
        timer_bits=32,
        min_period_ticks=8000,
        counts_num=128000,
        counts_den=9,
        dac_bits=16,
        dac_full_scale_uv=10_000_000,
        adc_bits=16,
        adc_min_uv=-10_000_000,
        adc_max_uv=10_000_000,
        torque_per_volt_unm=-274_000,
        transducer_unm_per_v=1_000_000,
        capabilities=0x1F,
    ),
    w.Ack(tag=9, acked=w.FrameType.START, state=w.RunState.STREAMING, status=0x2020, next_seq=5),
    w.Sample(
        seq=5, t=0xFFFFFFF0, count=-5, edge_t=123, edge_count=-4, adc=65535, status=0x3FFF, dac=-1, cmd_seq=4
    ),
    w.WatchdogEvent(seq=9, t_zero=400, t_last_cmd=100, elapsed_ticks=300, cmd_seq=5, watchdog_ticks=240),
    w.Stats(tag=12, state=2, status=0x20, **{n: i * 1000 + 1 for i, n in enumerate(w.STATS_COUNTERS)}),
    w.ErrorReport(tag=3, code=w.ErrorCode.VERSION_MISMATCH, about=w.FrameType.HELLO, detail=0x0100),
]


def test_crc16_is_ccitt_false() -> None:
    assert w.crc16(b"123456789") == 0x29B1
    assert w.crc16(b"") == 0xFFFF
    # continuing a CRC over a split input gives the CRC of the whole
    assert w.crc16(b"6789", w.crc16(b"12345")) == 0x29B1


@pytest.mark.parametrize(
    ("raw", "enc"),
    [
        (b"", b"\x01"),
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),  # a 254-run at the end: no extra block
        (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255))),
        (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    ],
)
def test_cobs_matches_the_published_examples(raw: bytes, enc: bytes) -> None:
    assert w.cobs_encode(raw) == enc
    assert w.cobs_decode(enc) == raw


@given(st.binary(max_size=600))
def test_cobs_round_trips_and_has_no_zero(raw: bytes) -> None:
    enc = w.cobs_encode(raw)
    assert 0 not in enc
    assert len(enc) <= len(raw) + len(raw) // 254 + 1
    assert w.cobs_decode(enc) == raw


@pytest.mark.parametrize("bad", [b"\x00", b"\x05\x11", b"\x03\x11\x00", b"\x02"[:0] + b"\x03\x01"])
def test_cobs_decode_refuses_invalid_blocks(bad: bytes) -> None:
    with pytest.raises(DeviceError, match="COBS"):
        w.cobs_decode(bad)


def test_the_documented_command_frame() -> None:
    # the example in docs/device-protocol.md
    frame = w.Command(seq=1, dac=-1000, flags=1)
    assert frame.payload().hex(" ") == "06 01 00 00 00 18 fc 01"
    assert frame.encode().hex(" ") == "03 06 01 01 01 06 18 fc 01 db a5 00"
    assert len(frame.encode()) == w.COMMAND_WIRE_SIZE == 12


def test_frame_sizes_are_the_documented_ones() -> None:
    sizes = {cls.TYPE.name: cls.STRUCT.size for cls in w.FRAME_CLASSES.values()}
    assert sizes == {
        "HELLO": 5,
        "CONFIG": 12,
        "START": 3,
        "STOP": 3,
        "ARM": 3,
        "COMMAND": 8,
        "STATS_REQUEST": 3,
        "INFO": 57,
        "ACK": 11,
        "SAMPLE": 31,
        "WATCHDOG": 25,
        "STATS": 70,
        "ERROR": 9,
    }
    assert w.SAMPLE_WIRE_SIZE == 35
    for f in ALL_FRAMES:  # payload + CRC + one COBS byte + delimiter, for every frame here
        assert len(f.encode()) == len(f.payload()) + 4


@pytest.mark.parametrize("frame", ALL_FRAMES, ids=lambda f: type(f).__name__)
def test_every_frame_round_trips(frame: w.Frame) -> None:
    wire_bytes = frame.encode()
    assert wire_bytes[-1] == 0
    assert 0 not in wire_bytes[:-1]
    assert w.decode_frame(wire_bytes) == frame
    assert w.decode_frame(wire_bytes[:-1]) == frame
    assert w.decode_payload(frame.payload()) == frame
    assert w.FrameDecoder().feed(wire_bytes) == [frame]


def test_fields_are_little_endian() -> None:
    p = w.Sample(seq=0x04030201, t=0x0D0C0B0A, count=-2, adc=0x1234, status=0x0201, dac=-2).payload()
    assert p[1:5] == b"\x01\x02\x03\x04"
    assert p[5:9] == b"\x0a\x0b\x0c\x0d"
    assert p[9:13] == b"\xfe\xff\xff\xff"
    assert p[21:23] == b"\x34\x12"
    assert p[23:25] == b"\x01\x02"
    assert p[25:27] == b"\xfe\xff"
    assert p[27:31] == b"\xff\xff\xff\xff"  # cmd_seq defaults to NO_COMMAND


def test_out_of_range_fields_are_refused_on_encode() -> None:
    with pytest.raises(DeviceError, match="cannot encode"):
        w.Command(seq=1, dac=40000).encode()
    with pytest.raises(DeviceError, match="cannot encode"):
        w.Command(seq=-1, dac=0).encode()
    with pytest.raises(DeviceError, match="COMMAND"):
        w.encode_command_into(bytearray(w.COMMAND_WIRE_SIZE), 1, -40000, True)
    with pytest.raises(DeviceError, match="needs 12 bytes"):
        w.encode_command_into(bytearray(11), 1, 0, True)


def test_decode_frame_names_what_is_wrong() -> None:
    good = w.Sample(seq=1).encode()
    raw = bytearray(w.cobs_decode(good[:-1]))
    raw[3] ^= 0x10
    with pytest.raises(DeviceError, match="CRC mismatch"):
        w.decode_frame(w.cobs_encode(raw))
    with pytest.raises(DeviceError, match="truncated"):
        w.decode_frame(w.cobs_encode(b"\x83\x00"))
    short = w.Sample().payload()[:-1]
    with pytest.raises(DeviceError, match="SAMPLE payload is 31 bytes"):
        w.decode_frame(_wire(short))
    with pytest.raises(DeviceError, match="unknown frame type 0x42"):
        w.decode_frame(_wire(b"\x42\x00"))
    with pytest.raises(DeviceError, match="at most 255"):
        w.decode_frame(b"\x01" * 256)


def _wire(payload: bytes) -> bytes:
    crc = w.crc16(payload)
    return w.cobs_encode(payload + bytes((crc & 0xFF, crc >> 8))) + b"\0"


def test_encode_command_into_matches_encode_and_allocates_no_buffer() -> None:
    buf = bytearray(64)
    for seq, dac, en in [(0, 0, False), (1, -1000, True), (0xFFFFFFFF, 32767, True), (255, -32768, False)]:
        n = w.encode_command_into(buf, seq, dac, en)
        assert bytes(buf[:n]) == w.Command(seq=seq, dac=dac, flags=int(en)).encode()
        assert n == w.COMMAND_WIRE_SIZE


def test_decode_sample_into_fills_the_given_object() -> None:
    s = w.Sample(seq=3, t=99, count=-7, edge_t=98, edge_count=-7, adc=512, status=0x20, dac=5, cmd_seq=2)
    out = w.Sample()
    assert w.decode_sample_into(s.payload(), out) is out
    assert out == s
    with pytest.raises(DeviceError, match="SAMPLE payload"):
        w.decode_sample_into(s.payload()[:-1], out)


def test_decoder_reuses_the_sample_object_and_takes_any_chunking() -> None:
    mine = w.Sample()
    dec = w.FrameDecoder(sample=mine)
    stream = b"".join(w.Sample(seq=i, count=i * 3, t=i * 80_000).encode() for i in range(50))
    got = []
    rng = random.Random(1)
    i = 0
    while i < len(stream):
        k = rng.randint(1, 40)
        for f in dec.feed(stream[i : i + k]):
            assert f is mine
            got.append((f.seq, f.count, f.t))
        i += k
    assert got == [(i, i * 3, i * 80_000) for i in range(50)]
    assert dec.counters.frames == 50
    assert dec.counters.dropped() == 0


def test_decoder_counts_every_kind_of_bad_frame() -> None:
    dec = w.FrameDecoder()
    good = w.Sample(seq=1).encode()
    flipped = bytearray(w.cobs_decode(good[:-1]))
    flipped[5] ^= 1
    frames = dec.feed(
        b"\0\0"  # empty frames: ignored, not counted
        + b"\x05\x11\x22\0"  # bad COBS (block runs past the end)
        + w.cobs_encode(flipped)
        + b"\0"  # bad CRC
        + _wire(b"\x42")  # unknown type
        + _wire(w.Sample().payload()[:-2])  # truncated
        + _wire(w.Sample().payload() + b"\x00")  # longer than its type
        + b"\x01" * 300
        + b"\0"  # oversize
        + w.cobs_encode(b"\x83")
        + b"\0"  # shorter than type + CRC
        + good
    )
    c = dec.counters
    assert [type(f).__name__ for f in frames] == ["Sample"]
    assert (c.bad_cobs, c.bad_crc, c.unknown_type, c.truncated, c.oversize) == (1, 1, 1, 2, 2)
    assert c.frames == 1


def test_extensible_frames_accept_a_longer_payload_from_a_later_minor_version() -> None:
    info = ALL_FRAMES[7]
    assert isinstance(info, w.Info)
    dec = w.FrameDecoder()
    assert dec.feed(_wire(info.payload() + b"\x01\x02\x03")) == [info]
    assert dec.feed(_wire(w.Ack().payload() + b"\x00")) == []
    assert dec.counters.oversize == 1


def test_decoder_drops_out_of_order_samples_and_counts_gaps() -> None:
    dec = w.FrameDecoder()
    seqs = [10, 11, 13, 12, 13, 20, 0xFFFFFFFF - 1]
    got = [f.seq for s in seqs for f in dec.feed(w.Sample(seq=s).encode()) if isinstance(f, w.Sample)]
    assert got == [10, 11, 13, 20]
    assert dec.counters.out_of_order == 3  # 12 and 13 again are not after 13; 2^32-2 is "before" 20
    assert dec.counters.lost_samples == 1 + 6
    dec.reset()
    assert [f.seq for f in dec.feed(w.Sample(seq=3).encode()) if isinstance(f, w.Sample)] == [3]
    # the sequence wraps
    dec = w.FrameDecoder()
    got = [f.seq for s in (0xFFFFFFFE, 0xFFFFFFFF, 0, 1) for f in dec.feed(w.Sample(seq=s).encode())]
    assert got == [0xFFFFFFFE, 0xFFFFFFFF, 0, 1]
    assert dec.counters.lost_samples == 0


def test_decoder_resynchronises_after_garbage_without_a_delimiter() -> None:
    dec = w.FrameDecoder()
    assert dec.feed(b"\x07\x99\x12") == []
    assert dec.pending == 3
    assert dec.feed(b"\0" + w.Stop(tag=4).encode()) == [w.Stop(tag=4)]
    assert dec.counters.bad_cobs + dec.counters.bad_crc + dec.counters.truncated == 1


def test_info_conversions() -> None:
    info = ALL_FRAMES[7]
    assert isinstance(info, w.Info)
    assert info.board_name == "SIL"
    assert info.counts_per_rev == pytest.approx(14222.222222)
    assert info.max_rate_hz == 10_000
    assert info.dac_volts_per_code == pytest.approx(10 / 32768)
    assert info.dac_code(10.0) == 32767
    assert info.dac_code(-10.0) == -32768
    assert info.dac_code(-20.0) == -32768
    assert info.dac_code(1.0) == 3277
    assert info.adc_volts(0) == pytest.approx(-10.0)
    assert info.adc_volts(32768) == pytest.approx(0.0)
    assert info.torque_per_volt == pytest.approx(-0.274)
    assert info.transducer_gain == pytest.approx(1.0)
    with pytest.raises(DeviceError, match="NaN"):
        info.dac_code(float("nan"))
    unknown = w.Info(counts_num=0, counts_den=0, torque_per_volt_unm=0)
    assert unknown.counts_per_rev is None
    assert unknown.torque_per_volt is None


def test_check_info_refuses_another_major_version() -> None:
    info = ALL_FRAMES[7]
    assert isinstance(info, w.Info)
    w.check_info(info)
    w.check_info(dataclasses.replace(info, proto_minor=9))  # a later minor is compatible
    with pytest.raises(DeviceError, match=r"speaks 2\.0, this host 1\.0"):
        w.check_info(dataclasses.replace(info, proto_major=2))
    with pytest.raises(DeviceError, match="timer"):
        w.check_info(dataclasses.replace(info, timer_bits=40))
    with pytest.raises(DeviceError, match="DAC full scale of 0 µV"):
        w.check_info(dataclasses.replace(info, dac_full_scale_uv=0))
    with pytest.raises(DeviceError, match="DAC full scale of -5 µV"):
        w.check_info(dataclasses.replace(info, dac_full_scale_uv=-5))
    with pytest.raises(DeviceError, match="ADC range of 7 .. 7 µV"):
        w.check_info(dataclasses.replace(info, adc_min_uv=7, adc_max_uv=7))


def test_error_report_describes_itself() -> None:
    text = w.ErrorReport(tag=3, code=w.ErrorCode.BAD_CONFIG, about=w.FrameType.CONFIG, detail=1).describe()
    assert text == "device error BAD_CONFIG about CONFIG (detail 1, tag 3)"
    assert "code 99" in w.ErrorReport(code=99, about=0x55).describe()


def test_unwrapper_extends_wrapping_counters() -> None:
    u = w.Unwrapper(bits=32)
    assert [u.update(x) for x in (0xFFFFFFF0, 0xFFFFFFFF, 5, 0x7FFFFFFF)] == [
        0xFFFFFFF0,
        0xFFFFFFFF,
        0x100000005,
        0x17FFFFFFF,
    ]
    c = w.Unwrapper(bits=32, signed=True)
    assert [c.update(x & 0xFFFFFFFF) for x in (-3, 2, 0x7FFFFFFF)] == [-3, 2, 0x7FFFFFFF]
    assert c.update(-0x7FFFFFFF & 0xFFFFFFFF) == 0x7FFFFFFF + 2
    t16 = w.Unwrapper(bits=16)
    assert [t16.update(x) for x in (65000, 100, 30000, 100)] == [65000, 65636, 95536, 65636]


# --- fuzz: the decoder never raises and never accepts a frame that was not sent -------------


_frames = st.sampled_from(ALL_FRAMES)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000), st.integers(1, 64))
def test_decoder_never_raises_on_random_bytes(junk: bytes, chunk: int) -> None:
    dec = w.FrameDecoder(track_sequence=False)
    got = [f for i in range(0, len(junk), chunk) for f in dec.feed(junk[i : i + chunk])]
    # random bytes pass a 16-bit CRC only by chance; whatever passes must re-encode to a valid frame
    for f in got:
        assert w.decode_frame(f.encode()) == f
    c = dec.counters
    delimiters = junk.count(0)
    assert c.frames + c.dropped() <= delimiters


@settings(max_examples=400, deadline=None)
@given(
    st.lists(_frames, min_size=1, max_size=12),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 7)), max_size=6),
    st.integers(0, 10**6),
    st.integers(1, 50),
)
def test_decoder_under_bit_flips_and_truncation(
    sent: list[w.Frame], flips: list[tuple[int, int]], cut: int, chunk: int
) -> None:
    frames = [f.encode() for f in sent]
    stream = bytearray(b"".join(frames))
    bounds = []
    pos = 0
    for fr in frames:
        bounds.append((pos, pos + len(fr)))
        pos += len(fr)
    damaged = set()
    for where, bit in flips:
        i = where % len(stream)
        stream[i] ^= 1 << bit
        for k, (a, b) in enumerate(bounds):
            if a <= i < b:
                damaged.add(k)
                if i == b - 1:  # a lost delimiter merges the next frame into this one
                    damaged.add(k + 1)
    cut_at = cut % (len(stream) + 1)
    del stream[cut_at:]
    dec = w.FrameDecoder(track_sequence=False)
    got = [f for i in range(0, len(stream), chunk) for f in dec.feed(bytes(stream[i : i + chunk]))]
    # every frame untouched and complete must come through; nothing else may appear except
    # (with probability ~2^-16 per damaged frame) a damaged frame that still passes the CRC
    intact = [sent[k] for k, (a, b) in enumerate(bounds) if k not in damaged and b <= cut_at]
    accepted_foreign = [f for f in got if f not in sent]
    for f in intact:
        assert f in got
    assert len(accepted_foreign) <= len(damaged)
    for f in accepted_foreign:
        assert w.decode_frame(f.encode()) == f
    assert len(got) + dec.counters.dropped() >= len(intact)
    if not flips:
        # a clean truncation loses only the cut frame, which stays pending
        assert got == [sent[k] for k, (a, b) in enumerate(bounds) if b <= cut_at]
        assert dec.counters.dropped() == 0


@pytest.mark.parametrize("frame", ALL_FRAMES, ids=lambda f: type(f).__name__)
def test_no_single_bit_flip_on_the_wire_is_accepted(frame: w.Frame) -> None:
    wire_bytes = frame.encode()
    for i in range(len(wire_bytes) - 1):
        for bit in range(8):
            bad = bytearray(wire_bytes)
            bad[i] ^= 1 << bit
            dec = w.FrameDecoder(track_sequence=False)
            assert dec.feed(bytes(bad) + b"\0") == [], (i, bit)
            assert dec.counters.dropped() >= 1


@pytest.mark.parametrize("frame", ALL_FRAMES[5:10], ids=lambda f: type(f).__name__)
def test_no_one_two_or_three_bit_error_in_a_frame_passes_the_crc(frame: w.Frame) -> None:
    payload = frame.payload()
    crc = w.crc16(payload)
    raw = payload + bytes((crc & 0xFF, crc >> 8))
    nbits = len(raw) * 8
    rng = random.Random(11)
    patterns = [(i,) for i in range(nbits)] + [(i, j) for i in range(nbits) for j in range(i + 1, nbits)]
    patterns += [tuple(rng.sample(range(nbits), 3)) for _ in range(3000)]
    for bits in patterns:
        bad = bytearray(raw)
        for b in bits:
            bad[b // 8] ^= 1 << (b % 8)
        assert w.FrameDecoder(track_sequence=False).feed(w.cobs_encode(bad) + b"\0") == [], bits
