"""The simulated Haptic Box behind the real firmware core, on a real pseudo-terminal.

**This is software-in-the-loop, not hardware.** The firmware's C core
(``firmware/core/``, compiled natively as ``libhbfw_sil.so``, driven through
:class:`~hapticbox.target.device.sil.Firmware`) runs against the pure plant
(:func:`~hapticbox.target.device.plant.step`: amplifier, mechanics, the
operator's hand, sensors) and speaks the device protocol (docs/device-protocol.md)
on the master side of a pty. A host opens the slave side (or the ``link``
symlink to it) as it would open a serial port: every byte it sees was
produced by the same C code that runs on the board. Nothing here has the
timing of a real UART or of a microcontroller's timer interrupt.

API summary:

- :class:`Emulator` ``(pset, link=None, *, realtime=True, truth_file=None,
  on_event=None, library=None, freeze_gc=False)``; ``start()``, ``close()``,
  ``unplug()``, context manager; ``tick()`` (one device period, for a caller
  that paces the device itself: deterministic, no thread) and
  ``receive(min_bytes, timeout)`` (wait for the host's bytes before a tick);
- ``port`` (the pty's slave path), ``link``, ``period`` (the emulator's own
  period, s), ``period_ticks``, ``timer_hz``, ``board`` (what INFO reports);
- ``truth() -> Truth`` (θ, ω, α at the knob now, device clock), ``truth_file``
  (public trace CSV written off the device thread);
- ``inject(kind, active=True, counts=0)`` as ``SimDevice.inject``,
  ``corrupt(mode, count=1)`` (flip / truncate / drop / garbage on the line to
  the host), ``events`` (:class:`EmulatorEvent` list, one-line texts with
  device-clock times), ``counters()`` (the firmware's STATS counters),
  ``stats()`` (the emulator's own: ticks, late wakes, bytes, line drops),
  ``tick_costs()`` (recent tick and plant-step wall times, µs).

Timing model, per device period (the device thread paced by
:class:`~hapticbox.target.loop.clock.RealtimeClock`, or your calls of
:meth:`Emulator.tick`):

1. the bytes the host sent since the previous tick are read from the pty
   and fed to the firmware with its timer set to one timer tick before this
   period's tick (the receive interrupt ran just before the timer
   interrupt), so a command's arrival time is stamped late by less than one
   period: the device watchdog zeroes the outputs between ``watchdog`` and
   ``watchdog + 1 period`` after the true arrival, as docs/device-protocol.md
   §3.4 says of a board;
2. the plant is stepped by one period under the DAC code and enable line the
   firmware's outputs hold (zero-order hold, DAC code → volts by the board's
   DAC mapping, the amplifier sees the same code the plant's DAC would make);
3. the firmware's inputs are set from the new plant state (timer = device
   time in ticks mod 2^32, count as i32, latest edge, ADC code of the
   transducer voltage, e-stop and amp-fault lines) and ``tick()`` is called,
   except in the period in which START arrived (the board's first SAMPLE
   comes one period after START);
4. what the firmware queued is written to the pty.

The plant moves whether or not the host streams (the operator's hand). **The
emulator follows the host's period:** while streaming, the device period is
the ``period_ticks`` of the host's CONFIG (any value the firmware accepts:
``min_period_ticks`` .. ``timer_hz``, i.e. up to 20 kHz), and the plant is
stepped by it; outside streaming it is ``loop.rate`` of the parameter set.
The device clock is the plant's time: a late wake of the device thread (a
stall of the machine) delays the samples in wall time but never skips or
stretches a period on the device clock.
"""

from __future__ import annotations

import contextlib
import os
import queue
import random
import select
import termios
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, replace
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import IO, Self

from hapticbox.common import trace as tr
from hapticbox.common.errors import DeviceError, ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.target.device import plant, sil, wire
from hapticbox.target.device.plant import PlantModel, SimCommand, SimState
from hapticbox.target.loop.clock import RealtimeClock

_U32 = 0xFFFFFFFF
#: the corruption modes of :meth:`Emulator.corrupt`
CORRUPT_MODES = ("flip", "truncate", "drop", "garbage")
#: how many recent ticks :meth:`Emulator.tick_costs` keeps
_COST_RING = 4096
#: round trips kept with measure_rtt (131 s at 1 kHz)
_RTT_RING = 1 << 17
#: the largest numerator/denominator the INFO counts-per-rev rational may have (u32)
_U32_MAX = 0xFFFFFFFF


