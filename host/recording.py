"""Telemetry recordings: HDF5 files written in SWMR mode, readable after the writer was killed.

Layout of a recording (format ``hapticbox recording v1``)::

    /seq                int64 (n,)      sequence number of every stored sample
    /channels/<name>    float64 (n,)    one resizable dataset per channel, attr ``unit``
    /gaps               int64 (g, 4)    index, expected_seq, got_seq, lost  (one row per gap)
    attrs on /          format, device_id, params_toml, params_hash, params_name, revision,
                        loop_rate, telemetry_rate, zenoh_config, versions, created, ...
    attrs on /          (set by a clean close only) complete, samples, lost, n_gaps, closed

A gap is recorded whenever a batch (or a sample inside one) does not carry the
sequence number that follows the last one stored: ``lost = got_seq −
expected_seq`` samples never reached the file. A negative ``lost`` is a
sequence reset (the target restarted); it is listed too, never hidden.

The writer uses HDF5's single-writer/multiple-reader mode (``libver="latest"``
with ``swmr_mode = True``) and flushes all datasets at least every
``flush_interval`` (100 ms): by an ``append`` that finds the interval passed,
and by a background flusher for data left waiting when appends stop. A file
whose writer was killed (even with SIGKILL) opens in :func:`load` with every
sample up to the last flush; the clean-close attributes are then missing and
:attr:`Recording.complete` is ``False``.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
import platform
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from types import TracebackType
from typing import Any, Final

import h5py
import numpy as np
import numpy.typing as npt
from hapticbox.common import __version__
from hapticbox.common import constants as C
from hapticbox.common.errors import RecordingError
from hapticbox.common.params import ParameterSet
from hapticbox.common.trace import Trace

FORMAT: Final = "hapticbox recording v1"
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: units of the loop's telemetry channels (see target.loop.telemetry.CHANNELS).
UNITS: Final[Mapping[str, str]] = {
    "seq": "1",
    "t": "s",
    "count": "counts",
    "edge_ticks": "ticks",
    "position": "rad",
    "velocity": "rad/s",
    "acceleration": "rad/s²",
    "tau_ref": "N·m",
    "tau_cmd": "N·m",
    "tau_out": "N·m",
    "volts": "V",
    "tau_meas_raw": "N·m",
    "tau_meas": "N·m",
    "theta_ref": "rad",
    "mode": "code",
    "safety_state": "code",
    "fault": "code",
    "lateness": "s",
    "body": "s",
    "pc_energy": "J",
    "pc_damping": "N·m·s/rad",
    "revision": "1",
    "theta_true": "rad",
    "omega_true": "rad/s",
    "alpha_true": "rad/s²",
    "theta_monitor": "rad",
    "monitor_count": "counts",
}

GAP_COLUMNS: Final = ("index", "expected_seq", "got_seq", "lost")


def software_versions() -> dict[str, str]:
    """Versions of the software that wrote a file (zenoh only if installed)."""
    out = {
        "hapticbox": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "h5py": h5py.version.version,
        "hdf5": h5py.version.hdf5_version,
    }
    try:
        out["zenoh"] = metadata.version("eclipse-zenoh")
    except metadata.PackageNotFoundError:
        out["zenoh"] = "not installed"
    return out


@dataclass(frozen=True)
class RunInfo:
    """What a recording says about its run (stored as root attributes).

    ``loop_rate`` is the target's tick rate and ``telemetry_rate`` the rate of
    the samples in the file (lower if the publisher decimates), both Hz.
    ``zenoh_config`` is the caller's Zenoh configuration text (JSON5), empty
    for an in-process source. ``extra`` adds scalar attributes of its own.
    """

    device_id: str = ""
    params_toml: str = ""
    params_hash: str = ""
    params_name: str = ""
    revision: int = 0
    loop_rate: float = math.nan
    telemetry_rate: float = math.nan
    zenoh_config: str = ""
    extra: Mapping[str, str | float | int | bool] = field(default_factory=dict)

    @classmethod
    def from_params(
        cls,
        pset: ParameterSet,
        *,
        device_id: str = "",
        revision: int = 1,
        telemetry_rate: float | None = None,
        zenoh_config: str = "",
        extra: Mapping[str, str | float | int | bool] | None = None,
    ) -> RunInfo:
        return cls(
            device_id=device_id,
            params_toml=pset.to_toml(),
            params_hash=pset.hash,
            params_name=pset.name,
            revision=revision,
            loop_rate=pset.loop.rate,
            telemetry_rate=pset.loop.rate if telemetry_rate is None else telemetry_rate,
            zenoh_config=zenoh_config,
            extra=dict(extra or {}),
        )

    def attrs(self) -> dict[str, str | float | int | bool]:
        a: dict[str, str | float | int | bool] = {
            "format": FORMAT,
            "device_id": self.device_id,
            "params_toml": self.params_toml,
            "params_hash": self.params_hash,
            "params_name": self.params_name,
            "revision": int(self.revision),
            "loop_rate": float(self.loop_rate),
            "telemetry_rate": float(self.telemetry_rate),
            "zenoh_config": self.zenoh_config,
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        }
        for name, version in software_versions().items():
            a[f"version_{name}"] = version
        for k, v in self.extra.items():
            if k in a:
                raise RecordingError(f"extra attribute {k!r} would replace a standard one")
            a[k] = v
        return a


class Recorder:
    """Appends telemetry to a new HDF5 file in SWMR mode (one writer, any number of readers).

    ``channels`` names the float64 channels, in order (a ``"seq"`` among them
    is dropped: the sequence has its own dataset). Feed it with
    :meth:`append` (first seq + a column mapping, or a seq array),
    :meth:`append_rows` (a ring drain) or :meth:`append_batch` (a
    :class:`~hapticbox.common.messages.TelemetryBatch`). Thread-safe.
    """

    def __init__(
        self,
        path: str | Path,
        channels: Sequence[str],
        info: RunInfo | None = None,
        *,
        flush_interval: float = 0.1,
        chunk: int = 4096,
        background_flush: bool = True,
    ) -> None:
        names = [c for c in channels if c != "seq"]
        if len(set(names)) != len(names):
            raise RecordingError(f"duplicate channel names in {list(channels)}")
        if not names:
            raise RecordingError("a recording needs at least one channel")
        self.path = Path(path)
        self.channels: tuple[str, ...] = tuple(names)
        self.flush_interval = flush_interval
        self.info = info if info is not None else RunInfo()
        self.n = 0
        self.lost = 0
        self.n_gaps = 0
        self._next_seq: int | None = None
        self._lock = threading.Lock()
        self._dirty = False
        self._last_flush = time.monotonic()
        self._closed = False
        try:
            self._file = h5py.File(self.path, "w", libver="latest")
        except OSError as e:
            raise RecordingError(f"cannot create {str(self.path)!r}: {e}") from None
        f = self._file
        for k, v in self.info.attrs().items():
            f.attrs[k] = v
        f.attrs["channels"] = ",".join(self.channels)
        f.attrs["gap_columns"] = ",".join(GAP_COLUMNS)
        self._seq = f.create_dataset("seq", shape=(0,), maxshape=(None,), dtype="i8", chunks=(chunk,))
        grp = f.create_group("channels")
        self._ds: list[Any] = []
        for name in self.channels:
            ds = grp.create_dataset(name, shape=(0,), maxshape=(None,), dtype="f8", chunks=(chunk,))
            ds.attrs["unit"] = UNITS.get(name, "")
            self._ds.append(ds)
        self._gaps = f.create_dataset("gaps", shape=(0, 4), maxshape=(None, 4), dtype="i8", chunks=(256, 4))
        f.swmr_mode = True
        f.flush()
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        if background_flush:
            self._flusher = threading.Thread(target=self._flush_loop, name="recorder-flush", daemon=True)
            self._flusher.start()

    # --- appending ---------------------------------------------------------------
    def append(self, seq: int | npt.ArrayLike, columns: Mapping[str, npt.ArrayLike]) -> int:
        """Store ``n`` samples; ``seq`` is the first one's number or an array of ``n``.

        Every channel of the recording must be present with ``n`` values
        (others are ignored). Returns the number of samples stored.
        """
        cols: list[FloatArray] = []
        n: int | None = None
        for name in self.channels:
            if name not in columns:
                raise RecordingError(f"batch lacks channel {name!r}")
            col = np.asarray(columns[name], dtype=np.float64).reshape(-1)
            if n is None:
                n = len(col)
            elif len(col) != n:
                raise RecordingError(f"channel {name!r} has {len(col)} samples, expected {n}")
            cols.append(col)
        assert n is not None
        if np.ndim(seq) == 0:
            seqs = np.arange(n, dtype=np.int64) + int(seq)  # type: ignore[arg-type]
        else:
            seqs = np.asarray(seq, dtype=np.int64).reshape(-1)
            if len(seqs) != n:
                raise RecordingError(f"seq has {len(seqs)} values, channels have {n}")
        return self._write(seqs, cols)

    def append_rows(self, first_seq: int, rows: FloatArray, row_channels: Sequence[str]) -> int:
        """Store rows of a ring drain (``rows[:, i]`` is ``row_channels[i]``)."""
        if rows.ndim != 2 or rows.shape[1] != len(row_channels):
            raise RecordingError(f"rows of shape {rows.shape} do not match {len(row_channels)} channels")
        index = {name: i for i, name in enumerate(row_channels)}
        return self.append(first_seq, {name: rows[:, index[name]] for name in self.channels if name in index})

    def append_batch(self, batch: Any) -> int:
        """Store a :class:`~hapticbox.common.messages.TelemetryBatch` (``seq``, ``channels``)."""
        return self.append(int(batch.seq), batch.channels)

    def _write(self, seqs: IntArray, cols: list[FloatArray]) -> int:
        n = len(seqs)
        with self._lock:
            if self._closed:
                raise RecordingError(f"{self.path} is closed")
            if n == 0:
                return 0
            self._record_gaps(seqs)
            end = self.n + n
            self._seq.resize((end,))
            self._seq[self.n : end] = seqs
            for ds, col in zip(self._ds, cols, strict=True):
                ds.resize((end,))
                ds[self.n : end] = col
            self.n = end
            self._next_seq = int(seqs[-1]) + 1
            self._dirty = True
            if time.monotonic() - self._last_flush >= self.flush_interval:
                self._flush_locked()
        return n

    def _record_gaps(self, seqs: IntArray) -> None:
        rows: list[tuple[int, int, int, int]] = []
        if self._next_seq is not None and int(seqs[0]) != self._next_seq:
            rows.append((self.n, self._next_seq, int(seqs[0]), int(seqs[0]) - self._next_seq))
        if len(seqs) > 1:
            d = np.diff(seqs)
            for i in np.flatnonzero(d != 1):
                expected = int(seqs[i]) + 1
                got = int(seqs[i + 1])
                rows.append((self.n + int(i) + 1, expected, got, got - expected))
        if rows:
            g = self._gaps
            k = g.shape[0]
            g.resize((k + len(rows), 4))
            g[k:] = np.asarray(rows, dtype=np.int64)
            self.n_gaps += len(rows)
            self.lost += sum(r[3] for r in rows if r[3] > 0)

    # --- flushing and closing ------------------------------------------------------
    def flush(self) -> None:
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def _flush_locked(self) -> None:
        self._file.flush()
        self._dirty = False
        self._last_flush = time.monotonic()

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_interval / 2):
            with self._lock:
                if self._closed:
                    return
                if self._dirty and time.monotonic() - self._last_flush >= self.flush_interval:
                    self._flush_locked()

    def close(self) -> None:
        """Flush, close, then mark the file complete (summary attributes)."""
        with self._lock:
            if self._closed:
                return
            self._flush_locked()
            self._closed = True
            self._file.close()
        self._stop.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=1.0)
        # attributes cannot be created in SWMR mode: reopen without it to add the summary
        with h5py.File(self.path, "r+", libver="latest") as f:
            f.attrs["complete"] = True
            f.attrs["samples"] = self.n
            f.attrs["lost"] = self.lost
            f.attrs["n_gaps"] = self.n_gaps
            f.attrs["closed"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


# --------------------------------------------------------------------------- reading
@dataclass
class Recording:
    """A recording in memory: ``seq``, ``channels[name]``, root ``attrs`` and the ``gaps`` table."""

    path: Path
    seq: IntArray
    channels: dict[str, FloatArray]
    attrs: dict[str, Any]
    gaps: IntArray  # (g, 4): index, expected_seq, got_seq, lost
    units: dict[str, str]

    @property
    def n(self) -> int:
        return len(self.seq)

    @property
    def lost(self) -> int:
        """Samples lost in forward sequence jumps."""
        return int(self.gaps[:, 3][self.gaps[:, 3] > 0].sum()) if len(self.gaps) else 0

    @property
    def complete(self) -> bool:
        """True if the writer closed the file (False: it was killed or is still writing)."""
        return bool(self.attrs.get("complete", False))

    @property
    def params(self) -> ParameterSet | None:
        """The parameter set the run started with, if the file carries one."""
        text = self.attrs.get("params_toml", "")
        return ParameterSet.from_toml(text) if text else None

    @property
    def title(self) -> str:
        """``file — set name (hash prefix)`` for figure titles."""
        name = self.attrs.get("params_name", "") or "unnamed set"
        h = str(self.attrs.get("params_hash", ""))[:8] or "no hash"
        return f"{self.path.name} — {name} ({h})"

    def has(self, name: str) -> bool:
        c = self.channels.get(name)
        return c is not None and bool(np.isfinite(c).any())


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.generic):
        return v.item()
    return v


def load(path: str | Path) -> Recording:
    """Read a recording, complete or cut short (writer killed): everything up to its last flush."""
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{str(p)!r} does not exist")
    try:
        f = h5py.File(p, "r", libver="latest", swmr=True, locking=False)
    except OSError as e:
        raise RecordingError(f"{str(p)!r} is not a readable HDF5 recording: {e}") from None
    with f:
        attrs = {k: _attr(v) for k, v in f.attrs.items()}
        if attrs.get("format") != FORMAT:
            raise RecordingError(f"{str(p)!r} is not a {FORMAT!r} file (format={attrs.get('format')!r})")
        try:
            seq_ds = f["seq"]
            grp = f["channels"]
            gaps_ds = f["gaps"]
        except KeyError as e:
            raise RecordingError(f"{str(p)!r} lacks a dataset: {e}") from None
        names = [c for c in str(attrs.get("channels", "")).split(",") if c] or list(grp.keys())
        for ds in (seq_ds, gaps_ds, *(grp[n] for n in names if n in grp)):
            ds.refresh()
        # after a kill, datasets may have been flushed to different lengths: keep the common part
        n = min([seq_ds.shape[0], *(grp[n].shape[0] for n in names if n in grp)])
        seq = np.asarray(seq_ds[:n], dtype=np.int64)
        channels = {name: np.asarray(grp[name][:n], dtype=np.float64) for name in names if name in grp}
        units = {name: str(_attr(grp[name].attrs.get("unit", ""))) for name in channels}
        gaps = np.asarray(gaps_ds[:], dtype=np.int64).reshape(-1, 4)
        gaps = gaps[gaps[:, 0] < max(n, 1)] if n else gaps[:0]
    return Recording(p, seq, channels, attrs, gaps, units)


def export_csv(recording_path: str | Path, out_csv: str | Path) -> Path:
    """Write a recording as CSV: ``#`` header comments (attributes, gaps), header row, one row a sample.

    NaN is written as an empty field, as in the public trace format.
    """
    rec = load(recording_path)
    out = Path(out_csv)
    keys = (
        "format",
        "device_id",
        "params_name",
        "params_hash",
        "revision",
        "loop_rate",
        "telemetry_rate",
        "created",
        "complete",
    )
    try:
        fh = out.open("w", newline="", encoding="utf-8")
    except OSError as e:
        raise RecordingError(f"cannot write {str(out)!r}: {e}") from None
    with fh:
        fh.write("# hapticbox recording csv v1\n")
        fh.write(f"# source={rec.path.name}\n")
        for k in keys:
            fh.write(f"# {k}={rec.attrs.get(k, '')}\n")
        for k, v in sorted(rec.attrs.items()):
            if k.startswith("version_"):
                fh.write(f"# {k}={v}\n")
        fh.write(f"# samples={rec.n}\n# lost={rec.lost}\n# gaps={len(rec.gaps)}\n")
        for index, expected, got, lost in rec.gaps.tolist():
            fh.write(f"# gap index={index} expected_seq={expected} got_seq={got} lost={lost}\n")
        names = list(rec.channels)
        for n in names:
            if rec.units.get(n):
                fh.write(f"# unit.{n}={rec.units[n]}\n")
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["seq", *(f"{n}" for n in names)])
        cols = [rec.channels[n].tolist() for n in names]
        for i, s in enumerate(rec.seq.tolist()):
            w.writerow([s, *("" if math.isnan(c[i]) else repr(c[i]) for c in cols)])
    return out


def to_trace(rec: Recording, counts_per_rev: float | None = None, timebase_hz: float | None = None) -> Trace:
    """A recording as a trace in the public format, for ``hbox estimate`` and the bench.

    ``t``, ``count``; ``edge_time`` = ``edge_ticks``/``timebase_hz`` (s, NaN before
    the first edge) with ``edge_count`` = ``count`` (the count just after the latest
    edge is the count at the read: no edge came after it); the truth columns when the
    recording has them (simulator). The encoder's resolution and the counter's
    timebase: as given; else, for a simulator run (truth columns), the simulated
    plant's from the set stored in the file; else the Haptic Box's. A recording with
    sequence gaps is refused (an estimator replay would see missing ticks).
    """
    if len(rec.gaps):
        raise RecordingError(
            f"{rec.path.name}: {len(rec.gaps)} sequence gap(s), {rec.lost} sample(s) lost: "
            "a trace must have every tick"
        )
    if rec.n < 2:
        raise RecordingError(f"{rec.path.name}: {rec.n} sample(s): a trace needs at least two")
    for name in ("t", "count"):
        if name not in rec.channels:
            raise RecordingError(f"{rec.path.name}: no {name!r} channel: cannot make a trace")
    if (
        (counts_per_rev is None or timebase_hz is None)
        and rec.has("theta_true")
        and rec.attrs.get("params_toml")
    ):
        plant = ParameterSet.from_toml(str(rec.attrs["params_toml"])).sim.plant
        counts_per_rev = plant.encoder_counts * plant.gear_ratio if counts_per_rev is None else counts_per_rev
        timebase_hz = plant.timebase if timebase_hz is None else timebase_hz
    counts_per_rev = C.ENCODER_COUNTS_PER_REV if counts_per_rev is None else counts_per_rev
    timebase_hz = C.COUNTER_TIMEBASE_HZ if timebase_hz is None else timebase_hz
    t = rec.channels["t"].astype(np.float64)
    count = rec.channels["count"].astype(np.int64)
    edge_time = edge_count = None
    if "edge_ticks" in rec.channels:
        ticks = rec.channels["edge_ticks"]
        edge_time = np.where(ticks >= 0, ticks / timebase_hz, math.nan)
        edge_count = count.copy()
    rate = float(rec.attrs.get("loop_rate", math.nan))
    period = 1.0 / rate if math.isfinite(rate) and rate > 0 else float(np.median(np.diff(t)))

    def truth(name: str) -> FloatArray | None:
        return rec.channels[name].astype(np.float64) if rec.has(name) else None

    return Trace(
        t=t,
        count=count,
        counts_per_rev=counts_per_rev,
        timebase_hz=timebase_hz,
        period=period,
        edge_time=edge_time,
        edge_count=edge_count,
        theta_true=truth("theta_true"),
        omega_true=truth("omega_true"),
        alpha_true=truth("alpha_true"),
        meta={
            "source": f"hapticbox recording {rec.path.name}",
            "device_id": str(rec.attrs.get("device_id", "")),
            "set_hash": str(rec.attrs.get("params_hash", "")),
        },
    )
