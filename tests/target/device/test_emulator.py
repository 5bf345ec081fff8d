"""The SIL emulator on a real pty: the test is the host, speaking the protocol with ``wire``.

Most tests pace the device themselves (``realtime=False``, ``tick()``), so
they are deterministic; one runs the real-time device thread. Every read
from the pty has a deadline; bounds are generous (a loaded 2-core machine).
"""

from __future__ import annotations

import collections
import itertools
import os
import select
import termios
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hapticbox.common import trace as tr
from hapticbox.common.errors import DeviceError, ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.target.device import wire
from hapticbox.target.device.emulator import Emulator
from hapticbox.target.device.plant import PlantModel

FRICTIONLESS = {
    "sim.plant.motor_friction": 0.0,
    "sim.plant.chain_friction": 0.0,
    "sim.plant.viscous_friction": 0.0,
}
PERIOD = 80_000  # 1 kHz at 80 MHz
WAIT = 20.0  # s: the bound of every wait


def pset(**values: object) -> ParameterSet:
    v: dict[str, object] = {"sim.operator.script": "release", **FRICTIONLESS}
    v.update({k.replace("__", "."): x for k, x in values.items()})
    return ParameterSet.default().with_values(v)


class Host:
    """The host side of the pty: raw, non-blocking, frames decoded by ``wire.FrameDecoder``."""

    def __init__(self, path: Path | str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd, termios.TCSANOW)
        self.decoder = wire.FrameDecoder()
        self.pending: collections.deque[wire.Frame] = collections.deque()
        self.tag = 0

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def send(self, data: bytes | wire.Frame) -> int:
        raw = data if isinstance(data, bytes) else data.encode()
        view = memoryview(raw)
        deadline = time.monotonic() + WAIT
        while view:
            try:
                view = view[os.write(self.fd, view) :]
            except BlockingIOError:
                if time.monotonic() > deadline:
                    pytest.fail("the pty would not take the host's bytes")
                time.sleep(0.001)
        return len(raw)

    def poll(self, timeout: float = 0.0) -> list[wire.Frame]:
        """Frames readable within ``timeout`` s (all that are there at once); also queued."""
        out: list[wire.Frame] = []
        r, _, _ = select.select([self.fd], [], [], timeout)
        while r:
            try:
                chunk = os.read(self.fd, 65536)
            except BlockingIOError:
                break
            out += self.decoder.feed(chunk)
            r, _, _ = select.select([self.fd], [], [], 0)
        self.pending.extend(out)
        return out

    def drain(self) -> list[wire.Frame]:
        """Forget the queued frames (returned)."""
        self.poll()
        out = list(self.pending)
        self.pending.clear()
        return out

    def expect(self, cls: type[wire.Frame], timeout: float = WAIT) -> wire.Frame:
        """The next queued frame of type ``cls``, waiting for it (earlier frames are skipped)."""
        deadline = time.monotonic() + timeout
        seen: list[wire.Frame] = []
        while True:
            while self.pending:
                f = self.pending.popleft()
                if isinstance(f, cls):
                    return f
                seen.append(f)
            if time.monotonic() > deadline:
                pytest.fail(f"no {cls.__name__} within {timeout:g} s; got {seen[-5:]}")
            self.poll(min(0.05, max(deadline - time.monotonic(), 0.0)))

    def next_tag(self) -> int:
        self.tag += 1
        return self.tag


def tick_until(emu: Emulator, host: Host, cls: type[wire.Frame], ticks: int = 5) -> wire.Frame:
    """Tick the device, then wait for a ``cls`` frame (the device has sent it before returning)."""
    for _ in range(ticks):
        emu.tick()
    return host.expect(cls)


def request(emu: Emulator, host: Host, frame: wire.Frame, answer: type[wire.Frame]) -> wire.Frame:
    n = host.send(frame)
    assert emu.receive(n, WAIT) >= n
    emu.tick()
    return host.expect(answer)


