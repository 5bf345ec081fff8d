"""The firmware core in software-in-the-loop: the C core of ``firmware/`` as a native library.

The same C sources that run on the board (``firmware/core/``) are compiled
with the system C compiler, together with a HAL whose inputs and outputs are
plain struct fields (``firmware/sil/hal_sil.c``), into ``libhbfw_sil.so``,
and driven from Python through ctypes. A test (or an emulator) sets the
inputs, feeds received bytes, calls :meth:`Firmware.tick` once per device
period and drains the bytes the device sends: deterministic, no wall clock.

API summary:

- :func:`build_library(cache_dir=None, cc=None) -> Path`: compile (once per
  source hash, concurrency-safe) and return the library's path;
- :func:`load_library(path=None) -> SilLibrary`: the loaded library (cached),
  with the C codec for cross-checks: ``crc16``, ``cobs_encode``,
  ``cobs_decode``, ``layout``, ``reencode``;
- :class:`Firmware`: one device. Inputs ``timer``, ``count``, ``edge_t``,
  ``edge_count``, ``no_edge``, ``adc``, ``estop``, ``amp_fault`` (properties,
  or :meth:`~Firmware.set_inputs`); ``tick()``, ``step()`` (advance the timer
  one period, then tick), ``feed(bytes)``, ``drain_tx() -> bytes``; outputs
  ``dac``, ``enable``, ``ticking``, ``period_ticks``, ``dac_writes``;
  ``events() -> list[Event]``, ``counters() -> dict[str, int]``, ``state``,
  ``status``, ``watchdog_ticks``, ``events_lost``, ``board``.

Build and load errors raise :class:`~hapticbox.common.errors.FirmwareBuildError`
(a :class:`~hapticbox.common.errors.DeviceError`).
"""

from __future__ import annotations

import ctypes
import enum
import hashlib
import importlib.resources
import os
import shutil
import subprocess
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from hapticbox.common.errors import DeviceError, FirmwareBuildError
from hapticbox.target.device import wire

#: the sources of the SIL library, relative to the firmware folder
SOURCES = (
    "core/hal.h",
    "core/hbfw.h",
    "core/hbfw_wire.h",
    "core/hbfw.c",
    "core/hbfw_wire.c",
    "sil/hbfw_sil.h",
    "sil/hal_sil.c",
)
_COMPILE = ("core/hbfw.c", "core/hbfw_wire.c", "sil/hal_sil.c")
CFLAGS = ("-std=c11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-fPIC", "-shared")
LIBRARY_NAME = "libhbfw_sil.so"


def firmware_dir() -> Path:
    """The firmware sources: the ``hapticbox.firmware`` package data, or a source checkout's folder."""
    try:
        root = Path(str(importlib.resources.files("hapticbox.firmware")))
    except ModuleNotFoundError:
        root = Path(__file__).resolve().parents[2] / "firmware"
    if not (root / "core" / "hbfw.c").is_file():
        raise FirmwareBuildError(
            f"firmware sources not found (looked in {root}); is hapticbox installed whole?"
        )
    return root


def _compiler(cc: str | None) -> str:
    names = (cc,) if cc else (os.environ.get("CC"), "cc", "gcc")
    for name in names:
        path = shutil.which(name) if name else None
        if path:
            return path
    raise FirmwareBuildError(
        f"no C compiler found for the firmware SIL library (tried {', '.join(n for n in names if n)}): "
        "install gcc (apt-get install gcc)"
    )


def _cache_root(cache_dir: Path | None) -> Path:
    if cache_dir is not None:
        return Path(cache_dir)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hapticbox" / "firmware-sil"


