"""The firmware core in software-in-the-loop, through ctypes, against the Python codec.

Every test steps the device tick by tick (``Firmware.step``), so nothing
depends on wall-clock time or machine load.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from hapticbox.common.errors import DeviceError
from hapticbox.target.device import sil
from hapticbox.target.device import wire as w
from hypothesis import given, settings
from hypothesis import strategies as st

PERIOD = 80_000  # 1 kHz on the SIL's 80 MHz timer


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> sil.SilLibrary:
    path = sil.build_library(cache_dir=tmp_path_factory.mktemp("sil-cache"))
    return sil.load_library(path)


class Host:
    """A minimal host on the Python codec, talking to one SIL firmware."""

    def __init__(self, fw: sil.Firmware) -> None:
        self.fw = fw
        self.dec = w.FrameDecoder()
        self.buf = bytearray(w.COMMAND_WIRE_SIZE)

    def send(self, frame: w.Frame) -> None:
        self.fw.feed(frame.encode())

    def recv(self) -> list[w.Frame]:
        return self.dec.feed(self.fw.drain_tx())

    def ask(self, frame: w.Frame) -> list[w.Frame]:
        self.send(frame)
        return self.recv()

    def command(self, seq: int, dac: int, enable: bool = True) -> None:
        n = w.encode_command_into(self.buf, seq, dac, enable)
        self.fw.feed(bytes(self.buf[:n]))

    def tick(self) -> list[w.Frame]:
        self.fw.step()
        return self.recv()

    def sample(self) -> w.Sample:
        frames = self.tick()
        samples = [f for f in frames if isinstance(f, w.Sample)]
        assert len(samples) == 1, frames
        return samples[0]

    def connect(self, watchdog_us: int = 0, flags: int = 0) -> w.Info:
        (info,) = self.ask(w.Hello(tag=1))
        assert isinstance(info, w.Info)
        w.check_info(info)
        (ack,) = self.ask(w.Config(tag=2, period_ticks=PERIOD, watchdog_us=watchdog_us, flags=flags))
        assert isinstance(ack, w.Ack)
        assert (ack.tag, ack.acked, ack.state) == (2, w.FrameType.CONFIG, w.RunState.CONFIGURED)
        (ack,) = self.ask(w.Start(tag=3))
        assert isinstance(ack, w.Ack)
        assert ack.state == w.RunState.STREAMING
        return info


def test_the_library_matches_its_ctypes_mirror_and_is_cached(tmp_path: Path, library: sil.SilLibrary) -> None:
    first = sil.build_library(cache_dir=tmp_path)
    assert first.name == "libhbfw_sil.so"
    mtime = first.stat().st_mtime_ns
    assert sil.build_library(cache_dir=tmp_path) == first  # cached: not rebuilt
    assert first.stat().st_mtime_ns == mtime
    sil.SilLibrary(first)  # checks the struct layouts against C's offsetof
    assert [p.name for p in tmp_path.rglob("*") if p.is_file()] == ["libhbfw_sil.so"]


def test_concurrent_builds_give_one_library(tmp_path: Path) -> None:
    results: list[Path] = []
    errors: list[BaseException] = []

    def build() -> None:
        try:
            results.append(sil.build_library(cache_dir=tmp_path))
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=build) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert len(set(results)) == 1
    assert [p.name for p in tmp_path.rglob("*") if p.is_file()] == ["libhbfw_sil.so"]  # no temp left


def test_a_missing_compiler_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(DeviceError, match="no C compiler"):
        sil.build_library(cache_dir=tmp_path, cc="/nonexistent/cc")


def test_unknown_board_fields_are_refused(library: sil.SilLibrary) -> None:
    with pytest.raises(DeviceError, match="unknown SIL board field 'timer_mhz'"):
        sil.Firmware({"timer_mhz": 80}, library=library)
    with pytest.raises(DeviceError, match="at most 8"):
        sil.Firmware({"name": "a-long-board-name"}, library=library)


# --- codec cross-checks: Python and C agree byte for byte ---------------------------------


@pytest.mark.parametrize("cls", list(w.FRAME_CLASSES.values()), ids=lambda c: c.__name__)
def test_layouts_agree(library: sil.SilLibrary, cls: type) -> None:
    fmt = cls.STRUCT.format  # type: ignore[attr-defined]
    assert fmt.startswith("<B")
    py = fmt[2:].replace("8s", "s").replace("16I", "I" * 16)
    assert library.layout(cls.TYPE) == py  # type: ignore[attr-defined]


def test_unknown_types_have_no_layout(library: sil.SilLibrary) -> None:
    assert library.layout(0x42) is None
    assert library.layout(0x00) is None


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_crc_and_cobs_agree(data: bytes) -> None:
    lib = sil.load_library(sil.build_library())
    assert lib.crc16(data) == w.crc16(data)
    enc = w.cobs_encode(data)
    assert lib.cobs_encode(data) == enc
    assert lib.cobs_decode(enc) == data


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=60))
def test_cobs_decoders_agree_on_garbage(data: bytes) -> None:
    lib = sil.load_library(sil.build_library())
    try:
        py: bytes | None = w.cobs_decode(data)
    except DeviceError:
        py = None
    assert lib.cobs_decode(data) == py


def _field_strategy(fmt_char: str) -> st.SearchStrategy[int | bytes]:
    return {
        "B": st.integers(0, 0xFF),
        "H": st.integers(0, 0xFFFF),
        "I": st.integers(0, 0xFFFFFFFF),
        "h": st.integers(-0x8000, 0x7FFF),
        "i": st.integers(-0x80000000, 0x7FFFFFFF),
        "s": st.binary(min_size=8, max_size=8),
    }[fmt_char]


@st.composite
def _frames(draw: st.DrawFn) -> w.Frame:
    cls = draw(st.sampled_from(list(w.FRAME_CLASSES.values())))
    layout = cls.STRUCT.format[2:].replace("8s", "s").replace("16I", "I" * 16)
    values = [draw(_field_strategy(c)) for c in layout]
    return cls(*values)  # type: ignore[return-value]


@settings(max_examples=400, deadline=None)
@given(_frames())
def test_python_frames_decode_in_c_and_come_back_identical(frame: w.Frame) -> None:
    lib = sil.load_library(sil.build_library())
    wire_bytes = frame.encode()
    assert lib.reencode(wire_bytes) == wire_bytes
    assert w.decode_frame(lib.reencode(wire_bytes)) == frame


def test_c_refuses_what_python_refuses(library: sil.SilLibrary) -> None:
    good = w.Sample(seq=1).encode()
    raw = bytearray(w.cobs_decode(good[:-1]))
    raw[2] ^= 4
    with pytest.raises(DeviceError, match="CRC mismatch"):
        library.reencode(w.cobs_encode(raw))
    with pytest.raises(DeviceError, match="unknown frame type"):
        library.reencode(_wire(b"\x42\x01"))
    with pytest.raises(DeviceError, match="payload shorter"):
        library.reencode(_wire(w.Sample().payload()[:-1]))
    with pytest.raises(DeviceError, match="payload longer"):
        library.reencode(_wire(w.Sample().payload() + b"\x01"))
    with pytest.raises(DeviceError, match="not valid COBS"):
        library.reencode(b"\x09\x01")


def _wire(payload: bytes) -> bytes:
    crc = w.crc16(payload)
    return w.cobs_encode(payload + bytes((crc & 0xFF, crc >> 8))) + b"\0"


def test_frames_the_device_sends_decode_in_python_byte_for_byte(library: sil.SilLibrary) -> None:
    fw = sil.Firmware(library=library)
    fw.feed(w.Hello(tag=5).encode())
    fw.feed(w.Config(tag=6, period_ticks=PERIOD).encode())
    fw.feed(w.Start(tag=7).encode())
    fw.feed(w.StatsRequest(tag=8).encode())
    fw.feed(w.Config(tag=9, period_ticks=PERIOD).encode())  # refused while streaming
    raw = fw.drain_tx()
    frames = w.FrameDecoder().feed(raw)
    assert [type(f).__name__ for f in frames] == ["Info", "Ack", "Ack", "Stats", "ErrorReport"]
    # re-encoding what Python decoded gives the device's bytes exactly
    assert b"".join(f.encode() for f in frames) == raw
    err = frames[-1]
    assert isinstance(err, w.ErrorReport)
    assert (err.tag, err.code, err.about) == (9, w.ErrorCode.BAD_STATE, w.FrameType.CONFIG)


# --- the device through ctypes --------------------------------------------------------------


def test_handshake_reports_the_board(library: sil.SilLibrary) -> None:
    fw = sil.Firmware({"name": "BENCH", "timer_hz": 100_000_000, "counts_num": 2000}, library=library)
    h = Host(fw)
    (info,) = h.ask(w.Hello(tag=42))
    assert isinstance(info, w.Info)
    assert info.tag == 42
    assert (info.proto_major, info.proto_minor) == (w.PROTOCOL_MAJOR, w.PROTOCOL_MINOR)
    assert info.board_name == "BENCH"
    assert info.timer_hz == 100_000_000
    assert info.counts_per_rev == pytest.approx(2000 / 9)
    assert info.torque_per_volt == pytest.approx(-0.274)
    assert info.capabilities == 0x1F
    w.check_info(info)
    assert w.Status.CONNECTED in fw.status
    ev = fw.events()
    assert [e.kind for e in ev] == [sil.EventKind.HELLO]
    assert ev[0].code == 1


def test_a_version_mismatch_is_refused_by_the_device(library: sil.SilLibrary) -> None:
    fw = sil.Firmware(library=library)
    h = Host(fw)
    info, err = h.ask(w.Hello(tag=1, major=w.PROTOCOL_MAJOR + 1))
    assert isinstance(info, w.Info)
    assert isinstance(err, w.ErrorReport)
    assert err.code == w.ErrorCode.VERSION_MISMATCH
    assert err.detail == w.PROTOCOL_MAJOR << 8 | w.PROTOCOL_MINOR
    (refused,) = h.ask(w.Config(tag=2, period_ticks=PERIOD))
    assert isinstance(refused, w.ErrorReport)
    assert refused.code == w.ErrorCode.NOT_CONNECTED
    assert fw.state == w.RunState.IDLE
    assert [e.code for e in fw.events() if e.kind == sil.EventKind.HELLO] == [0]


def test_stream_samples_and_commands_apply_at_the_next_tick(library: sil.SilLibrary) -> None:
    fw = sil.Firmware(library=library)
    h = Host(fw)
    h.connect()
    assert fw.ticking
    assert fw.period_ticks == PERIOD
    t0 = fw.timer
    fw.no_edge = False
    for k in range(200):
        fw.set_inputs(count=k * 3 - 100, edge_t=t0 + (k + 1) * PERIOD - 50, edge_count=k * 3 - 100, adc=k)
        s = h.sample()
        assert s.seq == k
        assert s.t == t0 + (k + 1) * PERIOD
        assert s.count == k * 3 - 100
        assert s.edge_t == t0 + (k + 1) * PERIOD - 50
        assert s.adc == k
        if k == 0:
            assert s.cmd_seq == w.NO_COMMAND
            assert s.dac == 0
        else:
            # the answer to sample k-1 is on the outputs from tick k
            assert s.cmd_seq == k - 1
            assert s.dac == (k - 1) * 10 - 500
            assert w.Status.CMD_NEW in w.Status(s.status)
            assert fw.dac == s.dac
        h.command(s.seq, k * 10 - 500, enable=True)
        assert fw.dac == s.dac  # not applied on arrival
    c = fw.counters()
    assert c["cmd_on_time"] == 200
    assert c["cmd_missing"] == 0
    assert c["cmd_late"] == 0
    assert c["samples"] == 200
    assert h.dec.counters.lost_samples == 0
    assert fw.enable


def test_late_missing_and_out_of_order_are_counted_and_flagged(library: sil.SilLibrary) -> None:
    fw = sil.Firmware(library=library)
    h = Host(fw)
    h.connect(watchdog_us=20_000)
    s0 = h.sample()
    s1 = h.sample()
    assert w.Status.CMD_MISSING in w.Status(s1.status)
    h.command(s0.seq, 100)  # late
    s2 = h.sample()
    assert w.Status.CMD_LATE in w.Status(s2.status)
    assert s2.cmd_seq == s0.seq
    h.command(s0.seq, 200)  # duplicate
    h.command(s2.seq + 5, 300)  # for a sample not sent yet
    h.command(s2.seq, 400)
    s3 = h.sample()
    assert s3.dac == 400
    c = fw.counters()
    assert (c["cmd_late"], c["cmd_on_time"], c["cmd_out_of_order"], c["cmd_missing"]) == (1, 1, 2, 1)
    drops = [e for e in fw.events() if e.kind == sil.EventKind.DROP]
    assert [sil.DropReason(e.code) for e in drops] == [sil.DropReason.CMD_OUT_OF_ORDER] * 2
    assert [e.b for e in drops] == [s0.seq, s2.seq + 5]


def test_watchdog_trips_after_watchdog_ms_and_stays_latched_until_arm(library: sil.SilLibrary) -> None:
    fw = sil.Firmware(library=library)
    h = Host(fw)
    h.connect(watchdog_us=5_000)  # 5 periods
    assert fw.watchdog_ticks == 5 * PERIOD
    s = h.sample()
    for _ in range(20):  # a healthy host
        h.command(s.seq, -3000)
        s = h.sample()
    assert fw.dac == -3000
    assert fw.enable
    fw.advance(PERIOD // 10)  # the last command arrives 0.1 period after its sample
    t_last = fw.timer
    h.command(s.seq, -3000)
    fw.advance(-(PERIOD // 10))
    fw.events()
    # the host goes silent: the outputs hold for the watchdog, then drop
    ticks = 0
    wd: w.WatchdogEvent | None = None
    while wd is None:
        frames = h.tick()
        ticks += 1
        assert ticks <= 6, "the watchdog did not trip"
        wd = next((f for f in frames if isinstance(f, w.WatchdogEvent)), None)
        if wd is None:
            assert fw.enable
            assert fw.dac == -3000
    assert ticks == 6  # 5.9 periods after the command: the first tick at or past 5 periods
    assert fw.dac == 0
    assert not fw.enable
    assert wd.t_last_cmd == t_last
    assert wd.elapsed_ticks == fw.timer - t_last == 5 * PERIOD + PERIOD * 9 // 10
    assert wd.watchdog_ticks == 5 * PERIOD
    assert wd.cmd_seq == s.seq
    sample_after = next(f for f in frames if isinstance(f, w.Sample))
    assert w.Status.WATCHDOG_LATCHED in w.Status(sample_after.status)
    assert frames.index(wd) < frames.index(sample_after)
    ev = [e for e in fw.events() if e.kind == sil.EventKind.WATCHDOG]
    assert len(ev) == 1
    assert ev[0].b == wd.elapsed_ticks
    assert ev[0].t == wd.t_zero
    # commands do not unlatch it
    s = sample_after
    for _ in range(50):
        h.command(s.seq, 5000)
        s = h.sample()
        assert w.Status.WATCHDOG_LATCHED in w.Status(s.status)
        assert fw.dac == 0
        assert not fw.enable
    assert fw.counters()["cmd_rejected"] == 50
    assert fw.counters()["watchdog_trips"] == 1
    # re-arm
    (ack,) = h.ask(w.Arm(tag=9))
    assert isinstance(ack, w.Ack)
    assert w.Status.WATCHDOG_LATCHED not in w.Status(ack.status)
    s = h.sample()
    assert not fw.enable  # safe until a new command
    h.command(s.seq, 5000)
    h.sample()
    assert fw.dac == 5000
    assert fw.enable


def test_stop_disarms_and_fault_lines_latch(library: sil.SilLibrary) -> None:
    fw = sil.Firmware(library=library)
    h = Host(fw)
    h.connect()
    s = h.sample()
    h.command(s.seq, 1000)
    s = h.sample()
    assert fw.enable
    fw.amp_fault = True
    h.command(s.seq, 1000)
    frames = h.tick()
    assert not fw.enable
    assert fw.dac == 0
    err = next(f for f in frames if isinstance(f, w.ErrorReport))
    assert err.code == w.ErrorCode.FAULT_LINE
    (refused,) = h.ask(w.Arm(tag=4))
    assert isinstance(refused, w.ErrorReport)
    assert refused.code == w.ErrorCode.LINES_ASSERTED
    fw.amp_fault = False
    (ack,) = h.ask(w.Arm(tag=5))
    assert isinstance(ack, w.Ack)
    (ack,) = h.ask(w.Stop(tag=6))
    assert isinstance(ack, w.Ack)
    assert ack.state == w.RunState.CONFIGURED
    assert not fw.ticking
    fw.tick()  # a stray tick after STOP sends nothing
    assert fw.drain_tx() == b""
    (stats,) = h.ask(w.StatsRequest(tag=7))
    assert isinstance(stats, w.Stats)
    assert stats.fault_trips == 1
    assert stats.counters() == fw.counters()


@settings(max_examples=100, deadline=None)
@given(st.lists(st.binary(min_size=1, max_size=40), max_size=30))
def test_garbage_never_moves_the_outputs(chunks: list[bytes]) -> None:
    fw = sil.Firmware(library=sil.load_library(sil.build_library()))
    h = Host(fw)
    h.connect(watchdog_us=100_000)
    s = h.sample()
    writes = fw.dac_writes
    for c in chunks:
        fw.feed(c)
        fw.feed(b"\0")
        s = h.sample()
    # random bytes pass the CRC-16 only by chance, and then still need COMMAND's length,
    # a valid sequence number and a valid flag byte: nothing here may reach the DAC
    assert fw.dac_writes == writes
    assert fw.dac == 0
    assert not fw.enable
    assert s.seq == len(chunks)