@dataclass(frozen=True, slots=True)
class Truth:
    """Ground truth at the knob now (evaluation only: never on a control path).

    ``t`` is the device clock, s (``ticks / timer_hz``); ``theta`` rad,
    ``omega`` rad/s, ``alpha`` rad/s²; ``state`` the whole plant state.
    """

    t: float
    ticks: int
    theta: float
    omega: float
    alpha: float
    state: SimState


@dataclass(frozen=True, slots=True)
class EmulatorEvent:
    """One device event: ``t`` device time, s; ``kind`` a short name; ``text`` one line.

    ``raw`` is the firmware's record (None for the emulator's own events).
    ``str(event)`` is ``text``.
    """

    t: float
    kind: str
    text: str
    raw: sil.Event | None = None

    def __str__(self) -> str:
        return self.text


def _i32(v: int) -> int:
    return ((v + 0x80000000) & _U32) - 0x80000000


def _flag_names(bits: int) -> str:
    names = [f.name for f in wire.Status if f & bits and f.name]
    return "|".join(names) if names else "none"


def _frame_name(t: int) -> str:
    try:
        return wire.FrameType(t).name
    except ValueError:
        return f"type 0x{t:02x}" if t else "unknown type"


def _drop_name(code: int) -> str:
    try:
        return sil.DropReason(code).name
    except ValueError:
        return f"reason {code}"


def board_for(model: PlantModel, period: float) -> dict[str, int | str]:
    """The SIL board whose INFO figures are ``model``'s (timer, encoder, DAC, ADC, gains).

    Raises ParameterError naming the field of a plant the protocol cannot
    express: a timebase that is not a whole number of Hz in u32, counts per
    knob revolution that are not a u32 rational, DAC or ADC wider than 16
    bits, gains outside i32 µN·m/V; and a period that is not 1 .. timer_hz ticks.
    """
    p = model.params.plant
    errors: list[tuple[str, str]] = []
    tb = p.timebase
    if not (tb == int(tb) and 1 <= tb <= _U32_MAX):
        errors.append(
            ("sim.plant.timebase", f"{tb!r} Hz: the device timer must be a whole number of Hz ≤ 2^32−1")
        )
    ratio = Fraction(p.gear_ratio).limit_denominator(100_000)
    if abs(float(ratio) - p.gear_ratio) > 1e-12 * p.gear_ratio:
        errors.append(
            (
                "sim.plant.gear_ratio",
                f"{p.gear_ratio!r} is not a ratio of integers ≤ 100000 (INFO carries a rational)",
            )
        )
    counts = ratio * p.encoder_counts
    if counts.numerator > _U32_MAX or counts.denominator > _U32_MAX:
        errors.append(("sim.plant.encoder_counts", f"{counts} counts/rev does not fit INFO's u32 rational"))
    if p.dac_bits < 2 or p.dac_bits > 16:
        errors.append(("sim.plant.dac_bits", f"{p.dac_bits}: the protocol carries 2..16-bit DAC codes"))
    if p.adc_bits > 16:
        errors.append(("sim.plant.adc_bits", f"{p.adc_bits}: the protocol carries ADC codes of ≤ 16 bits"))
    fs_uv = round(p.reference_limit * 1e6)
    adc_uv = round(p.adc_range * 1e6)
    tpv = round(model.torque_per_volt() * 1e6)
    tdg = round(model.K_t * 1e6)
    for name, v in (
        ("sim.plant.reference_limit", fs_uv),
        ("sim.plant.adc_range", adc_uv),
        ("sim.plant.amp_gain", tpv),
        ("sim.plant.transducer_gain", tdg),
    ):
        if not -(2**31) <= v < 2**31:
            errors.append((name, f"{v} µ-units do not fit INFO's i32"))
    if errors:
        raise ParameterError(errors)
    period_ticks = round(period * tb)
    if not 1 <= period_ticks <= tb:
        raise ParameterError(
            [("loop.rate", f"{1 / period!r} Hz is not a device period of 1 .. {int(tb)} ticks")]
        )
    return {
        "name": "HB-SIL",
        "timer_hz": int(tb),
        "timer_bits": 32,
        "counts_num": counts.numerator,
        "counts_den": counts.denominator,
        "dac_bits": p.dac_bits,
        "dac_full_scale_uv": fs_uv,
        "adc_bits": p.adc_bits,
        "adc_min_uv": -adc_uv,
        "adc_max_uv": adc_uv,
        "torque_unm_per_v": tpv,
        "transducer_unm_per_v": tdg,
    }


