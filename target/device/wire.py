"""The hapticbox device protocol, version 1.0: framing and frame codec (see docs/device-protocol.md).

API summary (stable: the serial backend and ``hbox emulate`` are built on it):

- constants: ``PROTOCOL_MAJOR``, ``PROTOCOL_MINOR``, ``MAX_PAYLOAD`` (252 B),
  ``MAX_ENCODED`` (255 B, without the 0x00 delimiter), ``COMMAND_WIRE_SIZE``,
  ``SAMPLE_WIRE_SIZE``, ``NO_COMMAND`` (0xFFFFFFFF);
- enums: :class:`FrameType`, :class:`Status` (SAMPLE/ACK/STATS status bits),
  :class:`ErrorCode`, :class:`RunState`, :class:`ConfigFlags`, :class:`Capability`;
- framing: :func:`crc16` (CRC-16/CCITT-FALSE), :func:`cobs_encode`, :func:`cobs_decode`;
- frames (``@dataclass(slots=True)``; ``encode() -> bytes`` gives the whole wire
  frame with delimiter, ``payload() -> bytes`` the bytes before the CRC,
  ``Cls.from_payload(payload)`` decodes): host → device :class:`Hello`,
  :class:`Config`, :class:`Start`, :class:`Stop`, :class:`Arm`, :class:`Command`,
  :class:`StatsRequest`; device → host :class:`Info`, :class:`Ack`,
  :class:`Sample`, :class:`WatchdogEvent`, :class:`Stats`, :class:`ErrorReport`;
  ``Frame`` is their union;
- one frame at a time: :func:`encode_frame`, :func:`decode_frame` (wire bytes
  without the delimiter) and :func:`decode_payload` raise
  :class:`~hapticbox.common.errors.DeviceError` on anything malformed;
- per-tick path, no allocation beyond what ``struct`` needs:
  :func:`encode_command_into` writes a COMMAND wire frame into a preallocated
  ``bytearray``; :func:`decode_sample_into` fills a preallocated :class:`Sample`;
- :class:`FrameDecoder`: ``feed(chunk) -> list[Frame]`` for arbitrary chunks,
  never raises on bad input, counts every dropped frame in
  :class:`DecoderCounters` (bad COBS, bad CRC, truncated, oversize, unknown
  type, out-of-order and lost samples);
- :func:`check_info` refuses a device whose protocol major version differs;
  :class:`Unwrapper` extends the device's wrapping counters (time, count, seq).

Every multi-byte field is little-endian; times are device timer ticks
(``Info.timer_hz``), DAC and ADC values raw codes with the volt mapping in
:class:`Info`.
"""

from __future__ import annotations

import binascii
import enum
import struct
from dataclasses import dataclass, field, fields
from typing import ClassVar, Self

from hapticbox.common.errors import DeviceProtocolError

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 0

#: the largest payload (type byte .. last field, without the CRC), bytes
MAX_PAYLOAD = 252
#: the largest COBS-encoded frame, bytes, without the 0x00 delimiter (payload + CRC + 1)
MAX_ENCODED = MAX_PAYLOAD + 2 + 1
#: ``Sample.cmd_seq`` / ``WatchdogEvent.cmd_seq`` when no command has been applied
NO_COMMAND = 0xFFFFFFFF

_CRC_INIT = 0xFFFF
_U32 = 0xFFFFFFFF


class FrameType(enum.IntEnum):
    """The first payload byte. Host → device below 0x80, device → host from 0x80."""

    HELLO = 0x01
    CONFIG = 0x02
    START = 0x03
    STOP = 0x04
    ARM = 0x05
    COMMAND = 0x06
    STATS_REQUEST = 0x07
    INFO = 0x81
    ACK = 0x82
    SAMPLE = 0x83
    WATCHDOG = 0x84
    STATS = 0x85
    ERROR = 0x86


class Status(enum.IntFlag):
    """Status bits (u16) of SAMPLE, ACK and STATS."""

    ESTOP = 1 << 0  #: the e-stop line is asserted now
    AMP_FAULT = 1 << 1  #: the amplifier fault line is asserted now
    ENABLED = 1 << 2  #: the enable output is on
    WATCHDOG_LATCHED = 1 << 3  #: the device watchdog tripped; outputs safe until ARM
    FAULT_LATCHED = 1 << 4  #: a fault or e-stop line latched; outputs safe until ARM
    STREAMING = 1 << 5  #: the device is streaming samples
    NO_EDGE = 1 << 6  #: no encoder edge since power-up: edge_t/edge_count mean nothing
    EDGE_STALE = 1 << 7  #: the latest edge is older than half the timer range: edge_t is ambiguous
    CMD_NEW = 1 << 8  #: a new valid command was applied at this tick
    CMD_MISSING = 1 << 9  #: no new valid command arrived for this tick (counted)
    CMD_LATE = 1 << 10  #: the command applied at this tick answered an older sample than the newest
    TX_DROPPED = 1 << 11  #: frames were dropped since the previous SAMPLE (device tx buffer full)
    RX_ERROR = 1 << 12  #: bad frames were received since the previous SAMPLE
    CONNECTED = 1 << 13  #: a HELLO with a matching major version was received