def build_library(cache_dir: Path | None = None, cc: str | None = None) -> Path:
    """Compile ``libhbfw_sil.so`` unless a build of the same sources and compiler is cached.

    The cache is ``$XDG_CACHE_HOME/hapticbox/firmware-sil/<hash>/`` (or
    ``cache_dir/<hash>/``), keyed by the sources, the flags and the
    compiler's version; a build goes to a temporary name and is renamed into
    place, so concurrent builds are safe. Returns the library's path.
    """
    src = firmware_dir()
    compiler = _compiler(cc)
    try:
        version = subprocess.run(
            [compiler, "--version"], capture_output=True, text=True, timeout=60, check=False
        ).stdout
    except (OSError, subprocess.SubprocessError) as exc:
        raise FirmwareBuildError(f"cannot run the C compiler {compiler}: {exc}") from exc
    h = hashlib.sha256()
    for part in (compiler, version, *CFLAGS):
        h.update(part.encode() + b"\0")
    for rel in SOURCES:
        h.update(rel.encode() + b"\0" + (src / rel).read_bytes() + b"\0")
    key = h.hexdigest()[:20]
    roots = [_cache_root(cache_dir)]
    if cache_dir is None:
        roots.append(Path(tempfile.gettempdir()) / f"hapticbox-{os.getuid()}" / "firmware-sil")
    last_error: OSError | None = None
    for root in roots:
        out_dir = root / key
        lib = out_dir / LIBRARY_NAME
        if lib.is_file():
            return lib
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            last_error = exc
            continue
        fd, tmp_name = tempfile.mkstemp(prefix=LIBRARY_NAME + ".", suffix=".tmp", dir=out_dir)
        os.close(fd)
        tmp = Path(tmp_name)
        try:
            cmd = [compiler, *CFLAGS, "-o", str(tmp), *(str(src / c) for c in _COMPILE)]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
            if proc.returncode != 0:
                raise FirmwareBuildError(
                    f"building the firmware SIL library failed ({' '.join(cmd)}):\n{proc.stdout}{proc.stderr}"
                )
            os.replace(tmp, lib)
        finally:
            tmp.unlink(missing_ok=True)
        return lib
    raise FirmwareBuildError(f"no writable cache directory for the firmware SIL library: {last_error}")


# --- ctypes mirrors of firmware/sil/hbfw_sil.h and firmware/core/hbfw.h ----------


class _Io(ctypes.Structure):
    _fields_ = (
        ("timer", ctypes.c_uint32),
        ("count", ctypes.c_int32),
        ("edge_t", ctypes.c_uint32),
        ("edge_count", ctypes.c_int32),
        ("no_edge", ctypes.c_uint8),
        ("estop", ctypes.c_uint8),
        ("amp_fault", ctypes.c_uint8),
        ("reserved0", ctypes.c_uint8),
        ("adc", ctypes.c_uint16),
        ("reserved1", ctypes.c_uint16),
        ("dac", ctypes.c_int16),
        ("enable", ctypes.c_uint8),
        ("ticking", ctypes.c_uint8),
        ("period_ticks", ctypes.c_uint32),
        ("dac_writes", ctypes.c_uint32),
        ("enable_writes", ctypes.c_uint32),
        ("tx_kicks", ctypes.c_uint32),
    )


class _Board(ctypes.Structure):
    _fields_ = (
        ("name", ctypes.c_char * 8),
        ("timer_hz", ctypes.c_uint32),
        ("timer_bits", ctypes.c_uint8),
        ("min_period_ticks", ctypes.c_uint32),
        ("counts_num", ctypes.c_uint32),
        ("counts_den", ctypes.c_uint32),
        ("dac_bits", ctypes.c_uint8),
        ("dac_full_scale_uv", ctypes.c_int32),
        ("adc_bits", ctypes.c_uint8),
        ("adc_min_uv", ctypes.c_int32),
        ("adc_max_uv", ctypes.c_int32),
        ("torque_unm_per_v", ctypes.c_int32),
        ("transducer_unm_per_v", ctypes.c_int32),
        ("capabilities", ctypes.c_uint16),
    )


class _Event(ctypes.Structure):
    _fields_ = (
        ("kind", ctypes.c_uint8),
        ("code", ctypes.c_uint8),
        ("about", ctypes.c_uint16),
        ("t", ctypes.c_uint32),
        ("a", ctypes.c_uint32),
        ("b", ctypes.c_uint32),
    )


