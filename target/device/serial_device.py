"""The ``serial`` backend: a microcontroller speaking the hapticbox device protocol (docs/device-protocol.md).

``hbox-target --device serial:PORT`` opens ``PORT`` with pyserial, connects
(HELLO → INFO, the protocol's major version checked) and configures the period
and the device watchdog (CONFIG → ACK); the loop's clock starts the stream
(START → ACK) just before its first tick.
From then on the **device paces the loop**: it sends one SAMPLE per period
from its own timer; the loop's clock (:class:`~hapticbox.target.loop.clock.PacedClock`)
wakes on each one, as xPC Target woke on its DAQ's interrupt, and the tick
ends with :meth:`SerialDevice.commit`, one COMMAND answering that sample
(DAC code and enable, from what the safety layer wrote or the safe outputs).
The COMMAND stream is what feeds the device's watchdog: a target that is
killed or stopped stops answering, and the device itself zeroes the DAC and
drops the enable within ``watchdog`` (3 periods by default), latched until
the target re-arms it.

What the device says at connect replaces the Haptic Box's constants: counts
per revolution, the timer (edge time stamps) frequency, the DAC range, torque
per volt and transducer gain (a board that does not know the last two takes
them from ``device.settings``).

Faults of the link are device faults (zero torque on that tick, latched until
``hbox reset``): no SAMPLE for ``stall_periods`` periods, a device watchdog
trip, a lost line (read error), a device that reports a latch at connect.
Clearing the fault re-arms the device (ARM). Corrupted, truncated and
out-of-order frames are counted (``counters``) and dropped.

The device-watchdog drill (``hbox check``; :meth:`SerialDevice.withhold_commands`, asked off
the tick) makes the tick send no COMMAND for the watchdog's periods plus
:data:`DRILL_SLACK` while the outputs are live: the device holds the last command and its own
watchdog must zero it (a WATCHDOG frame with the zeroing time on the device clock, then the
fault above); :func:`fault_reason` words a fault's cause from the event ring the same way
:meth:`SerialDevice.fault_detail` does, so the daemon need not ask the loop process.

What the device tells (connect, a device watchdog trip with its zeroing time on the device
clock, re-arm, device errors, the stream lost and back) goes into ``device_events``, a fixed
ring of codes and numbers (:mod:`~hapticbox.target.device.events`) that the tick writes
without building anything; the loop process shares it with the daemon, which reads and words
it off the tick. :meth:`SerialDevice.fault_detail` words the fault with the device's own
figures (e.g. the watchdog's zeroing time), off the tick.

Hardware honesty: this backend has run only against the firmware core in
software-in-the-loop (``hbox emulate``) behind a real pseudo-terminal; it has
not met a real board.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import math
import os
import select
import time
from typing import Any

from hapticbox.common.errors import DeviceError, DeviceProtocolError, DeviceStateError, ParameterError
from hapticbox.common.settings import Setting
from hapticbox.target.device import events as ev
from hapticbox.target.device import wire
from hapticbox.target.device.base import Device, DeviceInfo, DeviceReading, Lifecycle
from hapticbox.target.device.registry import Backend, DeviceConfig, register_builtin

SETTINGS = (
    Setting(
        "baud",
        "int",
        2_000_000,
        "baud",
        "line rate (a USB-CDC port ignores it)",
        minimum=9600,
        maximum=20_000_000,
    ),
    Setting(
        "watchdog_ms",
        "float",
        0.0,
        "ms",
        "device watchdog: no valid command for this long zeroes the outputs in the device (0: 3 periods)",
        minimum=0.0,
        maximum=1000.0,
    ),
    Setting(
        "stall_periods",
        "int",
        3,
        "periods",
        "no SAMPLE for this many periods is a fault (zero torque)",
        minimum=2,
        maximum=1000,
    ),
    Setting(
        "timeout", "float", 1.0, "s", "answer timeout of each connect request", minimum=0.01, maximum=30.0
    ),
    Setting(
        "torque_per_volt",
        "float",
        0.0,
        "N·m/V",
        "knob torque per reference volt when the board does not say (0: the board's figure)",
        minimum=-1000.0,
        maximum=1000.0,
    ),
    Setting(
        "transducer_gain",
        "float",
        0.0,
        "N·m/V",
        "transducer gain when the board does not say (0: the board's figure)",
        minimum=0.0,
        maximum=1000.0,
    ),
    Setting(
        "counts_per_rev",
        "float",
        0.0,
        "counts",
        "encoder counts per knob revolution when the board does not say (0: the board's figure)",
        minimum=0.0,
        maximum=1e9,
    ),
    Setting("drop_late", "bool", False, "", "the device drops commands that answer an older sample"),
)


WATCHDOG_TEXT = "the device watchdog tripped (no valid command in time): outputs zeroed in the device"
LATCH_TEXT = "a fault or e-stop line latched the device: outputs zeroed in the device"
ARM_TIMEOUT_TEXT = "re-arm not acknowledged: the device is still latched"
# the status bits as plain ints (an IntFlag operation costs about 1.4 µs on the tick)
_ESTOP = int(wire.Status.ESTOP)
_AMP_FAULT = int(wire.Status.AMP_FAULT)
_WD_LATCHED = int(wire.Status.WATCHDOG_LATCHED)
_FAULT_LATCHED = int(wire.Status.FAULT_LATCHED)
_NO_EDGE = int(wire.Status.NO_EDGE)
_EDGE_STALE = int(wire.Status.EDGE_STALE)
_ARM_PERIODS = 50  # an ARM not acknowledged within this many samples is a fault
#: the watchdog drill withholds commands for the device watchdog's periods plus this many
DRILL_SLACK = 5


def watchdog_reason(zeroed_ms: float, watchdog_ms: float, seq: int) -> str:
    """A device watchdog trip's fault reason with the device's figures: the zeroing time
    t_zero − t_last_cmd on the device clock (ms), the watchdog configured (ms), the sample."""
    return (
        f"{WATCHDOG_TEXT} {zeroed_ms:.3f} ms after the last valid command (device clock; "
        f"watchdog {watchdog_ms:g} ms), at sample {seq}"
    )


def fault_reason(event: ev.DeviceEvent) -> str:
    """The fault reason a device event in the ring stands for, in the words the backend's
    fault gives (:meth:`SerialDevice.fault_detail`), "" when the event is not a fault's cause.
    Lets the daemon word a device fault from the shared ring at once, without asking the loop
    process (whose pipe a deploy may hold). Off the tick."""
    code = event.code
    if code == ev.WATCHDOG:
        return watchdog_reason(event.a, event.c, int(event.b))
    if code == ev.LINK_LOST:
        if event.a == ev.LOST_STALL:
            return f"the device stopped streaming: no sample for {int(event.b)} periods"
        return f"the line was lost ({'read' if event.a == ev.LOST_READ else 'write'} failed)"
    if code == ev.ARM_TIMEOUT:
        return ARM_TIMEOUT_TEXT
    if code == ev.DEVICE_ERROR and int(event.a) == wire.ErrorCode.FAULT_LINE:
        return LATCH_TEXT
    return ""


class SerialDevice(Device):
    """A device on a serial line, speaking the hapticbox device protocol (device-paced)."""

    backend = "serial"
    paced = True

    def __init__(self, port: str, period: float, settings: dict[str, Any] | None = None) -> None:
        super().__init__()
        s = {x.name: x.default for x in SETTINGS}
        s.update(settings or {})
        self.port = port
        self.period = period
        self.settings = s
        self.info_frame: wire.Info | None = None
        # until the device has described itself: neutral figures (open() replaces them)
        self.counts_per_rev = float(s["counts_per_rev"]) or 1.0
        self.timebase_hz = 1.0
        self.torque_per_volt = float(s["torque_per_volt"]) or 1.0
        self.transducer_gain = float(s["transducer_gain"]) or 1.0
        self.reference_limit = 10.0
        self._ser: Any = None
        self._fd = -1
        self._poll: select.poll | None = None
        #: samples skipped because newer ones were already in (the loop served the newest)
        self.skipped = 0
        # a Sample object per frame (not one shared): the line bits of every sample are read
        self._dec = wire.FrameDecoder(track_sequence=True)
        self._frames: collections.deque[wire.Frame] = collections.deque()
        self._reading = DeviceReading()
        self._sample_seq = -1  # the SAMPLE the next COMMAND answers
        self._cmd = bytearray(wire.COMMAND_WIRE_SIZE)  # a COMMAND is always this long on the wire
        self._t = wire.Unwrapper(32)
        self._count = wire.Unwrapper(32, signed=True)
        self._mask = 0xFFFFFFFF
        self._dac_volts_per_code = 10.0 / (1 << 15)  # until the device says (open())
        self._dac_lo, self._dac_hi = -(1 << 15), (1 << 15) - 1
        self._arm_left = 0  # samples left for the ARM's acknowledgement
        self._tag = 0
        self._queued = 0  # SAMPLEs in _frames
        self._streaming = False
        self._arming = 0  # the tag of an ARM not yet acknowledged
        #: why the link is down ("" while samples arrive)
        self.link_down = ""
        self.lateness = 0.0  # s: samples already queued behind the one being served × period
        self.counters: dict[str, int] = {
            "samples": 0,
            "stalls": 0,
            "watchdog_trips": 0,
            "commands": 0,
            "commands_withheld": 0,
        }
        self.last_watchdog: wire.WatchdogEvent | None = None
        #: what the device told, as numbers (written on the tick, worded off it)
        self.device_events = ev.DeviceEvents()
        self._lost_code = 0  # why the link went down (events.LOST_*), for its event
        #: commands still to withhold (the watchdog drill: set off the tick, counted down by it)
        self._withhold = 0

    # --- connect ------------------------------------------------------------------
    def open(self) -> None:
        """Connect, describe, configure. DeviceError naming the port on any failure."""
        import serial

        try:
            self._ser = serial.Serial(
                self.port, baudrate=int(self.settings["baud"]), timeout=0, write_timeout=1.0
            )
            self._fd = self._ser.fileno()  # POSIX: the tick polls the descriptor itself
        except (serial.SerialException, OSError, ValueError) as e:
            raise ParameterError([("device.arg", f"cannot open serial port {self.port!r}: {e}")]) from None
        self._poll = select.poll()
        self._poll.register(self._fd, select.POLLIN)
        try:
            self._connect()
        except BaseException:
            self._close_port()
            raise

    def _connect(self) -> None:
        self._ser.reset_input_buffer()
        self._write(wire.Stop(self._next_tag()).encode())  # a device left streaming by a dead target
        self._request(wire.Stop, wire.Ack, self._tag)
        tag = self._next_tag()
        self._write(wire.Hello(tag, wire.PROTOCOL_MAJOR, wire.PROTOCOL_MINOR).encode())
        info = self._request(wire.Hello, wire.Info, tag)
        try:
            wire.check_info(info)
        except DeviceError as e:
            raise DeviceProtocolError(f"{self.port}: {e}") from None
        self._describe(info)
        period_ticks = round(self.period * info.timer_hz)
        if period_ticks < 1 or abs(period_ticks / info.timer_hz - self.period) > 1e-6 * self.period:
            raise DeviceError(
                f"{self.port}: the period {self.period:g} s is not a whole number of timer ticks"
            )
        if info.min_period_ticks and period_ticks < info.min_period_ticks:
            raise ParameterError(
                [
                    (
                        "loop.rate",
                        f"{1 / self.period:g} Hz is above the device's {info.max_rate_hz:g} Hz maximum",
                    )
                ]
            )
        flags = wire.ConfigFlags.DROP_LATE if self.settings["drop_late"] else 0
        wd_us = round(float(self.settings["watchdog_ms"]) * 1000.0)
        tag = self._next_tag()
        self._write(wire.Config(tag, period_ticks, wd_us, int(flags)).encode())
        self._request(wire.Config, wire.Ack, tag)
        self.device_events.push(
            ev.CONNECTED, 1.0 / self.period, self.watchdog_ms, float(self.settings["stall_periods"])
        )

    @property
    def watchdog_ms(self) -> float:
        """The device watchdog configured, ms (``watchdog_ms``, or 3 periods when it is 0)."""
        return float(self.settings["watchdog_ms"]) or 3e3 * self.period

    @property
    def events(self) -> list[str]:
        """The device's events still in the ring, worded (off the tick)."""
        return [e.text for e in self.device_events.since(0)[0]]

    def fault_detail(self) -> str:
        """Why the device is in fault, with the device's own figures where it gave them (a
        watchdog trip: the zeroing time on the device clock); "" when it is not (off the tick)."""
        reason = self.fault_reason
        wd = self.last_watchdog
        if reason == WATCHDOG_TEXT and wd is not None and self.info_frame is not None:
            ms = 1e3 / self.info_frame.timer_hz  # per timer tick, as the event ring has it
            return watchdog_reason(wd.elapsed_ticks * ms, wd.watchdog_ticks * ms, wd.seq)
        return reason

    def withhold_commands(self) -> int:
        """The device-watchdog drill (off the tick): the next n = ⌈t_wd/T⌉ + :data:`DRILL_SLACK`
        ticks send no COMMAND (t_wd the device watchdog, T the period), so the device, which
        holds the last command meanwhile, must zero its outputs by itself within t_wd + T
        (docs/device-protocol.md §3.4). The tick goes on reading samples, and sends again
        once the n ticks are over or the device left ACTIVE (the trip's fault, an e-stop, the
        end of a stop: their zero goes out on that tick, and a re-arm is not tripped again).
        One int store, read by :meth:`commit`. Returns n; DeviceStateError
        when the device is not streaming and active, or a drill is under way."""
        if self._ser is None or not self._streaming or self.link_down:
            raise DeviceStateError(f"drill refused: the device on {self.port} is not streaming")
        if self.lifecycle is not Lifecycle.ACTIVE:
            raise DeviceStateError(f"drill refused: the device is {self.lifecycle.value}, not active")
        if self._withhold:
            raise DeviceStateError(
                f"drill refused: a drill is under way ({self._withhold} commands still withheld)"
            )
        n = math.ceil(self.watchdog_ms / (1e3 * self.period) - 1e-9) + DRILL_SLACK
        self._withhold = n
        return n

    @property
    def streaming(self) -> bool:
        """START has been acknowledged (the device streams samples)."""
        return self._streaming

    def start_stream(self) -> None:
        """START: the device streams from now on, and its watchdog runs (the loop's clock calls
        this just before the first tick, so that nothing slow comes between)."""
        if self._ser is None:
            raise DeviceError(f"{self.port}: not open")
        tag = self._next_tag()
        self._write(wire.Start(tag).encode())
        ack = self._request(wire.Start, wire.Ack, tag)
        self._streaming = True
        self._dec.reset()
        self._frames.clear()
        self._queued = 0
        status = wire.Status(ack.status)
        if status & (wire.Status.WATCHDOG_LATCHED | wire.Status.FAULT_LATCHED):
            why = "watchdog" if status & wire.Status.WATCHDOG_LATCHED else "fault line"
            # the device stays safe until someone re-arms it on purpose (hbox reset)
            self.fault(f"the device is latched ({why}) from before: hbox reset re-arms it")

    def _describe(self, info: wire.Info) -> None:
        s = self.settings
        cpr = info.counts_per_rev or float(s["counts_per_rev"])
        tpv = info.torque_per_volt or float(s["torque_per_volt"])
        kt = info.transducer_gain or float(s["transducer_gain"])
        missing = [
            (f"device.settings.{name}", f"the board {info.board_name!r} does not know it: set it")
            for name, v in (("counts_per_rev", cpr), ("torque_per_volt", tpv), ("transducer_gain", kt))
            if not v
        ]
        if missing:
            raise ParameterError(missing)
        self.info_frame = info
        self.counts_per_rev = float(cpr)
        self.timebase_hz = float(info.timer_hz)
        self.torque_per_volt = float(tpv)
        self.transducer_gain = float(kt)
        self.reference_limit = info.dac_full_scale_uv * 1e-6
        # the DAC's scale and codes, once (commit() converts every tick: wire.Info.dac_code's
        # properties would recompute the scale and build the range's tuple each time)
        self._dac_volts_per_code = info.dac_volts_per_code
        self._dac_lo, self._dac_hi = info.dac_code_range
        self._t = wire.Unwrapper(info.timer_bits)
        self._count = wire.Unwrapper(32, signed=True)
        self._mask = (1 << info.timer_bits) - 1

    def _next_tag(self) -> int:
        self._tag = (self._tag % 0xFFFF) + 1
        return self._tag

    def _write(self, data: bytes | bytearray | memoryview) -> None:
        import serial

        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as e:
            raise DeviceError(f"{self.port}: write failed: {e}") from None

    def _request(self, req: type, answer: type[Any], tag: int) -> Any:
        """Wait for the answer (or ERROR) with ``tag``; SAMPLEs and other frames met meanwhile are dropped."""
        deadline = time.monotonic() + float(self.settings["timeout"])
        while True:
            for f in self._feed(min(0.01, max(0.0, deadline - time.monotonic()))):
                if isinstance(f, wire.ErrorReport) and f.tag == tag:
                    text = f"{self.port}: {req.__name__.upper()} refused: {f.describe()}"
                    if f.code == wire.ErrorCode.BAD_CONFIG:  # name the field the device refused
                        field = {1: "loop.rate", 2: "device.settings.watchdog_ms"}.get(f.detail, "device")
                        raise ParameterError([(field, text)])
                    raise DeviceProtocolError(text)
                if isinstance(f, answer) and getattr(f, "tag", None) == tag:
                    return f
            if time.monotonic() > deadline:
                raise DeviceError(
                    f"{self.port}: no answer to {req.__name__.upper()} within {self.settings['timeout']:g} s "
                    "(is a device speaking the hapticbox protocol on this port?)"
                )

    def _feed(self, timeout: float) -> list[wire.Frame]:
        """Wait up to ``timeout`` s for bytes (poll on the port's descriptor), read what is there."""
        if self._poll is None:
            raise DeviceError(f"{self.port}: the port is not open")
        try:
            if not self._poll.poll(timeout * 1000.0):
                return []
            data = os.read(self._fd, 65536)
        except OSError as e:
            raise DeviceError(f"{self.port}: the line was lost: {e}") from None
        if not data:
            raise DeviceError(f"{self.port}: the line was lost (end of file)")
        return self._dec.feed(data)

    # --- the tick -------------------------------------------------------------------
    def _pull(self, timeout: float) -> None:
        """Receive for up to ``timeout`` s (returns at the first bytes); queue the frames."""
        for f in self._feed(timeout):
            self._frames.append(f)
            if type(f) is wire.Sample:
                self._queued += 1

    def wait_sample(self) -> float:
        """Block until the next SAMPLE is here (the loop's clock calls this); its lateness, s.

        Lateness is measured on the device's clock: the samples already queued behind this
        one, times the period (0 when the target keeps up). No sample within
        ``stall_periods`` periods is a fault (zero torque); with the link down the tick runs
        on after one period, on the host's clock."""
        if self._ser is None:
            return 0.0
        periods = int(self.settings["stall_periods"]) if not self.link_down else 1
        deadline = time.monotonic() + periods * self.period
        while self._queued == 0:
            left = deadline - time.monotonic()
            if left <= 0.0:
                if not self.link_down:
                    self.counters["stalls"] += 1
                    self._lost_code = ev.LOST_STALL
                    self._lose_link(f"the device stopped streaming: no sample for {periods} periods")
                return 0.0
            try:
                self._pull(left)
            except DeviceError as e:
                self._lost_code = ev.LOST_READ
                self._lose_link(str(e))
                time.sleep(max(0.0, deadline - time.monotonic()))  # a dead line: keep the pace, no spin
                return 0.0
        queued = self._queued - 1
        self.lateness = queued * self.period
        return self.lateness

    def _lose_link(self, why: str) -> None:
        if not self.link_down:
            self.link_down = why
            self.device_events.push(ev.LINK_LOST, self._lost_code, float(self.settings["stall_periods"]))
        self.fault(why)

    def _read(self) -> DeviceReading:
        """The newest sample in (waiting for one if none is: :meth:`wait_sample`). A target that
        fell behind serves the newest and skips the older ones (counted in ``skipped``; the
        loop sees the lateness): answering stale samples would only add delay."""
        r = self._reading
        if not self._streaming and self._ser is not None:
            self.start_stream()  # used without the loop's clock: the first read starts the stream
        if self._ser is not None and not self.link_down:
            try:
                self._pull(0.0)  # everything already received
            except DeviceError as e:
                self._lost_code = ev.LOST_READ
                self._lose_link(str(e))
            if self._queued == 0 and not self.link_down:
                self.wait_sample()
        frames = self._frames
        newest: wire.Sample | None = None
        n = 0
        arming = self._arming  # as it was before this drain (an ACK in it is for older samples)
        while frames:
            f = frames.popleft()
            if type(f) is wire.Sample:
                newest = f
                n += 1
            else:
                self._other(f)
        self._queued = 0
        if newest is None:
            r.t += self.period  # no sample (the link is down): time runs on, the outputs are safe
            self._sample_seq = -1
            return r
        self.skipped += n - 1
        self._fill(r, newest, arming)
        return r

    def _fill(self, r: DeviceReading, f: wire.Sample, arming: int) -> None:
        info = self.info_frame
        if info is None:
            return
        self._sample_seq = f.seq
        self.counters["samples"] += 1
        if self.link_down:  # samples again: the link is back (the fault stays until hbox reset)
            self.device_events.push(ev.LINK_BACK)
            self.link_down = ""
        st = f.status
        mask = self._mask
        tt = self._t.update(f.t)
        r.t = tt / info.timer_hz
        count = self._count.update(f.count)
        r.count = count
        if st & _NO_EDGE:
            r.edge_ticks = -1
            r.edge_count = count
        elif not st & _EDGE_STALE:
            # the edge's age on the sample's own clock: one unwrapped time for both stamps
            r.edge_ticks = tt - ((f.t - f.edge_t) & mask)
            d = (f.count - f.edge_count) & 0xFFFFFFFF
            r.edge_count = count - (d - (1 << 32) if d >= 1 << 31 else d)
        # EDGE_STALE: the edge is older than half the timer's range; the last stamp stands
        r.transducer_v = info.adc_volts(f.adc)
        # the lines now; a pulse the loop did not see (in a skipped sample, or between samples)
        # has latched the device, and FAULT_LATCHED stays in every sample until ARM
        r.estop = bool(st & _ESTOP)
        r.amp_fault = bool(st & _AMP_FAULT)
        if arming:
            if not st & (_WD_LATCHED | _FAULT_LATCHED):
                self._arming = 0  # re-armed (its ACK may have been lost on the line)
            else:
                self._arm_left -= 1
                if self._arm_left <= 0:
                    self._arming = 0
                    self.device_events.push(ev.ARM_TIMEOUT, _ARM_PERIODS)
                    self.fault(ARM_TIMEOUT_TEXT)
        elif st & _WD_LATCHED:
            self.fault(WATCHDOG_TEXT)
        elif st & _FAULT_LATCHED:
            self.fault(LATCH_TEXT)

    def _other(self, f: wire.Frame) -> None:
        if isinstance(f, wire.WatchdogEvent):
            self.last_watchdog = f
            self.counters["watchdog_trips"] += 1
            ms = 1e3 / self.info_frame.timer_hz if self.info_frame else 0.0  # per timer tick
            self.device_events.push(ev.WATCHDOG, f.elapsed_ticks * ms, f.seq, f.watchdog_ticks * ms)
            if not self._arming:
                self.fault(WATCHDOG_TEXT)
        elif isinstance(f, wire.Ack) and f.tag == self._arming:
            self._arming = 0
            self.device_events.push(ev.REARMED)
        elif isinstance(f, wire.ErrorReport):
            if f.code == wire.ErrorCode.FAULT_LINE and not self._arming:
                self.fault(LATCH_TEXT)
            if f.tag and f.tag == self._arming:
                self._arming = 0
                self.device_events.push(ev.ARM_REFUSED, f.code, f.detail)
                self.fault(f"re-arm refused by the device: {f.describe()}")
            else:
                self.device_events.push(ev.DEVICE_ERROR, f.code, f.detail, f.tag)

    def commit(self) -> None:
        """Answer the sample just read: one COMMAND (DAC code of the reference written, enable)."""
        if self._sample_seq < 0 or self._ser is None or self.info_frame is None:
            return
        w = self._withhold
        if w:  # the watchdog drill: no COMMAND this tick while the outputs are live; a fault (the
            # trip, an e-stop) or a stop ends it, so their zero reaches the device on this tick
            if self._lifecycle is not Lifecycle.ACTIVE:
                self._withhold = 0
            else:
                self._withhold = w - 1
                self.counters["commands_withheld"] += 1
                return
        wire.encode_command_into(
            self._cmd, self._sample_seq, self._dac_code(self.output_reference), self.output_enable
        )
        try:
            sent = os.write(self._fd, self._cmd)
            if sent != wire.COMMAND_WIRE_SIZE:
                self._finish(sent)
            self.counters["commands"] += 1
        except BlockingIOError:  # the transmit buffer is full this instant: this COMMAND is lost
            self.counters["commands_unsent"] = self.counters.get("commands_unsent", 0) + 1
        except Exception as e:  # a lost line: the device's watchdog zeroes it; here, a fault
            self._lost_code = ev.LOST_WRITE
            self._lose_link(f"{self.port}: write failed: {e}")

    def _dac_code(self, volts: float) -> int:
        """The DAC code nearest ``volts`` (V), clamped to the valid codes: wire.Info.dac_code
        bit for bit, from the figures kept at connect (the safety layer never writes NaN)."""
        code = round(volts / self._dac_volts_per_code)
        lo = self._dac_lo
        hi = self._dac_hi
        return lo if code < lo else hi if code > hi else code

    def _finish(self, sent: int) -> None:
        """A full output buffer took part of a COMMAND: send the rest (rare), never blocking:
        what does not fit is lost (the device drops the spoilt frame)."""
        with contextlib.suppress(BlockingIOError):
            os.write(self._fd, memoryview(self._cmd)[sent:])

    def _write_reference(self, volts: float) -> None:
        pass  # sent with the enable in one COMMAND at commit()

    def _write_enable(self, enabled: bool) -> None:
        pass

    def _fault_lines_asserted(self) -> bool:
        return self._reading.estop or self._reading.amp_fault

    def clear_fault(self) -> None:
        """Clear the fault (refused while a line is asserted or the link is down) and re-arm the
        device: ARM is sent now and acknowledged within a period or two (never waited for on
        the tick); until then the device's latch bits are expected and ignored."""
        if self.link_down:
            raise DeviceStateError(f"cannot clear fault: {self.link_down}")
        super().clear_fault()
        if self._ser is not None and self.info_frame is not None:
            tag = self._next_tag()
            try:
                self._write(wire.Arm(tag).encode())
                self._arming = tag
                self._arm_left = _ARM_PERIODS
            except DeviceError as e:
                self._lost_code = ev.LOST_WRITE
                self._lose_link(str(e))

    # --- the rest --------------------------------------------------------------------
    def info(self) -> DeviceInfo:
        base = super().info()
        i = self.info_frame
        extra: tuple[tuple[str, str], ...] = (("port", self.port), ("watchdog_ms", f"{self.watchdog_ms:g}"))
        if i is not None:
            extra += (
                ("board", i.board_name),
                ("firmware", f"{i.fw_major}.{i.fw_minor}.{i.fw_patch}"),
                ("protocol", f"{i.proto_major}.{i.proto_minor}"),
                ("max_rate_hz", f"{i.max_rate_hz:g}"),
            )
        return dataclasses.replace(base, extra=extra)

    def _close_port(self) -> None:
        ser, self._ser = self._ser, None
        self._poll = None
        self._streaming = False
        if ser is not None:
            with contextlib.suppress(Exception):
                ser.write(wire.Stop(self._next_tag()).encode())  # disarm: the device zeroes and stops
                ser.flush()
            with contextlib.suppress(Exception):
                ser.close()

    def close(self) -> None:
        """Safe outputs (the last COMMAND says so), STOP, close the port."""
        super().close()
        with contextlib.suppress(Exception):
            self.commit()
        self._close_port()


def _make(config: DeviceConfig) -> Device:
    return SerialDevice(config.arg, config.period, dict(config.settings))


register_builtin(
    Backend(
        "serial",
        "a board speaking the hapticbox device protocol on a serial line (docs/device-protocol.md); "
        "device-paced",
        _make,
        arg="PORT: the serial device, e.g. /dev/ttyACM0 or the link hbox emulate made",
        arg_required=True,
        settings=SETTINGS,
    )
)