class ErrorCode(enum.IntEnum):
    """ERROR frame codes."""

    VERSION_MISMATCH = 1  #: HELLO's major version differs; detail = device major << 8 | minor
    NOT_CONNECTED = 2  #: a request before a successful HELLO
    BAD_STATE = 3  #: not allowed in this state; detail = RunState
    BAD_CONFIG = 4  #: detail = 1 period, 2 watchdog, 3 flags
    LINES_ASSERTED = 5  #: ARM refused: a fault or e-stop line is still asserted; detail = status
    UNKNOWN_TYPE = 6  #: a frame with a good CRC and an unknown type; about = that type
    BAD_LENGTH = 7  #: a request with a good CRC and the wrong length; detail = its length
    FAULT_LINE = 8  #: sent unasked (tag 0) when a fault or e-stop line latches; detail = status


class RunState(enum.IntEnum):
    """The device's run state (latches are separate status bits)."""

    IDLE = 0  #: not configured
    CONFIGURED = 1  #: configured, not streaming
    STREAMING = 2  #: one SAMPLE per period


class ConfigFlags(enum.IntFlag):
    """CONFIG ``flags``."""

    DROP_LATE = 1 << 0  #: late commands are counted and dropped (default: counted and applied)


class Capability(enum.IntFlag):
    """INFO ``capabilities``: what the board has."""

    EDGE_CAPTURE = 1 << 0  #: hardware time stamps of encoder edges
    ADC = 1 << 1  #: a transducer ADC
    ENABLE = 1 << 2  #: an amplifier enable output
    ESTOP = 1 << 3  #: an e-stop input
    AMP_FAULT = 1 << 4  #: an amplifier fault input


class ConfigField(enum.IntEnum):
    """``ErrorReport.detail`` of a BAD_CONFIG error."""

    PERIOD = 1
    WATCHDOG = 2
    FLAGS = 3


# --- framing ------------------------------------------------------------------