def connect(emu: Emulator, host: Host, period: int = PERIOD, watchdog_us: int = 0) -> wire.Info:
    info = request(emu, host, wire.Hello(tag=host.next_tag()), wire.Info)
    assert isinstance(info, wire.Info)
    ack = request(
        emu, host, wire.Config(tag=host.next_tag(), period_ticks=period, watchdog_us=watchdog_us), wire.Ack
    )
    assert isinstance(ack, wire.Ack)
    assert ack.acked == wire.FrameType.CONFIG
    ack = request(emu, host, wire.Start(tag=host.next_tag()), wire.Ack)
    assert isinstance(ack, wire.Ack)
    assert ack.state == wire.RunState.STREAMING
    return info


def sample(emu: Emulator, host: Host) -> wire.Sample:
    """One device period, and the SAMPLE it sent."""
    emu.tick()
    s = host.expect(wire.Sample)
    assert isinstance(s, wire.Sample)
    return s


def answer(emu: Emulator, host: Host, s: wire.Sample, dac: int, enable: bool = True) -> None:
    n = host.send(wire.Command(seq=s.seq, dac=dac, flags=1 if enable else 0))
    assert emu.receive(n, WAIT) >= n


@pytest.fixture
def link(tmp_path: Path) -> Path:
    return tmp_path / "hbox-device"


@pytest.fixture
def rig(link: Path) -> Iterator[tuple[Emulator, Host]]:
    emu = Emulator(pset(), link, realtime=False)
    host = Host(link)
    try:
        yield emu, host
    finally:
        host.close()
        emu.close()


def test_info_reports_the_plants_figures(rig: tuple[Emulator, Host]) -> None:
    emu, host = rig
    model = PlantModel(emu.pset.sim)
    info = connect(emu, host)
    wire.check_info(info)
    assert info.counts_per_rev == pytest.approx(model.counts_per_rev, rel=1e-12)
    assert (info.counts_num, info.counts_den) == (128000, 9)
    assert info.timer_hz == 80_000_000 == model.timebase
    assert info.torque_per_volt == pytest.approx(model.torque_per_volt(), abs=1e-6)
    assert info.torque_per_volt is not None
    assert info.torque_per_volt < 0
    assert info.transducer_gain == pytest.approx(model.K_t)
    assert info.dac_bits == 16
    assert info.dac_full_scale_uv == 10_000_000
    assert (info.adc_bits, info.adc_min_uv, info.adc_max_uv) == (16, -10_000_000, 10_000_000)
    assert [e.kind for e in emu.events][:3] == ["hello", "config", "start"]
    assert "host connected" in emu.events[0].text


def test_samples_are_numbered_one_per_period_on_the_device_clock(rig: tuple[Emulator, Host]) -> None:
    emu, host = rig
    connect(emu, host)
    emu.tick()  # the first SAMPLE comes one period after START
    first = host.expect(wire.Sample)
    assert isinstance(first, wire.Sample)
    prev = first
    for _ in range(50):
        s = sample(emu, host)
        assert s.seq == prev.seq + 1
        assert (s.t - prev.t) & 0xFFFFFFFF == PERIOD
        assert s.status & wire.Status.STREAMING
        prev = s
    assert host.decoder.counters.dropped() == 0
    assert emu.truth().ticks == prev.t


def test_commands_move_the_plant_with_the_amplifiers_sign(rig: tuple[Emulator, Host]) -> None:
    emu, host = rig
    connect(emu, host)
    s = sample(emu, host)
    count0 = s.count
    for _ in range(200):
        answer(emu, host, s, dac=4000)  # +1.22 V → negative knob torque (K_av < 0)
        s = sample(emu, host)
    assert s.dac == 4000
    assert s.status & wire.Status.ENABLED
    assert s.cmd_seq == s.seq - 1
    assert s.count < count0 - 100, "a positive reference must turn the knob towards −θ"
    assert emu.truth().omega < 0
    c = emu.counters()
    assert c["cmd_on_time"] >= 199
    assert c["cmd_rejected"] == 0