BOARD_FIELDS = tuple(name for name, _ in _Board._fields_)


class EventKind(enum.IntEnum):
    """Device-side event records (``firmware/core/hbfw.h``, ``enum hbfw_event_kind``)."""

    HELLO = 1  #: code 1 connected / 0 version mismatch; a = host major << 8 | minor
    CONFIG = 2  #: a = period_ticks, b = watchdog_ticks
    START = 3  #: a = the first sample's seq, b = period_ticks
    STOP = 4  #: a = run state before
    ARM = 5  #: a = status before
    WATCHDOG = 6  #: t = t_zero, a = t_last_cmd, b = elapsed ticks (last valid command to zero output)
    FAULT = 7  #: a = status (lines)
    DROP = 8  #: code = :class:`DropReason`, about = frame type (0 unknown), a = length, b = command seq
    ERROR = 9  #: an ERROR frame was sent: code = error code, about = frame type, a = detail, b = tag
    TX_DROP = 10  #: a frame could not be queued: about = its type, a = its wire length


class DropReason(enum.IntEnum):
    """Why the device dropped a frame (``EventKind.DROP`` code)."""

    OVERSIZE = 1
    BAD_COBS = 2
    TRUNCATED = 3
    BAD_CRC = 4
    UNKNOWN_TYPE = 5
    CMD_REJECTED = 6
    CMD_OUT_OF_ORDER = 7
    CMD_LATE = 8  #: a late command dropped under CONFIG flag DROP_LATE


@dataclass(frozen=True, slots=True)
class Event:
    """One device-side event record; ``t`` is the device time, ticks."""

    kind: EventKind
    code: int
    about: int
    t: int
    a: int
    b: int


_REENCODE_ERRORS = {
    -1: "not valid COBS",
    -2: "shorter than type + CRC",
    -3: "CRC mismatch",
    -4: "unknown frame type",
    -5: "payload shorter than its type",
    -6: "payload longer than its type",
    -7: "output buffer too small",
}

_P = ctypes.c_void_p
_U8P = ctypes.POINTER(ctypes.c_uint8)