def crc16(data: bytes | bytearray | memoryview, crc: int = _CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.

    ``crc16(b"123456789") == 0x29B1``. Pass a previous result as ``crc`` to continue.
    """
    return binascii.crc_hqx(data, crc)


def _cobs_encode_into(src: bytes | bytearray | memoryview, n: int, out: bytearray, pos: int) -> int:
    """COBS-encode ``src[:n]`` into ``out`` at ``pos``; returns the position after it."""
    code_pos = pos
    pos += 1
    code = 1
    last = n - 1
    for i in range(n):
        b = src[i]
        if b == 0:
            out[code_pos] = code
            code_pos = pos
            pos += 1
            code = 1
        else:
            out[pos] = b
            pos += 1
            code += 1
            if code == 0xFF and i != last:
                out[code_pos] = code
                code_pos = pos
                pos += 1
                code = 1
    out[code_pos] = code
    return pos


def _cobs_decode_into(src: bytes | bytearray, n: int, out: bytearray) -> int:
    """COBS-decode ``src[:n]`` into ``out``; returns the length, or -1 if it is not valid COBS."""
    view = memoryview(src)
    i = 0
    o = 0
    cap = len(out)
    while i < n:
        code = src[i]
        if code == 0:
            return -1
        i += 1
        end = i + code - 1
        k = code - 1
        if end > n or o + k > cap:
            return -1
        if k:
            if src.find(0, i, end) >= 0:
                return -1
            out[o : o + k] = view[i:end]
            o += k
        i = end
        if code != 0xFF and i < n:
            if o >= cap:
                return -1
            out[o] = 0
            o += 1
    return o


def cobs_encode(data: bytes | bytearray | memoryview) -> bytes:
    """COBS encoding of ``data`` (no delimiter); canonical: a 254-byte run at the end adds no block."""
    n = len(data)
    out = bytearray(n + n // 254 + 1)
    m = _cobs_encode_into(data, n, out, 0)
    return bytes(out[:m])


def cobs_decode(data: bytes | bytearray | memoryview) -> bytes:
    """Inverse of :func:`cobs_encode` (no delimiter). Raises DeviceError if ``data`` is not valid COBS."""
    src = bytes(data)
    out = bytearray(len(src))
    m = _cobs_decode_into(src, len(src), out)
    if m < 0:
        raise DeviceProtocolError(f"device protocol: not a valid COBS block ({bytes(data[:16]).hex()}...)")
    return bytes(out[:m])


# --- frames -------------------------------------------------------------------


@dataclass(slots=True)
class _Frame:
    """Common codec of every frame: a fixed little-endian layout after the type byte."""

    TYPE: ClassVar[FrameType]
    #: the layout, type byte included
    STRUCT: ClassVar[struct.Struct]
    #: INFO and STATS may grow at the end in a later minor version: a longer payload is accepted
    EXTENSIBLE: ClassVar[bool] = False

    def _values(self) -> tuple[int | bytes, ...]:
        return tuple(getattr(self, f.name) for f in fields(self))

    def payload(self) -> bytes:
        """The payload (type byte and fields, no CRC). Raises DeviceError if a field is out of range."""
        try:
            return self.STRUCT.pack(int(self.TYPE), *self._values())
        except struct.error as exc:
            raise DeviceProtocolError(f"device protocol: cannot encode {self!r}: {exc}") from exc

    def encode(self) -> bytes:
        """The whole wire frame: COBS(payload + CRC-16 LE) + 0x00."""
        return _wrap(self.payload())

    @classmethod
    def from_payload(cls, payload: bytes | bytearray | memoryview) -> Self:
        """Decode a payload (type byte included, CRC excluded). Raises DeviceError if malformed."""
        size = cls.STRUCT.size
        n = len(payload)
        if n < size or (n > size and not cls.EXTENSIBLE) or (n and payload[0] != cls.TYPE):
            raise DeviceProtocolError(
                f"device protocol: a {cls.TYPE.name} payload is {size} bytes with type "
                f"0x{int(cls.TYPE):02x}, got {n} bytes" + (f" of type 0x{payload[0]:02x}" if n else "")
            )
        vals = cls.STRUCT.unpack_from(payload)
        return cls(*vals[1:])


def _wrap(payload: bytes | bytearray | memoryview) -> bytes:
    n = len(payload)
    if n > MAX_PAYLOAD or n < 1:
        raise DeviceProtocolError(f"device protocol: a payload is 1..{MAX_PAYLOAD} bytes, got {n}")
    crc = crc16(payload)
    raw = bytearray(n + 2)
    raw[:n] = payload
    raw[n] = crc & 0xFF
    raw[n + 1] = crc >> 8
    out = bytearray(n + 4)
    m = _cobs_encode_into(raw, n + 2, out, 0)
    out[m] = 0
    return bytes(out[: m + 1])


@dataclass(slots=True)
class Hello(_Frame):
    """HELLO (host → device): the host's protocol version; the device answers INFO."""

    TYPE: ClassVar[FrameType] = FrameType.HELLO
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BHBB")
    tag: int = 0  #: request tag (u16), echoed in the answer
    major: int = PROTOCOL_MAJOR  #: host protocol major version (u8)
    minor: int = PROTOCOL_MINOR  #: host protocol minor version (u8)


@dataclass(slots=True)
class Config(_Frame):
    """CONFIG (host → device): sample period and watchdog; answered by ACK or ERROR(BAD_CONFIG)."""

    TYPE: ClassVar[FrameType] = FrameType.CONFIG
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BHIIB")
    tag: int = 0  #: request tag (u16)
    period_ticks: int = 0  #: sample period, device timer ticks (u32), ≥ Info.min_period_ticks
    watchdog_us: int = 0  #: device watchdog, µs (u32); 0 = three periods
    flags: int = 0  #: :class:`ConfigFlags` (u8)


@dataclass(slots=True)
class Start(_Frame):
    """START (host → device): begin streaming one SAMPLE per period; arms the watchdog."""

    TYPE: ClassVar[FrameType] = FrameType.START
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BH")
    tag: int = 0  #: request tag (u16)


@dataclass(slots=True)
class Stop(_Frame):
    """STOP (host → device): disarm: outputs safe at once, streaming stops, configuration kept."""

    TYPE: ClassVar[FrameType] = FrameType.STOP
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BH")
    tag: int = 0  #: request tag (u16)


@dataclass(slots=True)
class Arm(_Frame):
    """ARM (host → device): clear the watchdog and fault latches (refused while a line is asserted)."""

    TYPE: ClassVar[FrameType] = FrameType.ARM
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BH")
    tag: int = 0  #: request tag (u16)


@dataclass(slots=True)
class Command(_Frame):
    """COMMAND (host → device): the answer to SAMPLE ``seq``, applied at the device's next tick."""

    TYPE: ClassVar[FrameType] = FrameType.COMMAND
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BIhB")
    seq: int = 0  #: sequence number of the SAMPLE answered (u32)
    dac: int = 0  #: DAC code (i16), volts = dac · Info.dac_full_scale_uv·1e-6 / 2^(dac_bits−1)
    flags: int = 0  #: bit 0: amplifier enable; other bits 0

    @property
    def enable(self) -> bool:
        """The amplifier enable bit."""
        return bool(self.flags & 1)


@dataclass(slots=True)
class StatsRequest(_Frame):
    """STATS_REQUEST (host → device): the device answers STATS."""

    TYPE: ClassVar[FrameType] = FrameType.STATS_REQUEST
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BH")
    tag: int = 0  #: request tag (u16)


@dataclass(slots=True)
class Info(_Frame):
    """INFO (device → host): versions and capabilities, the answer to HELLO.

    Rationals and integers only, so a core without floating point can send it.
    """

    TYPE: ClassVar[FrameType] = FrameType.INFO
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BHBBBBB8sIBIIIBiBiiiiH")
    EXTENSIBLE: ClassVar[bool] = True
    tag: int = 0  #: the HELLO's tag (u16)
    proto_major: int = PROTOCOL_MAJOR  #: device protocol major version (u8)
    proto_minor: int = PROTOCOL_MINOR  #: device protocol minor version (u8)
    fw_major: int = 0  #: firmware version (u8 each)
    fw_minor: int = 0
    fw_patch: int = 0
    board: bytes = b""  #: board name, ASCII, NUL-padded to 8 bytes
    timer_hz: int = 0  #: device timer frequency, Hz (u32): the clock of t, edge_t and periods
    timer_bits: int = 32  #: device timer width, bits (u8, 8..32): t and edge_t wrap at 2^timer_bits
    min_period_ticks: int = 1  #: shortest period, ticks (u32): max rate = timer_hz / min_period_ticks
    counts_num: int = 0  #: encoder counts per knob revolution = counts_num / counts_den; 0/0 unknown
    counts_den: int = 0
    dac_bits: int = 16  #: DAC resolution, bits (u8, 2..16)
    dac_full_scale_uv: int = 0  #: DAC full scale, µV (i32): code −2^(dac_bits−1) gives −full scale
    adc_bits: int = 12  #: ADC resolution, bits (u8, 1..16)
    adc_min_uv: int = 0  #: input voltage at ADC code 0, µV (i32)
    adc_max_uv: int = 0  #: input voltage at code 2^adc_bits (one past the top code), µV (i32)
    torque_per_volt_unm: int = 0  #: knob torque per DAC volt, µN·m/V (i32); 0 = unknown
    transducer_unm_per_v: int = 0  #: transducer gain, µN·m/V (i32); 0 = unknown
    capabilities: int = 0  #: :class:`Capability` bits (u16)

    @property
    def board_name(self) -> str:
        """The board name as text."""
        return self.board.rstrip(b"\0").decode("ascii", "replace")

    @property
    def counts_per_rev(self) -> float | None:
        """Encoder counts per knob revolution, or None when the board does not know."""
        return self.counts_num / self.counts_den if self.counts_num and self.counts_den else None

    @property
    def max_rate_hz(self) -> float:
        """The highest sample rate the device accepts, Hz."""
        return self.timer_hz / max(self.min_period_ticks, 1)

    @property
    def dac_volts_per_code(self) -> float:
        """DAC volts per code, V."""
        return self.dac_full_scale_uv * 1e-6 / (1 << (self.dac_bits - 1))

    @property
    def dac_code_range(self) -> tuple[int, int]:
        """The valid DAC codes, inclusive: (−2^(dac_bits−1), 2^(dac_bits−1) − 1)."""
        half = 1 << (self.dac_bits - 1)
        return -half, half - 1

    def dac_code(self, volts: float) -> int:
        """The DAC code nearest ``volts`` (V), clamped to the valid codes."""
        lo, hi = self.dac_code_range
        if volts != volts:
            raise DeviceProtocolError("device protocol: a DAC voltage is NaN")
        code = round(volts / self.dac_volts_per_code)
        return lo if code < lo else hi if code > hi else code

    def adc_volts(self, code: int) -> float:
        """The input voltage (V) of ADC ``code``: min + code·(max − min)/2^adc_bits."""
        return (self.adc_min_uv + code * (self.adc_max_uv - self.adc_min_uv) / (1 << self.adc_bits)) * 1e-6

    @property
    def torque_per_volt(self) -> float | None:
        """Knob torque per DAC volt, N·m/V, or None when unknown."""
        return self.torque_per_volt_unm * 1e-6 if self.torque_per_volt_unm else None

    @property
    def transducer_gain(self) -> float | None:
        """Transducer gain, N·m/V, or None when unknown."""
        return self.transducer_unm_per_v * 1e-6 if self.transducer_unm_per_v else None


@dataclass(slots=True)
class Ack(_Frame):
    """ACK (device → host): a request was carried out."""

    TYPE: ClassVar[FrameType] = FrameType.ACK
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BHBBHI")
    tag: int = 0  #: the request's tag (u16)
    acked: int = 0  #: the request's :class:`FrameType` (u8)
    state: int = 0  #: :class:`RunState` after it (u8)
    status: int = 0  #: :class:`Status` bits after it (u16)
    next_seq: int = 0  #: the sequence number the next SAMPLE will carry (u32)


@dataclass(slots=True)
class Sample(_Frame):
    """SAMPLE (device → host): one per period while streaming, numbered from the device's timer."""

    TYPE: ClassVar[FrameType] = FrameType.SAMPLE
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BIIiIiHHhI")
    seq: int = 0  #: sample sequence number (u32, +1 per tick, wraps)
    t: int = 0  #: device time of the sample, timer ticks (u32, wraps at 2^timer_bits)
    count: int = 0  #: position count, 4X (i32, wraps: differences are taken modulo 2^32)
    edge_t: int = 0  #: time stamp of the latest encoder edge, timer ticks (same clock as t)
    edge_count: int = 0  #: the count just after that edge (i32)
    adc: int = 0  #: raw transducer ADC code (u16), volts by Info.adc_volts
    status: int = 0  #: :class:`Status` bits (u16)
    dac: int = 0  #: DAC code on the output after this tick (i16)
    cmd_seq: int = NO_COMMAND  #: the SAMPLE seq the applied command answered (u32), NO_COMMAND if none


@dataclass(slots=True)
class WatchdogEvent(_Frame):
    """WATCHDOG (device → host): the device watchdog zeroed the outputs, sent once per trip."""

    TYPE: ClassVar[FrameType] = FrameType.WATCHDOG
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BIIIIII")
    seq: int = 0  #: the sequence number of the SAMPLE of the tick that tripped (u32)
    t_zero: int = 0  #: device time the outputs were zeroed, ticks (u32)
    t_last_cmd: int = 0  #: device time the last valid command was received, ticks (u32)
    elapsed_ticks: int = 0  #: t_zero − t_last_cmd modulo 2^timer_bits, ticks (u32)
    cmd_seq: int = NO_COMMAND  #: the SAMPLE seq the last applied command answered (u32)
    watchdog_ticks: int = 0  #: the configured watchdog, ticks (u32)


STATS_COUNTERS = (
    "rx_frames",
    "rx_bad_cobs",
    "rx_bad_crc",
    "rx_truncated",
    "rx_oversize",
    "rx_unknown_type",
    "cmd_on_time",
    "cmd_late",
    "cmd_missing",
    "cmd_out_of_order",
    "cmd_rejected",
    "watchdog_trips",
    "tx_dropped",
    "tick_overruns",
    "samples",
    "fault_trips",
)


@dataclass(slots=True)
class Stats(_Frame):
    """STATS (device → host): the device's counters since power-up (u32 each, wrapping)."""

    TYPE: ClassVar[FrameType] = FrameType.STATS
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BHBH16I")
    EXTENSIBLE: ClassVar[bool] = True
    tag: int = 0  #: the STATS_REQUEST's tag (u16)
    state: int = 0  #: :class:`RunState` (u8)
    status: int = 0  #: :class:`Status` bits (u16)
    rx_frames: int = 0  #: frames received with a good CRC
    rx_bad_cobs: int = 0  #: frames dropped: not valid COBS
    rx_bad_crc: int = 0  #: frames dropped: CRC mismatch
    rx_truncated: int = 0  #: frames dropped: shorter than their type (or than type + CRC)
    rx_oversize: int = 0  #: frames dropped: longer than MAX_ENCODED or than their type
    rx_unknown_type: int = 0  #: frames dropped: unknown type
    cmd_on_time: int = 0  #: commands that answered the newest sample
    cmd_late: int = 0  #: commands that answered an older sample than the newest
    cmd_missing: int = 0  #: streaming ticks with no new valid command
    cmd_out_of_order: int = 0  #: commands dropped: not newer than the last accepted, or for no sample sent
    cmd_rejected: int = 0  #: commands dropped: not streaming, not connected, latched, or a bad value
    watchdog_trips: int = 0  #: watchdog trips
    tx_dropped: int = 0  #: device → host frames dropped (tx buffer full)
    tick_overruns: int = 0  #: ticks the board port could not run on time
    samples: int = 0  #: samples generated (the next SAMPLE's seq)
    fault_trips: int = 0  #: fault-line latches

    def counters(self) -> dict[str, int]:
        """The counters by name (allocates)."""
        return {name: getattr(self, name) for name in STATS_COUNTERS}


@dataclass(slots=True)
class ErrorReport(_Frame):
    """ERROR (device → host): a request was refused, or (tag 0) a fault line latched."""

    TYPE: ClassVar[FrameType] = FrameType.ERROR
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BHBBI")
    tag: int = 0  #: the refused request's tag (u16); 0 for an unasked report
    code: int = 0  #: :class:`ErrorCode` (u8)
    about: int = 0  #: the :class:`FrameType` it concerns (u8)
    detail: int = 0  #: code-specific detail (u32)

    def describe(self) -> str:
        """One line for a person."""
        try:
            name = ErrorCode(self.code).name
        except ValueError:
            name = f"code {self.code}"
        try:
            about = FrameType(self.about).name
        except ValueError:
            about = f"0x{self.about:02x}"
        return f"device error {name} about {about} (detail {self.detail}, tag {self.tag})"


Frame = (
    Hello
    | Config
    | Start
    | Stop
    | Arm
    | Command
    | StatsRequest
    | Info
    | Ack
    | Sample
    | WatchdogEvent
    | Stats
    | ErrorReport
)

FRAME_CLASSES: dict[int, type[_Frame]] = {
    cls.TYPE: cls
    for cls in (
        Hello,
        Config,
        Start,
        Stop,
        Arm,
        Command,
        StatsRequest,
        Info,
        Ack,
        Sample,
        WatchdogEvent,
        Stats,
        ErrorReport,
    )
}

#: bytes on the wire (COBS, CRC and delimiter included) of the two per-tick frames
COMMAND_WIRE_SIZE = Command.STRUCT.size + 4
SAMPLE_WIRE_SIZE = Sample.STRUCT.size + 4


def encode_frame(frame: Frame) -> bytes:
    """The wire bytes of ``frame`` (with delimiter)."""
    return frame.encode()


def decode_payload(payload: bytes | bytearray | memoryview) -> Frame:
    """Decode a payload (type byte .. last field, CRC already checked and removed)."""
    if len(payload) < 1:
        raise DeviceProtocolError("device protocol: an empty payload")
    cls = FRAME_CLASSES.get(payload[0])
    if cls is None:
        raise DeviceProtocolError(f"device protocol: unknown frame type 0x{payload[0]:02x}")
    return cls.from_payload(payload)  # type: ignore[return-value]


def decode_frame(wire: bytes | bytearray | memoryview) -> Frame:
    """Decode one wire frame, with or without its trailing 0x00. Raises DeviceError if malformed."""
    if len(wire) and wire[-1] == 0:
        wire = wire[:-1]
    if len(wire) > MAX_ENCODED:
        raise DeviceProtocolError(f"device protocol: a frame is at most {MAX_ENCODED} bytes, got {len(wire)}")
    raw = cobs_decode(wire)
    if len(raw) < 3:
        raise DeviceProtocolError(f"device protocol: truncated frame ({len(raw)} bytes after COBS)")
    got = raw[-2] | raw[-1] << 8
    want = crc16(raw[:-2])
    if got != want:
        raise DeviceProtocolError(
            f"device protocol: CRC mismatch (frame says 0x{got:04x}, data gives 0x{want:04x})"
        )
    return decode_payload(raw[:-2])


# --- the per-tick path --------------------------------------------------------

_COMMAND_STRUCT = Command.STRUCT
_SAMPLE_STRUCT = Sample.STRUCT
_SAMPLE_SIZE = _SAMPLE_STRUCT.size
_CMD_SCRATCH = bytearray(_COMMAND_STRUCT.size + 2)


def encode_command_into(buf: bytearray, seq: int, dac: int, enable: bool) -> int:
    """Write the COMMAND wire frame (with delimiter) answering SAMPLE ``seq`` into ``buf[0:]``.

    ``dac`` is the DAC code (i16), ``enable`` the amplifier enable bit. Returns
    the number of bytes written (always :data:`COMMAND_WIRE_SIZE`); ``buf``
    must hold at least that many. Not thread-safe (one module scratch buffer).
    """
    if len(buf) < COMMAND_WIRE_SIZE:
        raise DeviceProtocolError(f"device protocol: the COMMAND buffer needs {COMMAND_WIRE_SIZE} bytes")
    raw = _CMD_SCRATCH
    try:
        _COMMAND_STRUCT.pack_into(raw, 0, FrameType.COMMAND, seq, dac, 1 if enable else 0)
    except struct.error as exc:
        raise DeviceProtocolError(
            f"device protocol: cannot encode COMMAND seq={seq} dac={dac}: {exc}"
        ) from exc
    n = _COMMAND_STRUCT.size
    crc = binascii.crc_hqx(memoryview(raw)[:n], _CRC_INIT)
    raw[n] = crc & 0xFF
    raw[n + 1] = crc >> 8
    m = _cobs_encode_into(raw, n + 2, buf, 0)
    buf[m] = 0
    return m + 1


def decode_sample_into(payload: bytes | bytearray | memoryview, out: Sample) -> Sample:
    """Fill ``out`` from a SAMPLE payload (type byte included, CRC excluded) and return it."""
    if len(payload) != _SAMPLE_SIZE or payload[0] != FrameType.SAMPLE:
        raise DeviceProtocolError(f"device protocol: a SAMPLE payload is {_SAMPLE_SIZE} bytes of type 0x83")
    (
        _,
        out.seq,
        out.t,
        out.count,
        out.edge_t,
        out.edge_count,
        out.adc,
        out.status,
        out.dac,
        out.cmd_seq,
    ) = _SAMPLE_STRUCT.unpack_from(payload)
    return out


# --- streaming decoder ----------------------------------------------------------


@dataclass(slots=True)
class DecoderCounters:
    """What a :class:`FrameDecoder` dropped, by reason (frames unless said otherwise)."""

    frames: int = 0  #: frames decoded and returned
    bad_cobs: int = 0  #: not valid COBS
    bad_crc: int = 0  #: CRC mismatch
    truncated: int = 0  #: shorter than type + CRC, or than the type's layout
    oversize: int = 0  #: more than MAX_ENCODED bytes before a delimiter, or longer than the type's layout
    unknown_type: int = 0  #: unknown frame type
    out_of_order: int = 0  #: SAMPLEs whose seq is not after the previous one (dropped)
    lost_samples: int = 0  #: SAMPLE seqs skipped (gaps), samples

    def dropped(self) -> int:
        """Frames dropped for any reason."""
        return (
            self.bad_cobs
            + self.bad_crc
            + self.truncated
            + self.oversize
            + self.unknown_type
            + self.out_of_order
        )


class FrameDecoder:
    """Split a byte stream at 0x00 delimiters and decode each frame; never raises on bad input.

    Args:
        sample: a :class:`Sample` to fill in place for every SAMPLE (the same
            object is returned each time, overwritten by the next), or None
            for a new object per SAMPLE.
        track_sequence: drop SAMPLEs whose seq is not after the previous
            one's (counted ``out_of_order``) and count gaps (``lost_samples``).
    """

    __slots__ = ("_acc", "_dec", "_last_seq", "_n", "_over", "_sample", "counters", "track_sequence")

    def __init__(self, *, sample: Sample | None = None, track_sequence: bool = True) -> None:
        self._acc = bytearray(MAX_ENCODED)
        self._dec = bytearray(MAX_ENCODED)
        self._n = 0
        self._over = False
        self._sample = sample
        self._last_seq: int | None = None
        self.track_sequence = track_sequence
        self.counters = DecoderCounters()

    @property
    def pending(self) -> int:
        """Bytes of an unfinished frame held, bytes."""
        return self._n

    def reset(self) -> None:
        """Drop an unfinished frame and forget the sample sequence (after a reconnect or START)."""
        self._n = 0
        self._over = False
        self._last_seq = None

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Take any chunk of received bytes; return the frames it completed, in order."""
        if isinstance(data, memoryview):
            data = bytes(data)
        out: list[Frame] = []
        view = memoryview(data)
        start = 0
        end = len(data)
        while start < end:
            z = data.find(0, start)
            stop = end if z < 0 else z
            k = stop - start
            if k:
                if self._over or self._n + k > MAX_ENCODED:
                    self._over = True
                else:
                    self._acc[self._n : self._n + k] = view[start:stop]
                    self._n += k
            if z < 0:
                break
            self._frame(out)
            start = z + 1
        return out

    def _frame(self, out: list[Frame]) -> None:
        n = self._n
        over = self._over
        self._n = 0
        self._over = False
        c = self.counters
        if over:
            c.oversize += 1
            return
        if n == 0:
            return  # an empty frame: extra delimiters are allowed
        dec = self._dec
        m = _cobs_decode_into(self._acc, n, dec)
        if m < 0:
            c.bad_cobs += 1
            return
        if m < 3:
            c.truncated += 1
            return
        view = memoryview(dec)
        if binascii.crc_hqx(view[: m - 2], _CRC_INIT) != dec[m - 2] | dec[m - 1] << 8:
            c.bad_crc += 1
            return
        m -= 2
        cls = FRAME_CLASSES.get(dec[0])
        if cls is None:
            c.unknown_type += 1
            return
        size = cls.STRUCT.size
        if m < size:
            c.truncated += 1
            return
        if m > size and not cls.EXTENSIBLE:
            c.oversize += 1
            return
        frame: Frame
        if cls is Sample:
            sample = self._sample
            frame = decode_sample_into(view[:m], sample if sample is not None else Sample())
            if self.track_sequence:
                last = self._last_seq
                if last is not None:
                    step = (frame.seq - last) & _U32
                    if step == 0 or step >= 0x80000000:
                        c.out_of_order += 1
                        return
                    c.lost_samples += step - 1
                self._last_seq = frame.seq
        else:
            frame = cls.from_payload(view[:m])  # type: ignore[assignment]
        c.frames += 1
        out.append(frame)


# --- connection helpers -----------------------------------------------------------


def check_info(info: Info) -> None:
    """Refuse a device whose protocol major version is not this host's, or whose INFO is unusable
    (a timer, DAC or ADC that cannot be: DeviceProtocolError naming the figure)."""
    if info.proto_major != PROTOCOL_MAJOR:
        raise DeviceProtocolError(
            f"device protocol version mismatch: the device '{info.board_name}' speaks "
            f"{info.proto_major}.{info.proto_minor}, this host {PROTOCOL_MAJOR}.{PROTOCOL_MINOR}; "
            "update the firmware or the host so the major versions match"
        )
    if not 8 <= info.timer_bits <= 32 or info.timer_hz <= 0:
        raise DeviceProtocolError(
            f"device protocol: the device reports a timer of {info.timer_bits} bits at {info.timer_hz} Hz"
        )
    if not 2 <= info.dac_bits <= 16 or not 1 <= info.adc_bits <= 16:
        raise DeviceProtocolError(
            f"device protocol: the device reports a {info.dac_bits}-bit DAC and a {info.adc_bits}-bit ADC"
        )
    if info.dac_full_scale_uv <= 0:
        raise DeviceProtocolError(
            f"device protocol: the device '{info.board_name}' reports a DAC full scale of "
            f"{info.dac_full_scale_uv} µV; it must be > 0 (a board that cannot drive its amplifier "
            "is not a haptic device)"
        )
    if info.adc_max_uv <= info.adc_min_uv:
        raise DeviceProtocolError(
            f"device protocol: the device '{info.board_name}' reports an ADC range of "
            f"{info.adc_min_uv} .. {info.adc_max_uv} µV; the top must be above the bottom"
        )


@dataclass(slots=True)
class Unwrapper:
    """Extend a counter that wraps at 2^bits to an unbounded int, one reading at a time.

    Each step is taken as the signed difference modulo 2^bits, so readings
    must be less than 2^(bits−1) apart. ``signed`` reads the first value as
    two's complement (a position count).
    """

    bits: int = 32
    signed: bool = False
    value: int | None = field(default=None)  #: the unwrapped value of the last update

    def update(self, raw: int) -> int:
        """Take a raw reading (0 .. 2^bits − 1, or signed); return the unwrapped value."""
        mod = 1 << self.bits
        half = mod >> 1
        if self.value is None:
            raw &= mod - 1
            self.value = raw - mod if self.signed and raw >= half else raw
            return self.value
        step = (raw - self.value) & (mod - 1)
        if step >= half:
            step -= mod
        self.value += step
        return self.value