def test_watchdog_trips_when_the_host_stops_and_stays_latched_until_arm(rig: tuple[Emulator, Host]) -> None:
    emu, host = rig
    connect(emu, host)
    s = sample(emu, host)
    for _ in range(20):
        answer(emu, host, s, dac=1000)
        s = sample(emu, host)
    for _ in range(10):  # the host goes silent
        emu.tick()
    wd = host.expect(wire.WatchdogEvent)
    assert isinstance(wd, wire.WatchdogEvent)
    assert wd.watchdog_ticks == 3 * PERIOD
    assert wd.watchdog_ticks <= wd.elapsed_ticks <= wd.watchdog_ticks + PERIOD
    ev = [e for e in emu.events if e.kind == "watchdog"]
    assert len(ev) == 1
    assert ev[0].raw is not None
    assert ev[0].raw.b == wd.elapsed_ticks
    assert "watchdog tripped" in ev[0].text
    assert f"elapsed {wd.elapsed_ticks} ticks" in ev[0].text
    assert ev[0].t == pytest.approx(wd.t_zero / 80e6)
    # latched: commands are rejected, outputs stay at zero
    host.drain()
    s = sample(emu, host)
    rejected = emu.counters()["cmd_rejected"]
    for _ in range(5):
        answer(emu, host, s, dac=2000)
        s = sample(emu, host)
        assert s.dac == 0
        assert s.status & wire.Status.WATCHDOG_LATCHED
    assert emu.counters()["cmd_rejected"] == rejected + 5
    ack = request(emu, host, wire.Arm(tag=host.next_tag()), wire.Ack)
    assert isinstance(ack, wire.Ack)
    assert not ack.status & wire.Status.WATCHDOG_LATCHED
    s = host.expect(wire.Sample)
    assert isinstance(s, wire.Sample)
    answer(emu, host, s, dac=2000)
    s = sample(emu, host)
    assert s.dac == 2000
    assert not s.status & wire.Status.WATCHDOG_LATCHED


def _bit_flipped_command(seq: int, dac: int) -> bytes:
    good = bytearray(wire.Command(seq=seq, dac=dac, flags=1).encode())
    good[6] ^= 0x04  # inside the encoded payload: the CRC fails
    return bytes(good)


def test_garbage_and_bit_flips_from_the_host_are_counted_and_never_applied(
    rig: tuple[Emulator, Host],
) -> None:
    emu, host = rig
    connect(emu, host)
    s = sample(emu, host)
    answer(emu, host, s, dac=500)
    s = sample(emu, host)
    assert s.dac == 500
    before = emu.counters()
    garbage = bytes([0x55, 0x13, 0x7F, 0x02, 0xFF, 0x00, 0x0A, 0x0D, 0x00]) + bytes(range(1, 255)) * 2 + b"\0"
    for _ in range(5):
        n = host.send(_bit_flipped_command(s.seq, -20000))
        n += host.send(garbage)
        n += host.send(wire.Command(seq=s.seq, dac=500, flags=1))  # keeps the watchdog fed
        assert emu.receive(n, WAIT) >= n
        s = sample(emu, host)
        assert s.dac == 500, "a corrupted command reached the DAC"
        assert s.status & wire.Status.RX_ERROR
    after = emu.counters()
    dropped = sum(after[k] - before[k] for k in ("rx_bad_cobs", "rx_bad_crc", "rx_truncated", "rx_oversize"))
    assert after["rx_bad_crc"] - before["rx_bad_crc"] >= 5
    assert dropped >= 10
    assert after["cmd_on_time"] == before["cmd_on_time"] + 5  # only the good ones
    assert any(e.kind == "drop" and "BAD_CRC" in e.text for e in emu.events)