class SilLibrary:
    """The loaded ``libhbfw_sil.so`` with its prototypes, and the C codec for cross-checks."""

    def __init__(self, path: Path) -> None:
        try:
            lib = ctypes.CDLL(str(path))
        except OSError as exc:
            raise FirmwareBuildError(f"cannot load the firmware SIL library {path}: {exc}") from exc
        self.path = path
        self._lib = lib
        sigs: dict[str, tuple[type | None, list[type]]] = {
            "hbfw_sil_size": (ctypes.c_size_t, []),
            "hbfw_sil_default_board": (None, [_P]),
            "hbfw_sil_init": (None, [_P, _P]),
            "hbfw_sil_io": (_P, [_P]),
            "hbfw_sil_core": (_P, [_P]),
            "hbfw_tick": (None, [_P]),
            "hbfw_sil_feed": (None, [_P, ctypes.c_char_p, ctypes.c_size_t]),
            "hbfw_sil_drain": (ctypes.c_size_t, [_P, _P, ctypes.c_size_t]),
            "hbfw_sil_event": (ctypes.c_int, [_P, _P]),
            "hbfw_sil_counters": (ctypes.c_size_t, [_P, _P, ctypes.c_size_t]),
            "hbfw_sil_events_lost": (ctypes.c_uint32, [_P]),
            "hbfw_sil_state": (ctypes.c_uint32, [_P]),
            "hbfw_sil_status": (ctypes.c_uint32, [_P]),
            "hbfw_sil_watchdog_ticks": (ctypes.c_uint32, [_P]),
            "hbfw_sil_struct_info": (ctypes.c_size_t, [ctypes.c_int, _P, ctypes.c_size_t]),
            "hbfw_sil_reencode": (ctypes.c_int, [ctypes.c_char_p, ctypes.c_size_t, _P, ctypes.c_size_t]),
            "hbfw_crc16": (ctypes.c_uint16, [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint16]),
            "hbfw_cobs_encode": (ctypes.c_size_t, [ctypes.c_char_p, ctypes.c_size_t, _P]),
            "hbfw_cobs_decode": (ctypes.c_int, [ctypes.c_char_p, ctypes.c_size_t, _P, ctypes.c_size_t]),
            "hbfw_layout": (ctypes.c_char_p, [ctypes.c_uint8]),
        }
        for name, (res, args) in sigs.items():
            fn = getattr(lib, name)
            fn.restype = res
            fn.argtypes = args
        self._check_layouts()
        self.size = int(lib.hbfw_sil_size())

    def _check_layouts(self) -> None:
        for which, struct_type in ((0, _Io), (1, _Board), (2, _Event)):
            buf = (ctypes.c_uint32 * 64)()
            n = self._lib.hbfw_sil_struct_info(which, buf, 64)
            c_side = list(buf[:n])
            py_side = [ctypes.sizeof(struct_type)] + [
                getattr(struct_type, name).offset for name, _ in struct_type._fields_
            ]
            if c_side != py_side:
                raise FirmwareBuildError(
                    f"the firmware SIL library {self.path} does not match sil.py's {struct_type.__name__} "
                    f"(C sizeof/offsets {c_side}, Python {py_side})"
                )

    @property
    def lib(self) -> ctypes.CDLL:
        """The raw ctypes library."""
        return self._lib

    def default_board(self) -> dict[str, int | str]:
        """The SIL's default board (what INFO reports), by field name."""
        b = _Board()
        self._lib.hbfw_sil_default_board(ctypes.byref(b))
        return _board_dict(b)

    # --- the C codec, for cross-checks ------------------------------------------------
    def crc16(self, data: bytes, crc: int = 0xFFFF) -> int:
        """CRC-16/CCITT-FALSE computed by the C core."""
        return int(self._lib.hbfw_crc16(data, len(data), crc))

    def cobs_encode(self, data: bytes) -> bytes:
        """COBS encoding by the C core (no delimiter)."""
        out = (ctypes.c_uint8 * (len(data) + len(data) // 254 + 1))()
        n = self._lib.hbfw_cobs_encode(data, len(data), out)
        return bytes(out[:n])

    def cobs_decode(self, data: bytes) -> bytes | None:
        """COBS decoding by the C core; None when the C core finds it invalid."""
        out = (ctypes.c_uint8 * max(len(data), 1))()
        n = self._lib.hbfw_cobs_decode(data, len(data), out, len(data))
        return None if n < 0 else bytes(out[:n])

    def layout(self, frame_type: int) -> str | None:
        """The C core's field layout of a frame type (``B H I h i s``), None if unknown."""
        text = self._lib.hbfw_layout(frame_type)
        return None if text is None else bytes(text).decode()

    def reencode(self, frame: bytes) -> bytes:
        """Decode one wire frame with the C core and encode it again (with delimiter).

        Raises DeviceError naming why the C core refused it.
        """
        if frame.endswith(b"\0"):
            frame = frame[:-1]
        out = (ctypes.c_uint8 * (wire.MAX_ENCODED + 1))()
        n = self._lib.hbfw_sil_reencode(frame, len(frame), out, len(out))
        if n < 0:
            raise DeviceError(f"the firmware core refused the frame: {_REENCODE_ERRORS.get(n, n)}")
        return bytes(out[:n])


def _board_dict(b: _Board) -> dict[str, int | str]:
    out: dict[str, int | str] = {}
    for name in BOARD_FIELDS:
        value = getattr(b, name)
        out[name] = value.decode("ascii") if isinstance(value, bytes) else int(value)
    return out


_LOADED: dict[Path, SilLibrary] = {}


def load_library(path: Path | None = None) -> SilLibrary:
    """The SIL library at ``path`` (default: :func:`build_library`), loaded once per process."""
    lib_path = Path(path) if path is not None else build_library()
    loaded = _LOADED.get(lib_path)
    if loaded is None:
        loaded = _LOADED[lib_path] = SilLibrary(lib_path)
    return loaded


class Firmware:
    """One firmware core on the SIL HAL, stepped by the caller.

    Args:
        board: overrides of the SIL's default board (field names of
            ``hbfw_board_t``: ``name``, ``timer_hz``, ``timer_bits``,
            ``min_period_ticks``, ``counts_num``, ``counts_den``, ``dac_bits``,
            ``dac_full_scale_uv``, ``adc_bits``, ``adc_min_uv``, ``adc_max_uv``,
            ``torque_unm_per_v``, ``transducer_unm_per_v``, ``capabilities``).
        library: a loaded :class:`SilLibrary` (default: :func:`load_library`).

    After construction the timer is 0, there has been no encoder edge, the
    lines are clear, the DAC is 0 and the enable output off.
    """

    def __init__(
        self, board: Mapping[str, int | str] | None = None, *, library: SilLibrary | None = None
    ) -> None:
        self._L = library if library is not None else load_library()
        lib = self._L.lib
        self._mem = ctypes.create_string_buffer(self._L.size)
        self._s = ctypes.cast(self._mem, ctypes.c_void_p)
        b = _Board()
        lib.hbfw_sil_default_board(ctypes.byref(b))
        for key, value in (board or {}).items():
            if key not in BOARD_FIELDS:
                raise DeviceError(f"unknown SIL board field {key!r}: one of {', '.join(BOARD_FIELDS)}")
            if key == "name":
                raw = str(value).encode("ascii")
                if len(raw) > 8:
                    raise DeviceError(f"a board name is at most 8 ASCII characters, got {value!r}")
                b.name = raw
            else:
                setattr(b, key, int(value))
        lib.hbfw_sil_init(self._s, ctypes.byref(b))
        self.board: dict[str, int | str] = _board_dict(b)
        self._io = _Io.from_address(int(lib.hbfw_sil_io(self._s)))
        self._core = ctypes.c_void_p(lib.hbfw_sil_core(self._s))
        self._rxbuf = (ctypes.c_uint8 * 8192)()
        self._counters = (ctypes.c_uint32 * len(wire.STATS_COUNTERS))()

    # --- inputs -------------------------------------------------------------------
    @property
    def timer(self) -> int:
        """The free-running timer, ticks (u32)."""
        return int(self._io.timer)

    @timer.setter
    def timer(self, value: int) -> None:
        self._io.timer = value & 0xFFFFFFFF

    def advance(self, ticks: int) -> None:
        """Advance the timer by ``ticks`` (wrapping)."""
        self._io.timer = (self._io.timer + ticks) & 0xFFFFFFFF

    @property
    def count(self) -> int:
        """The 4X encoder count input (i32)."""
        return int(self._io.count)

    @count.setter
    def count(self, value: int) -> None:
        self._io.count = value

    @property
    def edge_t(self) -> int:
        """The latest edge's time stamp input, ticks."""
        return int(self._io.edge_t)

    @edge_t.setter
    def edge_t(self, value: int) -> None:
        self._io.edge_t = value & 0xFFFFFFFF

    @property
    def edge_count(self) -> int:
        """The count just after the latest edge (input)."""
        return int(self._io.edge_count)

    @edge_count.setter
    def edge_count(self, value: int) -> None:
        self._io.edge_count = value

    @property
    def no_edge(self) -> bool:
        """No encoder edge yet (input)."""
        return bool(self._io.no_edge)

    @no_edge.setter
    def no_edge(self, value: bool) -> None:
        self._io.no_edge = 1 if value else 0

    @property
    def adc(self) -> int:
        """The raw ADC code input (u16)."""
        return int(self._io.adc)

    @adc.setter
    def adc(self, value: int) -> None:
        self._io.adc = value

    @property
    def estop(self) -> bool:
        """The e-stop line input (True = asserted)."""
        return bool(self._io.estop)

    @estop.setter
    def estop(self, value: bool) -> None:
        self._io.estop = 1 if value else 0

    @property
    def amp_fault(self) -> bool:
        """The amplifier fault line input (True = asserted)."""
        return bool(self._io.amp_fault)

    @amp_fault.setter
    def amp_fault(self, value: bool) -> None:
        self._io.amp_fault = 1 if value else 0

    def set_inputs(
        self,
        *,
        timer: int | None = None,
        count: int | None = None,
        edge_t: int | None = None,
        edge_count: int | None = None,
        no_edge: bool | None = None,
        adc: int | None = None,
        estop: bool | None = None,
        amp_fault: bool | None = None,
    ) -> None:
        """Set several inputs at once (None leaves one as it is)."""
        if timer is not None:
            self.timer = timer
        if count is not None:
            self.count = count
        if edge_t is not None:
            self.edge_t = edge_t
        if edge_count is not None:
            self.edge_count = edge_count
        if no_edge is not None:
            self.no_edge = no_edge
        if adc is not None:
            self.adc = adc
        if estop is not None:
            self.estop = estop
        if amp_fault is not None:
            self.amp_fault = amp_fault

    # --- running --------------------------------------------------------------------
    def tick(self) -> None:
        """One device period: the core's ``hbfw_tick()`` (the board's timer interrupt calls the same)."""
        self._L.lib.hbfw_tick(self._core)

    def step(self) -> None:
        """Advance the timer by the configured period, then :meth:`tick`."""
        if not self.period_ticks:
            raise DeviceError("step() needs a period: the firmware has not been started")
        self.advance(self.period_ticks)
        self.tick()

    def feed(self, data: bytes) -> None:
        """Bytes the device receives."""
        self._L.lib.hbfw_sil_feed(self._s, bytes(data), len(data))

    def drain_tx(self) -> bytes:
        """Every byte the device has queued to send (then the queue is empty)."""
        lib = self._L.lib
        parts = []
        while True:
            n = lib.hbfw_sil_drain(self._s, self._rxbuf, len(self._rxbuf))
            if n == 0:
                break
            parts.append(bytes(self._rxbuf[:n]))
        return b"".join(parts)

    # --- outputs ----------------------------------------------------------------------
    @property
    def dac(self) -> int:
        """The DAC code on the output."""
        return int(self._io.dac)

    @property
    def enable(self) -> bool:
        """The amplifier enable output."""
        return bool(self._io.enable)

    @property
    def ticking(self) -> bool:
        """The core asked for ticks (between START and STOP)."""
        return bool(self._io.ticking)

    @property
    def period_ticks(self) -> int:
        """The period the core asked for at START, ticks (0 before)."""
        return int(self._io.period_ticks)

    @property
    def dac_writes(self) -> int:
        """How many times the core wrote the DAC."""
        return int(self._io.dac_writes)

    # --- bookkeeping --------------------------------------------------------------------
    def events(self) -> list[Event]:
        """The device-side event records since the previous call, oldest first."""
        out: list[Event] = []
        ev = _Event()
        while self._L.lib.hbfw_sil_event(self._s, ctypes.byref(ev)):
            out.append(
                Event(EventKind(ev.kind), int(ev.code), int(ev.about), int(ev.t), int(ev.a), int(ev.b))
            )
        return out

    @property
    def events_lost(self) -> int:
        """Event records lost because nobody polled (the ring holds 32)."""
        return int(self._L.lib.hbfw_sil_events_lost(self._s))

    def counters(self) -> dict[str, int]:
        """The STATS counters by name (``wire.STATS_COUNTERS``)."""
        n = self._L.lib.hbfw_sil_counters(self._s, self._counters, len(self._counters))
        return {name: int(self._counters[i]) for i, name in enumerate(wire.STATS_COUNTERS[:n])}

    @property
    def state(self) -> wire.RunState:
        """The run state."""
        return wire.RunState(self._L.lib.hbfw_sil_state(self._s))

    @property
    def status(self) -> wire.Status:
        """The status bits as the next ACK would report them."""
        return wire.Status(self._L.lib.hbfw_sil_status(self._s))

    @property
    def watchdog_ticks(self) -> int:
        """The configured watchdog, ticks."""
        return int(self._L.lib.hbfw_sil_watchdog_ticks(self._s))