class Emulator:
    """The simulated Haptic Box behind the real firmware core, on a real pty (software-in-the-loop).

    Args:
        pset: the parameter set: its ``[sim]`` table (plant, operator script,
            faults, seed) makes the plant; ``loop.rate`` (Hz) is the device
            period outside streaming.
        link: a path made a symlink to the pty's slave (a stale symlink is
            replaced, any other file refused); removed on :meth:`close`.
        realtime: the device thread of :meth:`start` is paced by the real-time
            clock (sleep then spin, SCHED_FIFO and a CPU pin when permitted).
            With False, :meth:`start` refuses and the caller paces the device
            by calling :meth:`tick` (deterministic).
        truth_file: write the ground truth of every device period there, in
            the public trace format (written by a thread of its own).
        on_event: called with each event's text, from a thread of its own.
        library: a loaded SIL library (default: built and loaded once).
        freeze_gc: freeze and disable the garbage collector while the device
            thread runs (process-wide: for a process that only emulates).
        measure_rtt: after each period's write, the device thread waits (at
            most 0.9 T) for the host's answer and stamps the round trip
            (:meth:`round_trips`), and the device thread's wake-up lateness
            (:meth:`wake_lateness`); the bytes are still applied at the next
            period, as without it. For the bench; the default does not wait.

    Raises ParameterError for a plant INFO cannot express, DeviceError when
    the firmware library, the pty or the link cannot be made.
    """

    def __init__(
        self,
        pset: ParameterSet,
        link: Path | str | None = None,
        *,
        realtime: bool = True,
        truth_file: Path | str | None = None,
        on_event: Callable[[str], None] | None = None,
        library: sil.SilLibrary | None = None,
        freeze_gc: bool = False,
        measure_rtt: bool = False,
    ) -> None:
        self.pset = pset
        self.model = PlantModel(pset.sim)
        self.board: dict[str, int | str] = board_for(self.model, 1.0 / pset.loop.rate)
        self.timer_hz = int(self.board["timer_hz"])
        #: the emulator's own device period, ticks (outside streaming)
        self.period_ticks = round(self.timer_hz / pset.loop.rate)
        self.realtime = realtime
        self.freeze_gc = freeze_gc
        #: stamp the round trip SAMPLE → the host's next bytes (see :meth:`round_trips`)
        self.measure_rtt = measure_rtt
        self._rtt_ns = [0] * (_RTT_RING if measure_rtt else 0)
        self._late_ns = [0] * (_RTT_RING if measure_rtt else 0)  # the device thread's wake lateness
        self._late_n = 0
        self._rtt_n = 0
        self._rtt_timeouts = 0
        self._tx_at = 0  # perf_counter_ns() of the last write of device bytes (measure_rtt)
        self._fw = sil.Firmware(self.board, library=library)
        self.board = dict(self._fw.board)
        self._dac_lsb = self.model.dac_lsb
        self._adc_lsb = self.model.adc_lsb
        self._adc_offset = 1 << (self.model.params.plant.adc_bits - 1)
        self._adc_max = (1 << self.model.params.plant.adc_bits) - 1
        self._state: SimState = self.model.initial_state()
        self._ticks = 0  # device time, timer ticks, unwrapped
        self._command = SimCommand()
        self._lock = threading.Lock()
        self._pending: list[tuple[str, bool, int]] = []
        self._corrupt: list[str] = []
        self._rx_buf = bytearray()
        self._drop_last: dict[tuple[int, int], list[int]] = {}  # (reason, type) -> [t shown, not shown]
        self._cost_tick = [0] * _COST_RING
        self._cost_step = [0] * _COST_RING
        self._rng = random.Random(pset.sim.seed)
        self._events: list[EmulatorEvent] = []
        self._on_event = on_event
        self._event_q: queue.SimpleQueue[str | None] | None = queue.SimpleQueue() if on_event else None
        self._stats = {
            "ticks": 0,
            "late_wakes": 0,
            "max_late_us": 0,
            "bytes_in": 0,
            "bytes_out": 0,
            "line_dropped_bytes": 0,
            "corrupted": 0,
            "events_lost": 0,
        }
        self._stop = threading.Event()
        self._unplug = False
        self._threads: list[threading.Thread] = []
        self._device_thread: threading.Thread | None = None
        self._closed = False
        self._error: BaseException | None = None
        self.clock_report: list[str] = []
        # ground-truth file
        self.truth_file = Path(truth_file) if truth_file is not None else None
        self._rows: list[tuple[int, int, int, int, float, float, float]] = []
        self._truth_out: IO[str] | None = None
        # the pty: slave raw, held open by us, master non-blocking
        self._master = -1
        self._slave = -1
        self.link: Path | None = None
        try:
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave, termios.TCSANOW)  # no echo, no CR/LF translation, 8 bits
            os.set_blocking(self._master, False)
            self.port = os.ttyname(self._slave)
            if link is not None:
                self.link = self._make_link(Path(link))
            if self.truth_file is not None:
                self._truth_out = self._open_truth(self.truth_file)
        except OSError as exc:
            self._close_fds()
            raise DeviceError(f"emulator: cannot set up the pty: {exc}") from exc
        except BaseException:
            self._close_fds()
            raise
        if self._event_q is not None:
            self._spawn(self._dispatch_events, "hbox-emulator-events")
        if self._truth_out is not None:
            self._spawn(self._write_truth, "hbox-emulator-truth")

    # --- set-up ------------------------------------------------------------------
    def _make_link(self, link: Path) -> Path:
        if link.is_symlink():
            pass  # stale (or another emulator's): replaced below, atomically
        elif link.exists():
            raise DeviceError(f"emulator: {link} exists and is not a symlink: refusing to replace it")
        tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(self.port, tmp)
        os.replace(tmp, link)
        return link

    def _open_truth(self, path: Path) -> IO[str]:
        f = open(path, "w", newline="")  # noqa: SIM115 - closed by close()
        p = self.pset.sim
        f.write(f"# {tr.FORMAT_LINE}\n")
        f.write(f"# counts_per_rev={self.model.counts_per_rev!r}\n")
        f.write(f"# timebase_hz={float(self.timer_hz)!r}\n")
        f.write(f"# period={self.period!r}\n")
        f.write("# source=hapticbox emulator (software-in-the-loop: firmware core + simulated plant)\n")
        f.write(f"# script={p.operator.script}\n# seed={p.seed}\n# set_hash={self.pset.hash}\n")
        f.write("# note=while a host streams, t advances by the host's configured period\n")
        f.write("t,count,edge_time,edge_count,theta_true,omega_true,alpha_true\n")
        f.flush()
        return f

    def _spawn(self, target: Callable[[], None], name: str) -> threading.Thread:
        th = threading.Thread(target=target, name=name, daemon=True)
        self._threads.append(th)
        th.start()
        return th

    # --- properties --------------------------------------------------------------
    @property
    def period(self) -> float:
        """The emulator's own device period (outside streaming), s."""
        return self.period_ticks / self.timer_hz

    @property
    def running(self) -> bool:
        """The device thread is running."""
        th = self._device_thread
        return th is not None and th.is_alive()

    @property
    def events(self) -> list[EmulatorEvent]:
        """Every event so far, oldest first (a copy)."""
        with self._lock:
            return list(self._events)

    @property
    def error(self) -> BaseException | None:
        """The exception that ended the device thread, if one did."""
        return self._error

    def counters(self) -> dict[str, int]:
        """The firmware's STATS counters by name (``wire.STATS_COUNTERS``)."""
        with self._lock:
            return self._fw.counters()

    def stats(self) -> dict[str, int]:
        """The emulator's own counters: ticks, late_wakes (device thread woke > 1 period late),
        max_late_us, bytes_in, bytes_out, line_dropped_bytes (the host did not read: pty full),
        corrupted (frames spoilt by :meth:`corrupt`), events_lost (the firmware's event ring)."""
        with self._lock:
            self._stats["events_lost"] = self._fw.events_lost
            return dict(self._stats)

    def tick_costs(self) -> tuple[list[float], list[float]]:
        """The wall time of the last (up to 4096) ticks, µs: the whole :meth:`tick` (lock to lock)
        and its ``plant.step`` alone; the difference is the emulator's own Python work."""
        with self._lock:
            n = min(self._stats["ticks"], _COST_RING)
            return [c * 1e-3 for c in self._cost_tick[:n]], [c * 1e-3 for c in self._cost_step[:n]]

    @property
    def state(self) -> wire.RunState:
        """The firmware's run state."""
        with self._lock:
            return self._fw.state

    @property
    def status(self) -> wire.Status:
        """The firmware's status bits now."""
        with self._lock:
            return self._fw.status

    def truth(self) -> Truth:
        """Ground truth at the knob now (device clock); evaluation only."""
        with self._lock:
            s, ticks = self._state, self._ticks
        return Truth(ticks / self.timer_hz, ticks, s.theta[2], s.omega[2], s.alpha, s)

    # --- faults ------------------------------------------------------------------
    def inject(self, kind: str, active: bool = True, counts: int = 0) -> None:
        """Raise or clear a fault at the next device tick, as ``SimDevice.inject``: encoder-glitch
        (adds ``counts``), stuck-encoder, amp-fault, transducer-disconnect, estop. Thread-safe."""
        if kind != "encoder-glitch" and kind not in plant.FAULT_BITS:
            raise DeviceError(f"unknown fault {kind!r}: one of {', '.join(plant.FAULT_BITS)}")
        with self._lock:
            self._pending.append((kind, active, counts))

    def corrupt(self, mode: str, count: int = 1) -> None:
        """Spoil what the device sends next, ``count`` times, as a bad line would. Thread-safe.

        ``flip`` flips one bit of the next frame, ``truncate`` cuts the next
        frame to half (its delimiter kept), ``drop`` loses the next frame
        whole, ``garbage`` sends 1..40 random bytes and a 0x00 before the
        next frame. The host must drop and count each, never apply it.
        """
        if mode not in CORRUPT_MODES:
            raise DeviceError(f"unknown line corruption {mode!r}: one of {', '.join(CORRUPT_MODES)}")
        if count < 1:
            raise DeviceError(f"corrupt(): count must be ≥ 1, got {count}")
        with self._lock:
            self._corrupt.extend([mode] * count)

    def _apply_pending(self) -> None:
        s = self._state
        for kind, active, counts in self._pending:
            if kind == "encoder-glitch":
                s = plant.with_faults(s, glitch=counts)
                continue
            bit = plant.FAULT_BITS[kind]
            s = plant.with_faults(s, set_bits=bit if active else 0, clear_bits=0 if active else bit)
            if kind in ("amp-fault", "estop"):
                s = replace(s, amp_fault=bool(s.faults & plant.AMP_FAULT), estop=bool(s.faults & plant.ESTOP))
            self._emit(self._ticks, "inject", f"fault {kind} {'raised' if active else 'cleared'} (injected)")
        self._pending.clear()
        self._state = s

    def _spoil(self, out: bytes) -> bytes:
        buf = bytearray(out)
        done: list[str] = []
        while self._corrupt:
            mode = self._corrupt[0]
            if mode == "garbage":
                n = self._rng.randint(1, 40)
                buf[0:0] = bytes(self._rng.randint(1, 255) for _ in range(n)) + b"\0"
            else:
                end = buf.find(0)
                if end < 0:
                    break  # no whole frame in this chunk: the next tick's
                if mode == "flip":
                    i = self._rng.randrange(end)
                    buf[i] ^= 1 << self._rng.randrange(8)  # a flip to 0x00 splits it: still spoilt
                elif mode == "truncate":
                    del buf[max(end // 2, 1) : end]
                else:  # drop
                    del buf[: end + 1]
            done.append(self._corrupt.pop(0))
        if done:
            self._stats["corrupted"] += len(done)
        return bytes(buf)

    # --- the device period ---------------------------------------------------------
    def tick(self) -> None:
        """One device period: host bytes in, plant step, firmware tick, device bytes out.

        Called by the device thread; call it yourself (with ``realtime=False``
        and no :meth:`start`) to pace the device deterministically.
        """
        fw = self._fw
        t_begin = time.perf_counter_ns()
        with self._lock:
            data = self._read_host()
            if self._pending:
                self._apply_pending()
            step = fw.period_ticks if fw.ticking else self.period_ticks
            t_next = self._ticks + step
            was_ticking = fw.ticking
            if data:
                fw.timer = t_next - 1
                fw.feed(data)
            # the amplifier holds the firmware's outputs over this period (zero-order hold)
            cmd = self._command
            dac, en = fw.dac, fw.enable
            if cmd.reference != dac * self._dac_lsb or cmd.enable != en:
                cmd = self._command = SimCommand(dac * self._dac_lsb, en)
            t_step = time.perf_counter_ns()
            s = self._state = plant.step(self._state, cmd, self.model, step / self.timer_hz)
            t_step = time.perf_counter_ns() - t_step
            self._ticks = t_next
            adc = round(s.transducer_v / self._adc_lsb) + self._adc_offset
            fw.set_inputs(
                timer=t_next,
                count=_i32(s.count),
                edge_t=s.edge_ticks if s.edge_ticks >= 0 else 0,
                edge_count=_i32(s.edge_count),
                no_edge=s.edge_ticks < 0,
                adc=0 if adc < 0 else self._adc_max if adc > self._adc_max else adc,
                estop=s.estop,
                amp_fault=s.amp_fault,
            )
            if was_ticking or not fw.ticking:  # START this period: the first SAMPLE one period later
                fw.tick()
            out = fw.drain_tx()
            if self._corrupt:
                out = self._spoil(out)
            if out:
                self._write_host(out)
                if self.measure_rtt:
                    self._tx_at = time.perf_counter_ns()
            for ev in fw.events():
                self._firmware_event(ev)
            if self._truth_out is not None:
                self._rows.append(
                    (t_next, s.count, s.edge_ticks, s.edge_count, s.theta[2], s.omega[2], s.alpha)
                )
            i = self._stats["ticks"] % _COST_RING
            self._stats["ticks"] += 1
            self._cost_step[i] = t_step
            self._cost_tick[i] = time.perf_counter_ns() - t_begin

    def receive(self, min_bytes: int, timeout: float) -> int:
        """Wait up to ``timeout`` s until at least ``min_bytes`` from the host are buffered for the
        next :meth:`tick`; return how many are (for a caller that paces the device itself: a pty
        hands bytes over asynchronously, so a frame just written may not be readable yet)."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                self._rx_buf += self._read_master()
                have = len(self._rx_buf)
                fd = self._master
            left = deadline - time.monotonic()
            if have >= min_bytes or left <= 0 or fd < 0:
                return have
            with contextlib.suppress(OSError, ValueError):
                select.select([fd], [], [], min(left, 0.05))

    def _read_host(self) -> bytes:
        data = self._read_master()
        if self._rx_buf:
            data = bytes(self._rx_buf) + data
            self._rx_buf.clear()
        return data

    def _read_master(self) -> bytes:
        if self._master < 0:
            return b""
        try:
            data = os.read(self._master, 65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            return b""  # EIO: no slave open (cannot happen while we hold ours)
        self._stats["bytes_in"] += len(data)
        return data

    def _write_host(self, out: bytes) -> None:
        if self._master < 0:
            self._stats["line_dropped_bytes"] += len(out)
            return
        view = memoryview(out)
        while view:
            try:
                n = os.write(self._master, view)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            self._stats["bytes_out"] += n
            view = view[n:]
        if view:
            self._stats["line_dropped_bytes"] += len(
                view
            )  # the host is not reading: bytes lost, as on a UART

    # --- events --------------------------------------------------------------------
    def _emit(self, ticks: int, kind: str, what: str, raw: sil.Event | None = None) -> None:
        t = ticks / self.timer_hz
        e = EmulatorEvent(t, kind, f"t={t:.6f} s: {what}", raw)
        self._events.append(e)
        if self._event_q is not None:
            self._event_q.put(e.text)

    def _firmware_event(self, ev: sil.Event) -> None:
        now = self._ticks
        ticks = now - ((now - ev.t) & _U32)
        ms = 1e3 / self.timer_hz
        K = sil.EventKind
        if ev.kind == K.HELLO:
            host = f"{ev.a >> 8}.{ev.a & 0xFF}"
            if ev.code:
                text = f"host connected (HELLO, host protocol {host})"
            else:
                text = (
                    f"HELLO refused: host protocol {host}, device "
                    f"{wire.PROTOCOL_MAJOR}.{wire.PROTOCOL_MINOR} "
                    "(not connected)"
                )
            kind = "hello"
        elif ev.kind == K.CONFIG:
            follow = (
                ""
                if ev.a == self.period_ticks
                else f"; the plant follows it (own period {self.period_ticks})"
            )
            text = (
                f"configured: period {ev.a} ticks ({ev.a * ms:.4g} ms, {self.timer_hz / ev.a:.6g} Hz), "
                f"watchdog {ev.b} ticks ({ev.b * ms:.4g} ms){follow}"
            )
            kind = "config"
        elif ev.kind == K.START:
            text = f"streaming: first sample {ev.a}, period {ev.b} ticks ({ev.b * ms:.4g} ms)"
            kind = "start"
        elif ev.kind == K.STOP:
            text = f"stopped (was {wire.RunState(ev.a).name if ev.a in (0, 1, 2) else ev.a}): outputs safe"
            kind = "stop"
        elif ev.kind == K.ARM:
            text = f"armed: latches cleared (status before {_flag_names(ev.a)})"
            kind = "arm"
        elif ev.kind == K.WATCHDOG:
            wd = self._fw.watchdog_ticks
            t_last = ticks - ev.b
            text = (
                f"watchdog tripped: outputs zeroed {ev.b * ms:.4f} ms after the last valid command "
                f"(at t={t_last / self.timer_hz:.6f} s; watchdog {wd * ms:.4g} ms, "
                f"elapsed {ev.b} ticks); latched until ARM"
            )
            kind = "watchdog"
        elif ev.kind == K.FAULT:
            text = f"fault line latched: outputs zeroed (status {_flag_names(ev.a)}); latched until ARM"
            kind = "fault"
        elif ev.kind == K.DROP:
            why = _drop_name(ev.code)
            key = (ev.code, ev.about)
            last = self._drop_last.get(key)
            if last is not None and ticks - last[0] < self.timer_hz:
                last[1] += 1  # a flood (a latched device rejects every command): one line a second
                return
            more = (
                f"; {last[1]} more like it since t={last[0] / self.timer_hz:.6f} s"
                if last and last[1]
                else ""
            )
            self._drop_last[key] = [ticks, 0]
            seq = f", seq {ev.b}" if ev.about == wire.FrameType.COMMAND else ""
            text = f"frame dropped: {why} ({_frame_name(ev.about)}, {ev.a} bytes{seq}){more}"
            kind = "drop"
        elif ev.kind == K.ERROR:
            rep = wire.ErrorReport(tag=ev.b & 0xFFFF, code=ev.code, about=ev.about & 0xFF, detail=ev.a)
            text = f"sent {rep.describe()}"
            kind = "error"
        else:  # TX_DROP
            text = f"transmit buffer full: a {_frame_name(ev.about)} frame ({ev.a} bytes) dropped"
            kind = "tx-drop"
        self._emit(ticks, kind, text, ev)

    def _dispatch_events(self) -> None:
        q, cb = self._event_q, self._on_event
        if q is None or cb is None:
            return
        while True:
            text = q.get()
            if text is None:
                return
            with contextlib.suppress(Exception):
                cb(text)

    # --- the truth file ------------------------------------------------------------------
    def _write_truth(self) -> None:
        f = self._truth_out
        if f is None:
            return
        tb = float(self.timer_hz)
        while True:
            stopping = self._stop.wait(0.2)
            with self._lock:
                rows, self._rows = self._rows, []
            if rows:
                f.write(
                    "".join(
                        f"{k / tb!r},{c},{'' if e < 0 else repr(e / tb)},{ec},{th!r},{om!r},{al!r}\n"
                        for k, c, e, ec, th, om, al in rows
                    )
                )
                f.flush()
            if stopping:
                return

    # --- running -----------------------------------------------------------------------
    def start(self) -> Self:
        """Start the device thread (paced by the real-time clock). Returns self."""
        if self._closed:
            raise DeviceError("emulator: closed")
        if not self.realtime:
            raise DeviceError("emulator: realtime=False: pace the device by calling tick()")
        if self._device_thread is not None:
            return self
        self._device_thread = self._spawn(self._run, "hbox-emulator-device")
        return self

    def _run(self) -> None:
        # the first CPU: a target's loop pins itself to the last one, and two SCHED_FIFO threads
        # on one CPU would delay each other's ticks
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        clock = RealtimeClock(
            self.period, freeze_gc=self.freeze_gc, cpu=cpus[0] if cpus else None, claim=False
        )  # pinned, not claimed: a device emulator is not a target's loop (a target may hold CPU 0)
        period = self.period
        try:
            clock.start()
            self.clock_report = list(clock.report)
            with self._lock:
                self._emit(self._ticks, "clock", "device thread: " + "; ".join(clock.report))
            while not self._stop.is_set():
                late = clock.wait()
                if late > period:
                    with self._lock:
                        self._stats["late_wakes"] += 1
                self._stats["max_late_us"] = max(self._stats["max_late_us"], int(late * 1e6))
                if self.measure_rtt:
                    self._late_ns[self._late_n % _RTT_RING] = int(late * 1e9)
                    self._late_n += 1
                if self._unplug:
                    self._pull_cable()
                    return
                self.tick()
                if self.measure_rtt:
                    self._stamp_round_trip(period)
                p = (self._fw.period_ticks if self._fw.ticking else self.period_ticks) / self.timer_hz
                if p != period:
                    period = clock.period = p
                    clock.spin = min(200e-6, 0.5 * p)
        except BaseException as exc:  # the device died: say so, the host sees silence
            self._error = exc
            with self._lock:
                self._emit(self._ticks, "error", f"device thread stopped: {exc!r}")
        finally:
            clock.stop()

    def _stamp_round_trip(self, period: float) -> None:
        """Wait (at most 0.9 T) for the host's first bytes after the device's last write and
        stamp the interval: the round trip SAMPLE → COMMAND as the device's UART would see it
        (the host's wake-up, read, tick and write, and the pty both ways). The bytes are kept for
        the next :meth:`tick`, which applies them as before, at the next period."""
        sent, self._tx_at = self._tx_at, 0
        if not sent:
            return
        deadline = sent + int(0.9 * period * 1e9)
        fd = self._master
        while fd >= 0:
            left = (deadline - time.perf_counter_ns()) * 1e-9
            if left <= 0:
                self._rtt_timeouts += 1
                return
            try:
                ready, _, _ = select.select([fd], [], [], left)
            except (OSError, ValueError):
                return
            if ready:
                got = time.perf_counter_ns()
                with self._lock:
                    self._rx_buf += self._read_master()
                self._rtt_ns[self._rtt_n % _RTT_RING] = got - sent
                self._rtt_n += 1
                return

    def round_trips(self) -> tuple[list[float], int]:
        """``measure_rtt``: the last round trips (µs, up to 2^17 of them) from a device write to
        the host's first bytes after it, and how many periods saw no host bytes within 0.9 T
        (a late or missing command)."""
        n = min(self._rtt_n, _RTT_RING)
        return [v * 1e-3 for v in self._rtt_ns[:n]], self._rtt_timeouts

    def wake_lateness(self) -> list[float]:
        """``measure_rtt``: the device thread's last wake-up latenesses (µs, up to 2^17): how
        late after its period boundary the emulated device's timer "interrupt" ran."""
        n, k = min(self._late_n, _RTT_RING), self._late_n % _RTT_RING
        ring = self._late_ns[k:n] + self._late_ns[:k] if self._late_n > _RTT_RING else self._late_ns[:n]
        return [v * 1e-3 for v in ring]  # oldest first

    def _pull_cable(self) -> None:
        with self._lock:
            self._close_fds()
            self._emit(self._ticks, "unplug", "unplugged: the pty is closed")

    def unplug(self) -> None:
        """Pull the cable: the pty is closed at once (the host's port fails), the device stops."""
        th = self._device_thread
        if th is not None and th.is_alive():
            self._unplug = True
            th.join(timeout=30.0)
        if self._master >= 0:
            self._pull_cable()
        self.close()

    def close(self) -> None:
        """Stop the device thread, close the pty (the host sees the port vanish), remove the link,
        finish the truth file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        th = self._device_thread
        if th is not None:
            th.join(timeout=30.0)
        with self._lock:
            self._close_fds()
            for (code, about), (t_shown, hidden) in self._drop_last.items():
                if hidden:
                    why = _drop_name(code)
                    self._emit(
                        self._ticks,
                        "drop",
                        f"{hidden} more frames dropped: {why} ({_frame_name(about)}) "
                        f"since t={t_shown / self.timer_hz:.6f} s",
                    )
            self._drop_last.clear()
        if self._event_q is not None:
            self._event_q.put(None)
        for other in self._threads:
            if other is not th:
                other.join(timeout=30.0)
        if self._truth_out is not None:
            self._truth_out.close()
            self._truth_out = None

    def _close_fds(self) -> None:
        for name in ("_master", "_slave"):
            fd = getattr(self, name)
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
                setattr(self, name, -1)
        link = self.link
        if link is not None:
            with contextlib.suppress(OSError):
                if link.is_symlink() and os.readlink(link) == self.port:
                    link.unlink()
            self.link = None

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


__all__ = ["CORRUPT_MODES", "Emulator", "EmulatorEvent", "Truth", "board_for"]