def test_line_corruption_towards_the_host_is_dropped_by_the_host(rig: tuple[Emulator, Host]) -> None:
    emu, host = rig
    connect(emu, host)
    sample(emu, host)
    for mode in ("flip", "truncate", "garbage", "drop"):
        emu.corrupt(mode)
        emu.tick()
    for _ in range(3):
        sample(emu, host)
    c = host.decoder.counters
    assert c.bad_crc + c.bad_cobs + c.truncated + c.oversize >= 3
    assert emu.stats()["corrupted"] == 4
    with pytest.raises(DeviceError):
        emu.corrupt("melt")


def test_the_device_follows_the_hosts_period(rig: tuple[Emulator, Host]) -> None:
    emu, host = rig
    connect(emu, host, period=PERIOD // 4)  # 4 kHz
    a = sample(emu, host)
    b = sample(emu, host)
    assert (b.t - a.t) & 0xFFFFFFFF == PERIOD // 4
    assert emu.truth().state.t == pytest.approx(b.t / 80e6, abs=1e-9)
    assert "the plant follows it" in next(e for e in emu.events if e.kind == "config").text
    request(emu, host, wire.Stop(tag=host.next_tag()), wire.Ack)
    t0 = emu.truth().ticks
    emu.tick()
    assert emu.truth().ticks - t0 == PERIOD  # back to the emulator's own period


def test_faults_latch_and_arm_is_refused_while_the_line_is_up(rig: tuple[Emulator, Host]) -> None:
    emu, host = rig
    connect(emu, host)
    s = sample(emu, host)
    answer(emu, host, s, dac=1000)
    sample(emu, host)
    emu.inject("estop")
    err = tick_until(emu, host, wire.ErrorReport, ticks=1)
    assert isinstance(err, wire.ErrorReport)
    assert err.code == wire.ErrorCode.FAULT_LINE
    s = sample(emu, host)
    assert s.dac == 0
    assert s.status & wire.Status.FAULT_LATCHED
    assert s.status & wire.Status.ESTOP
    refused = request(emu, host, wire.Arm(tag=host.next_tag()), wire.ErrorReport)
    assert isinstance(refused, wire.ErrorReport)
    assert refused.code == wire.ErrorCode.LINES_ASSERTED
    emu.inject("estop", active=False)
    emu.tick()
    ack = request(emu, host, wire.Arm(tag=host.next_tag()), wire.Ack)
    assert isinstance(ack, wire.Ack)
    kinds = [e.kind for e in emu.events]
    assert "fault" in kinds
    assert "inject" in kinds
    with pytest.raises(DeviceError):
        emu.inject("meteor")


def test_the_host_may_close_and_reopen_the_port(rig: tuple[Emulator, Host], link: Path) -> None:
    emu, host = rig
    connect(emu, host)
    sample(emu, host)
    host.close()
    for _ in range(20):
        emu.tick()  # the device keeps streaming into the void; no EIO on the master
    again = Host(link)
    try:
        info = request(emu, again, wire.Hello(tag=7), wire.Info)
        assert isinstance(info, wire.Info)
        assert info.tag == 7
    finally:
        again.close()


def test_link_is_replaced_when_stale_refused_over_a_file_and_removed_on_close(tmp_path: Path) -> None:
    stale = tmp_path / "stale"
    stale.symlink_to(tmp_path / "nothing-there")
    emu = Emulator(pset(), stale, realtime=False)
    assert os.readlink(stale) == emu.port
    assert emu.port.startswith("/dev/pts/")
    emu.close()
    emu.close()  # idempotent
    assert not os.path.lexists(stale)
    plain = tmp_path / "plain"
    plain.write_text("keep me")
    with pytest.raises(DeviceError, match="not a symlink"):
        Emulator(pset(), plain, realtime=False)
    assert plain.read_text() == "keep me"


def test_a_plant_the_protocol_cannot_express_is_refused() -> None:
    with pytest.raises(ParameterError, match="gear_ratio"):
        Emulator(pset(sim__plant__gear_ratio=3.14159265358979), realtime=False)
    with pytest.raises(ParameterError, match="timebase"):
        Emulator(pset(sim__plant__timebase=80e6 + 0.5), realtime=False)


def test_truth_file_is_a_public_trace(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    with Emulator(pset(**{"sim.operator.script": "slow-sweep"}), truth_file=path, realtime=False) as emu:
        for _ in range(300):
            emu.tick()
        last = emu.truth()
    trace = tr.read(path)
    assert len(trace) == 300
    assert trace.counts_per_rev == pytest.approx(128000 / 9)
    assert trace.period == pytest.approx(1e-3)
    assert trace.t[-1] == pytest.approx(last.t)
    assert trace.theta_true is not None
    assert trace.theta_true[-1] == pytest.approx(last.theta)


def test_unplug_closes_the_port_under_the_host(link: Path) -> None:
    emu = Emulator(pset(), link, realtime=False)
    host = Host(link)
    try:
        connect(emu, host)
        emu.unplug()
        assert not os.path.lexists(link)
        deadline = time.monotonic() + WAIT
        while True:  # the host's port fails: EIO (or end of file) once the buffered bytes are read
            r, _, _ = select.select([host.fd], [], [], 1.0)
            try:
                if r and os.read(host.fd, 4096) == b"":
                    break
            except OSError:
                break
            assert time.monotonic() < deadline, "the host's port still works after unplug()"
        assert any(e.kind == "unplug" for e in emu.events)
    finally:
        host.close()
        emu.close()


def _wait_for(cond: Callable[[], bool], what: str, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"{what} did not happen within {timeout:g} s")
        time.sleep(0.01)


def test_realtime_device_thread_streams_and_trips_its_watchdog(link: Path) -> None:
    texts: list[str] = []
    with Emulator(pset(), link, on_event=texts.append) as emu:
        host = Host(link)
        try:
            emu.start()
            assert emu.running
            host.send(wire.Hello(tag=1))
            assert isinstance(host.expect(wire.Info), wire.Info)
            # an in-process host shares the GIL with the device thread (stalls up to the 5 ms
            # switch interval): a generous watchdog, so only the silence below trips it
            host.send(wire.Config(tag=2, period_ticks=PERIOD, watchdog_us=200_000))
            host.expect(wire.Ack)
            host.send(wire.Start(tag=3))
            host.expect(wire.Ack)
            samples: list[wire.Sample] = []
            deadline = time.monotonic() + WAIT
            while len(samples) < 300 and time.monotonic() < deadline:
                host.poll(0.05)
                for f in host.drain():
                    assert not isinstance(f, wire.WatchdogEvent), "the watchdog tripped while answered"
                    if isinstance(f, wire.Sample):
                        samples.append(f)
                        host.send(wire.Command(seq=f.seq, dac=2000, flags=1))
            assert len(samples) >= 300, f"only {len(samples)} samples in {WAIT:g} s"
            for a, b in itertools.pairwise(samples):
                assert b.seq == a.seq + 1
                assert (b.t - a.t) & 0xFFFFFFFF == PERIOD
            assert emu.counters()["cmd_on_time"] + emu.counters()["cmd_late"] >= 100
            assert any(s.dac == 2000 for s in samples)
            # silence: the device watchdog trips on the device clock
            wd = host.expect(wire.WatchdogEvent, timeout=30.0)
            assert isinstance(wd, wire.WatchdogEvent)
            assert wd.watchdog_ticks == 200_000 * 80
            assert wd.watchdog_ticks <= wd.elapsed_ticks <= wd.watchdog_ticks + PERIOD
            _wait_for(lambda: any("watchdog tripped" in t for t in texts), "the watchdog event's callback")
            assert any(t.startswith("t=") and "device thread:" in t for t in texts)
        finally:
            host.close()
    assert not emu.running
    assert not os.path.lexists(link)
    assert emu.error is None


def test_what_comes_through_the_firmware_is_the_simulators_encoder_bit_for_bit(link: Path) -> None:
    """The serial path loses nothing an estimator uses: over 3 s of the `regions` script (seed 0,
    friction on, outputs off), every SAMPLE's count, edge time stamp and edge count equal the
    direct simulator's reading of the same tick, so an estimator replayed on either path gives
    the same estimates (kf_ca and edge_fit, compared bit for bit)."""
    from hapticbox.target.device.base import DeviceReading
    from hapticbox.target.device.sim import SimDevice
    from hapticbox.target.estimation import registry
    from hapticbox.target.estimation.base import EncoderSpec

    p = ParameterSet.default().with_values({"sim.operator.script": "regions", "sim.seed": 0})
    emu = Emulator(p, link, realtime=False)
    host = Host(link)
    try:
        connect(emu, host)
        sim = SimDevice(p.sim, 1e-3)
        for _ in range(emu.truth().ticks // PERIOD):  # the ticks the handshake took
            sim.read()
        spec = EncoderSpec(counts_per_rev=sim.counts_per_rev, timebase_hz=sim.timebase_hz, period=1e-3)
        names = ("kf_ca", "edge_fit")
        via = {n: registry.make(n, spec) for n in names}
        direct = {n: registry.make(n, spec) for n in names}
        r = DeviceReading()
        moved = 0
        for _ in range(3000):
            s = sample(emu, host)
            d = sim.read()
            assert s.t == round(d.t * 80e6) % 2**32
            assert s.count == d.count
            assert bool(s.status & wire.Status.NO_EDGE) == (d.edge_ticks < 0)
            if d.edge_ticks >= 0:
                assert s.edge_t == d.edge_ticks % 2**32
                assert s.edge_count == d.edge_count
            r.t, r.count, r.edge_count = d.t, s.count, s.edge_count
            r.edge_ticks = -1 if s.status & wire.Status.NO_EDGE else s.edge_t
            for n in names:
                a, b = via[n].update(r), direct[n].update(d)
                assert (a.position, a.velocity) == (b.position, b.velocity) or (
                    a.velocity != a.velocity and b.velocity != b.velocity
                )
            moved = max(moved, abs(d.count))
        assert moved > 50  # the script moved the knob
    finally:
        host.close()
        emu.close()


def test_round_trips_are_stamped_when_asked_and_commands_still_apply(link: Path) -> None:
    with Emulator(pset(), link, measure_rtt=True) as emu:
        host = Host(link)
        try:
            emu.start()
            host.send(wire.Hello(tag=1))
            host.expect(wire.Info)
            host.send(wire.Config(tag=2, period_ticks=PERIOD, watchdog_us=200_000))
            host.expect(wire.Ack)
            host.send(wire.Start(tag=3))
            host.expect(wire.Ack)
            answered = 0
            deadline = time.monotonic() + WAIT
            while answered < 200 and time.monotonic() < deadline:
                host.poll(0.05)
                for f in host.drain():
                    if isinstance(f, wire.Sample):
                        host.send(wire.Command(seq=f.seq, dac=2000, flags=1))
                        answered += 1
            assert answered >= 200, f"only {answered} samples in {WAIT:g} s"
            _wait_for(lambda: len(emu.round_trips()[0]) >= 50, "50 stamped round trips")
            trips, _ = emu.round_trips()
            # positive; no upper bound asserted: this host shares the GIL with the device thread
            # (the bench runs the target in its own process)
            assert all(t > 0.0 for t in trips), min(trips)
            assert emu.counters()["cmd_on_time"] + emu.counters()["cmd_late"] >= 50  # still applied
            # a host that stops answering: periods without host bytes are counted, not stamped
            stamped, before = len(trips), emu.round_trips()[1]
            _wait_for(lambda: emu.round_trips()[1] >= before + 20, "20 periods without an answer")
            assert len(emu.round_trips()[0]) - stamped <= 2  # at most what was in flight
        finally:
            host.close()
    assert emu.error is None


def test_round_trips_are_not_stamped_by_default(rig: tuple[Emulator, Host]) -> None:
    emu, host = rig
    connect(emu, host)
    for _ in range(5):
        s = sample(emu, host)
        answer(emu, host, s, 100)
    assert emu.round_trips() == ([], 0)
