"""Telemetry recordings: HDF5 files written in SWMR mode, readable after the writer was killed.

Layout of a recording (format ``hapticbox recording v1``)::

    /seq                int64 (n,)      sequence number of every stored sample
    /channels/<name>    float64 (n,)    one resizable dataset per channel, attr ``unit``
    /gaps               int64 (g, 4)    index, expected_seq, got_seq, lost  (one row per gap)
    attrs on /          format, device_id, params_toml, params_hash, params_name, revision,
                        loop_rate, telemetry_rate, zenoh_config, versions, created, ...
    attrs on /          (set by a clean close only) complete, samples, lost, n_gaps, closed,
                        params_toml_r<N> | params_unknown_r<N> (every later revision's set)

A recording of several targets (``hbox record LEADER FOLLOWER``: a teleoperation's two
sides) has :data:`GROUPS_FORMAT` and ``groups`` (the ids, in order) on its root, and under
``/<id>`` exactly the layout above, once per target, plus :data:`HOST_TIME_OFFSET` on each
group (a clean close writes it). :func:`load` reads one target of it (``group=``),
:func:`load_groups` all of them.

**Every parameter set in force** (a deploy or a live ``hbox set`` during the recording makes a
new revision): the set at the start is ``params_toml``; the set of each later revision is
``params_toml_r<N>`` (or ``params_unknown_r<N>``, why it could not be fetched), as
:meth:`Recorded.save <hapticbox.host.recorded.Recorded.save>` writes it. HDF5 creates no
attribute in SWMR mode, so these are written at a clean close (:meth:`Recorder.add_set`): a
recording whose writer was killed holds the first set only.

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

Every dataset carries HDF5's Fletcher-32 checksum on each chunk (no
measurable cost: 25 channels × 10^5 samples write in the same 2 s with or
without it), so a damaged chunk of samples is detected instead of read as
numbers; HDF5 checksums its metadata (superblock, object headers, chunk
indexes) by itself.

**A write that fails** (a full disk, ``ENOSPC``; a file-size limit,
``EFBIG``) stops the recorder: :meth:`Recorder.append` raises a
:class:`RecordingError` naming the file, the reason and how many samples
are safe (those of the last successful flush), every later append raises it
again, the background flusher stops, and :meth:`Recorder.close` closes the
file without the summary attributes (a writer that cannot write cannot mark
it complete). The file then reads like one whose writer was killed: every
sample up to that flush (``ENOSPC`` measured on a 1 MiB tmpfs, ``EFBIG``
under ``RLIMIT_FSIZE``; see ``tests/host/test_recording.py``).

**Damaged files** (cut short by a copy, a crash or a full disk; bytes
changed) never hang :func:`load` and never give a traceback: it either
reads the whole file or raises a one-line :class:`RecordingError` naming
the file and the damage; ``load(path, salvage=True)`` (``hbox export
--salvage``) reads the longest prefix of samples that is intact.

*Why h5py used to hang on them* (found with ``strace``: a ``pread`` that
returns 0 bytes, then ``clock_nanosleep`` of 1, 2, 4, … ns, past 4 s after
33 tries and still doubling). A file opened in SWMR-read mode, as a
recording must be to read one still being written or left by a killed
writer, makes HDF5 retry every metadata read whose checksum fails, because
a concurrent writer may be half-way through rewriting it: 100 attempts by
default (``H5Pset_metadata_read_attempts``), with a wait that doubles
after each. A truncated or corrupted file fails its checksums on every
attempt, and the 100 doubling waits add up to centuries. File locking is
not involved (:func:`load` already passed ``locking=False`` when it hung),
nor is a looping B-tree (every metadata block is checksummed,
so a damaged one fails before it is followed). So :func:`load` opens
files with :data:`READ_ATTEMPTS` attempts (waits that add up to
microseconds), set through the HDF5 library h5py itself loaded (h5py does
not expose the call). Two more things make a cut-short file safe to read:
SWMR-read mode skips HDF5's own "truncated file" check (the superblock's
end-of-file address against the file's size), and reads past the end of
the file return zeros, so chunks of samples that were cut off would read as
zeros without an error. :func:`load` therefore compares the file's size
with the superblock's end-of-file address itself (to name the damage), and
checks that every chunk it reads lies inside the file (to refuse or cut
off what is not there). A killed writer leaves the end-of-file address
equal to the file's size (measured over 20 kills at random moments).
"""

from __future__ import annotations

import contextlib
import csv
import ctypes
import datetime as _dt
import math
import os
import platform
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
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
from hapticbox.common.telemetry import UNITS as TELEMETRY_UNITS
from hapticbox.common.trace import MONITOR_UNITS, Trace, output

FORMAT: Final = "hapticbox recording v1"
#: the root's format in a recording of several targets (a group per target, each laid out as FORMAT)
GROUPS_FORMAT: Final = "hapticbox recording groups v1"
#: a group's attribute in a recording of several targets: host clock − the target's device time, s
#: (the least arrival time − last sample's ``t`` over its batches), so that ``t + offset`` puts
#: the targets' samples on one time base, to within the lowest publication latency
HOST_TIME_OFFSET: Final = "host_time_offset"
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: unit of every channel a recording knows: the loop's telemetry channels (the wire schema,
#: :data:`hapticbox.common.telemetry.UNITS`) and the monitor encoder's (:data:`MONITOR_UNITS` of
#: the trace format); any other channel is stored with an empty ``unit``
UNITS: Final[Mapping[str, str]] = {**TELEMETRY_UNITS, **MONITOR_UNITS}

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


class _Stream:
    """One target's samples in a recording: ``seq``, ``channels/<name>`` and ``gaps`` under one
    node of the file (the root of a one-target recording, a group of a teleoperation one), with
    the node's run attributes and its counts. Written only with the recorder's lock held."""

    def __init__(self, node: Any, channels: tuple[str, ...], info: RunInfo, chunk: int) -> None:
        for k, v in info.attrs().items():
            node.attrs[k] = v
        node.attrs["channels"] = ",".join(channels)
        node.attrs["gap_columns"] = ",".join(GAP_COLUMNS)
        self.node = node
        self.channels = channels
        self.n = 0
        self.lost = 0
        self.n_gaps = 0
        self.next_seq: int | None = None
        self.seq = node.create_dataset(
            "seq", shape=(0,), maxshape=(None,), dtype="i8", chunks=(chunk,), fletcher32=True
        )
        grp = node.create_group("channels")
        self.ds: list[Any] = []
        for name in channels:
            ds = grp.create_dataset(
                name, shape=(0,), maxshape=(None,), dtype="f8", chunks=(chunk,), fletcher32=True
            )
            ds.attrs["unit"] = UNITS.get(name, "")
            self.ds.append(ds)
        self.gaps = node.create_dataset(
            "gaps", shape=(0, 4), maxshape=(None, 4), dtype="i8", chunks=(256, 4), fletcher32=True
        )
        #: attributes written at a clean close (SWMR mode creates none): later sets, clock offset
        self.pending: dict[str, str | float | int | bool] = {}

    def columns(
        self, seq: int | npt.ArrayLike, columns: Mapping[str, npt.ArrayLike]
    ) -> tuple[IntArray, list[FloatArray]]:
        """The sequence numbers and this stream's columns of a batch, checked."""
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
        n = 0 if n is None else n
        if np.ndim(seq) == 0:
            seqs = np.arange(n, dtype=np.int64) + int(seq)  # type: ignore[arg-type]
        else:
            seqs = np.asarray(seq, dtype=np.int64).reshape(-1)
            if len(seqs) != n:
                raise RecordingError(f"seq has {len(seqs)} values, channels have {n}")
        return seqs, cols

    def write(self, seqs: IntArray, cols: list[FloatArray]) -> None:
        """Append (h5py's errors pass through: the recorder turns them into its failure)."""
        self.record_gaps(seqs)
        end = self.n + len(seqs)
        self.seq.resize((end,))
        self.seq[self.n : end] = seqs
        for ds, col in zip(self.ds, cols, strict=True):
            ds.resize((end,))
            ds[self.n : end] = col
        self.n = end
        self.next_seq = int(seqs[-1]) + 1

    def record_gaps(self, seqs: IntArray) -> None:
        rows: list[tuple[int, int, int, int]] = []
        if self.next_seq is not None and int(seqs[0]) != self.next_seq:
            rows.append((self.n, self.next_seq, int(seqs[0]), int(seqs[0]) - self.next_seq))
        if len(seqs) > 1:
            d = np.diff(seqs)
            for i in np.flatnonzero(d != 1):
                expected = int(seqs[i]) + 1
                got = int(seqs[i + 1])
                rows.append((self.n + int(i) + 1, expected, got, got - expected))
        if rows:
            g = self.gaps
            k = g.shape[0]
            g.resize((k + len(rows), 4))
            g[k:] = np.asarray(rows, dtype=np.int64)
            self.n_gaps += len(rows)
            self.lost += sum(r[3] for r in rows if r[3] > 0)

    def summary(self) -> dict[str, str | float | int | bool]:
        """The clean-close attributes of this stream's node, and what was pending for it."""
        return {
            **self.pending,
            "complete": True,
            "samples": self.n,
            "lost": self.lost,
            "n_gaps": self.n_gaps,
            "closed": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        }


class Recorder:
    """Appends telemetry to a new HDF5 file in SWMR mode (one writer, any number of readers).

    ``channels`` names the float64 channels, in order (a ``"seq"`` among them
    is dropped: the sequence has its own dataset). Feed it with
    :meth:`append` (first seq + a column mapping, or a seq array),
    :meth:`append_rows` (a ring drain) or :meth:`append_batch` (a
    :class:`~hapticbox.common.messages.TelemetryBatch`). Thread-safe.

    ``groups`` (target id → its :class:`RunInfo`) makes a recording of several targets (a
    teleoperation's leader and follower): the root then carries :data:`GROUPS_FORMAT` and the
    ``groups`` attribute (the ids, in order), and each group ``/<id>`` is laid out exactly as the
    root of a one-target recording (``info`` is then ignored); appends name their ``group``.
    :meth:`add_set` and :meth:`add_attrs` keep attributes for a node until a clean close (SWMR
    mode creates no attribute): a recording whose writer was killed holds its first set only.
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
        groups: Mapping[str, RunInfo] | None = None,
    ) -> None:
        names = [c for c in channels if c != "seq"]
        if len(set(names)) != len(names):
            raise RecordingError(f"duplicate channel names in {list(channels)}")
        if not names:
            raise RecordingError("a recording needs at least one channel")
        if groups is not None:
            for g in groups:
                if not g or "/" in g or g.startswith("."):
                    raise RecordingError(f"group {g!r}: must be a non-empty name without '/' (a target id)")
            if not groups:
                raise RecordingError("groups: a recording of targets needs at least one")
        self.path = Path(path)
        self.channels: tuple[str, ...] = tuple(names)
        self.flush_interval = flush_interval
        self.info = info if info is not None else RunInfo()
        self.groups: tuple[str, ...] = tuple(groups or ())
        self._lock = threading.Lock()
        self._dirty = False
        self._last_flush = time.monotonic()
        self._closed = False
        self._stop = threading.Event()
        #: samples that were in the file at its last successful flush (all groups)
        self.flushed = 0
        #: the write error that stopped the recorder (None while it writes)
        self.failure: RecordingError | None = None
        try:
            self._file = h5py.File(self.path, "w", libver="latest")
        except OSError as e:
            raise RecordingError(f"cannot create {str(self.path)!r}: {_reason(e)}") from None
        f = self._file
        self._streams: dict[str, _Stream] = {}
        try:
            if groups is None:
                self._streams[""] = _Stream(f, self.channels, self.info, chunk)
            else:
                f.attrs["format"] = GROUPS_FORMAT
                f.attrs["groups"] = ",".join(self.groups)
                f.attrs["created"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
                for g, g_info in groups.items():
                    self._streams[g] = _Stream(f.create_group(g), self.channels, g_info, chunk)
            f.swmr_mode = True
            f.flush()
        except _H5_ERRORS as e:
            with contextlib.suppress(*_H5_ERRORS):
                f.close()
            raise RecordingError(f"cannot create {str(self.path)!r}: {_reason(e)}") from None
        self._flusher: threading.Thread | None = None
        if background_flush:
            self._flusher = threading.Thread(target=self._flush_loop, name="recorder-flush", daemon=True)
            self._flusher.start()

    # --- counts ------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Samples stored (all groups)."""
        return sum(s.n for s in self._streams.values())

    @property
    def lost(self) -> int:
        """Samples lost in forward sequence jumps (all groups)."""
        return sum(s.lost for s in self._streams.values())

    @property
    def n_gaps(self) -> int:
        """Sequence gaps (all groups)."""
        return sum(s.n_gaps for s in self._streams.values())

    def counts(self, group: str = "") -> tuple[int, int, int]:
        """(samples, lost, gaps) of one group ("" the root of a one-target recording)."""
        s = self._stream(group)
        return s.n, s.lost, s.n_gaps

    def _stream(self, group: str) -> _Stream:
        try:
            return self._streams[group]
        except KeyError:
            have = ", ".join(repr(g) for g in self._streams)
            raise RecordingError(f"{self.path} has no group {group!r} (it has {have})") from None

    # --- appending ---------------------------------------------------------------
    def append(
        self, seq: int | npt.ArrayLike, columns: Mapping[str, npt.ArrayLike], *, group: str = ""
    ) -> int:
        """Store ``n`` samples; ``seq`` is the first one's number or an array of ``n``.

        Every channel of the recording must be present with ``n`` values
        (others are ignored). Returns the number of samples stored.
        """
        stream = self._stream(group)
        seqs, cols = stream.columns(seq, columns)
        return self._write(stream, seqs, cols)

    def append_rows(self, first_seq: int, rows: FloatArray, row_channels: Sequence[str]) -> int:
        """Store rows of a ring drain (``rows[:, i]`` is ``row_channels[i]``)."""
        if rows.ndim != 2 or rows.shape[1] != len(row_channels):
            raise RecordingError(f"rows of shape {rows.shape} do not match {len(row_channels)} channels")
        index = {name: i for i, name in enumerate(row_channels)}
        return self.append(first_seq, {name: rows[:, index[name]] for name in self.channels if name in index})

    def append_batch(self, batch: Any, *, group: str = "") -> int:
        """Store a :class:`~hapticbox.common.messages.TelemetryBatch` (``seq``, ``channels``)."""
        return self.append(int(batch.seq), batch.channels, group=group)

    def add_set(self, revision: int, toml: str | None, *, unknown: str = "", group: str = "") -> None:
        """Keep revision ``revision``'s set (TOML) for ``params_toml_r<N>`` (the layout of
        :meth:`Recorded.save <hapticbox.host.recorded.Recorded.save>`), or, with ``toml`` None,
        why it is unknown (``params_unknown_r<N>``); written at a clean close."""
        if toml is None:
            self.add_attrs({f"params_unknown_r{int(revision)}": unknown or "unknown"}, group=group)
        else:
            self.add_attrs({f"params_toml_r{int(revision)}": toml}, group=group)

    def add_attrs(self, attrs: Mapping[str, str | float | int | bool], *, group: str = "") -> None:
        """Attributes for a node (the root, or a group), written at a clean close."""
        with self._lock:
            self._stream(group).pending.update(attrs)

    def _write(self, stream: _Stream, seqs: IntArray, cols: list[FloatArray]) -> int:
        n = len(seqs)
        with self._lock:
            if self.failure is not None:
                raise self.failure
            if self._closed:
                raise RecordingError(f"{self.path} is closed")
            if n == 0:
                return 0
            try:
                stream.write(seqs, cols)
            except _H5_ERRORS as e:
                raise self._failed(e) from None
            self._dirty = True
            if time.monotonic() - self._last_flush >= self.flush_interval:
                self._flush_locked()
        return n

    def _failed(self, e: BaseException) -> RecordingError:
        """Stop the recorder after a write error (called with the lock held)."""
        if self.failure is None:
            self.failure = RecordingError(
                f"writing {str(self.path)!r} failed: {_reason(e)}; at least {self.flushed} sample(s) are "
                f"safe in it (up to its last flush), {self.n - self.flushed} may be lost"
            )
            self._stop.set()
            self._divert_writes()
        return self.failure

    def raise_failure(self) -> None:
        """Raise the write error that stopped the recorder, if there was one."""
        if self.failure is not None:
            raise self.failure

    def _divert_writes(self) -> None:
        """After a write error, point HDF5's file descriptor at ``/dev/null``.

        HDF5 still holds dirty metadata; closing the file (or h5py freeing its objects, even at
        exit) writes it. Into the full file that fails again, dozens of times, each printed by
        h5py's deallocators, and it ended in a segmentation fault; writes that do fit overwrite
        the metadata of the last good flush with some that describes samples that were never
        stored. With the descriptor on ``/dev/null``, what HDF5 writes from now on is discarded
        (a scratch file would not do: under ``RLIMIT_FSIZE`` it cannot grow either) and the file
        keeps the state the failed flush left.
        """
        try:
            fd = int(self._file.id.get_vfd_handle())
            sink = os.open(os.devnull, os.O_RDWR)
            try:
                os.dup2(sink, fd)
            finally:
                os.close(sink)
        except (*_H5_ERRORS, AttributeError):
            return

    # --- flushing and closing ------------------------------------------------------
    def flush(self) -> None:
        """Make every stored sample readable; raises the write error that stopped the recorder."""
        with self._lock:
            if self.failure is not None:
                raise self.failure
            if not self._closed:
                self._flush_locked()

    def _flush_locked(self) -> None:
        try:
            self._file.flush()
        except _H5_ERRORS as e:
            raise self._failed(e) from None
        self.flushed = self.n
        self._dirty = False
        self._last_flush = time.monotonic()

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_interval / 2):
            with self._lock:
                if self._closed or self.failure is not None:
                    return
                if self._dirty and time.monotonic() - self._last_flush >= self.flush_interval:
                    with contextlib.suppress(RecordingError):  # kept in self.failure for the writer
                        self._flush_locked()

    def close(self) -> None:
        """Flush, close, then mark the file complete (summary attributes).

        After a write error the file is closed as it is, without the summary (it then
        reads as cut short, up to :attr:`flushed` samples), and the error is raised.
        """
        with self._lock:
            if self._closed:
                return
            if self.failure is None:
                with contextlib.suppress(RecordingError):
                    self._flush_locked()
            self._closed = True
            try:
                self._file.close()
            except _H5_ERRORS as e:
                self._failed(e)
        self._stop.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=1.0)
        if self.failure is not None:
            raise self.failure
        # attributes cannot be created in SWMR mode: reopen without it to add the summary
        try:
            with h5py.File(self.path, "r+", libver="latest") as f:
                for g, stream in self._streams.items():
                    node = f[g] if g else f
                    for k, v in stream.summary().items():
                        node.attrs[k] = v
                if self.groups:  # the file as a whole: complete when every group is
                    f.attrs["complete"] = True
                    f.attrs["closed"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        except _H5_ERRORS as e:
            raise RecordingError(
                f"cannot mark {str(self.path)!r} complete: {_reason(e)}; its {self.n} sample(s) are "
                "stored, but it reads as cut short"
            ) from None

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        try:
            self.close()
        except RecordingError:
            if exc is None:
                raise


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
    #: what was wrong with a salvaged file ("" for one read whole)
    damage: str = ""
    #: samples the file says it holds (more than :attr:`n` if a salvage cut some off; -1: unknown)
    stored: int = -1
    #: the target's group in a recording of several targets ("" in a one-target recording)
    group: str = ""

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
        where = f"{self.path.name}:{self.group}" if self.group else self.path.name
        return f"{where} — {name} ({h})"

    def has(self, name: str) -> bool:
        c = self.channels.get(name)
        return c is not None and bool(np.isfinite(c).any())


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.generic):
        return v.item()
    return v


# --------------------------------------------------------------------------- damaged files
#: what h5py raises on a damaged file (its messages say which part failed)
_H5_ERRORS: Final = (OSError, RuntimeError, KeyError, ValueError, TypeError, IndexError)
#: metadata read attempts when reading (SWMR's default, 100 with doubling waits, never ends on a damaged
#: file; these 12 wait 4 µs in all, still enough for a reader racing a live writer to retry)
READ_ATTEMPTS: Final = 12
_SIGNATURE: Final = b"\x89HDF\r\n\x1a\n"
_SALVAGE_HINT: Final = "`hbox export --salvage` recovers the samples that are intact"


def _reason(e: BaseException) -> str:
    """h5py's message on one line (it may embed newlines), or the OS's reason."""
    if isinstance(e, OSError) and e.strerror:
        text = e.strerror
    elif isinstance(e, KeyError) and e.args:
        text = str(e.args[0])  # str() of a KeyError is its repr
    else:
        text = str(e)
    return " ".join(text.split()) or type(e).__name__


def _stored_eof(p: Path) -> int | None:
    """The end-of-file address a version 2/3 superblock at offset 0 records (None: another layout)."""
    with p.open("rb") as fh:
        head = fh.read(48)
    if len(head) < 12 or head[:8] != _SIGNATURE or head[8] not in (2, 3) or head[9] not in (2, 4, 8):
        return None
    o = head[9]  # size of offsets: base address, extension, end of file, root object header
    if len(head) < 12 + 4 * o:
        return None
    base = int.from_bytes(head[12 : 12 + o], "little")
    return base + int.from_bytes(head[12 + 2 * o : 12 + 3 * o], "little")


_read_attempts_setter: Callable[[int, int], int] | None = None
_setter_searched = False


def _hdf5_libraries() -> Iterator[str]:
    """Paths of the HDF5 library this process has loaded (h5py's own), first from /proc/self/maps."""
    seen: set[str] = set()
    with contextlib.suppress(OSError), open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
        for line in maps:
            path = line.split()[-1] if line.strip() else ""
            name = os.path.basename(path)
            if name.startswith("libhdf5") and not name.startswith("libhdf5_hl") and path not in seen:
                seen.add(path)
                yield path
    pkg = Path(h5py.__file__).parent
    for folder in (pkg.parent / "h5py.libs", pkg / ".dylibs"):
        for lib in sorted(folder.glob("libhdf5*")):
            if not lib.name.startswith("libhdf5_hl") and str(lib) not in seen:
                yield str(lib)


def _read_attempts_function() -> Callable[[int, int], int] | None:
    """``H5Pset_metadata_read_attempts`` of the library h5py uses (h5py does not expose it), or None.

    A candidate library counts only if a value set through it on an h5py property list reads back,
    which proves it is the same library instance as h5py's.
    """
    global _read_attempts_setter, _setter_searched
    if _setter_searched:
        return _read_attempts_setter
    _setter_searched = True
    for path in _hdf5_libraries():
        try:
            lib = ctypes.CDLL(path)
            set_attempts = lib.H5Pset_metadata_read_attempts
            get_attempts = lib.H5Pget_metadata_read_attempts
        except (OSError, AttributeError):
            continue
        set_attempts.argtypes = [ctypes.c_int64, ctypes.c_uint]
        set_attempts.restype = ctypes.c_int
        get_attempts.argtypes = [ctypes.c_int64, ctypes.POINTER(ctypes.c_uint)]
        get_attempts.restype = ctypes.c_int
        probe = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
        got = ctypes.c_uint(0)
        if (
            set_attempts(probe.id, 7) >= 0
            and get_attempts(probe.id, ctypes.byref(got)) >= 0
            and got.value == 7
        ):
            _read_attempts_setter = set_attempts
            break
    return _read_attempts_setter


def _open(p: Path) -> h5py.File:
    """Open read-only in SWMR mode with :data:`READ_ATTEMPTS` metadata read attempts, no file locking."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_fclose_degree(h5py.h5f.CLOSE_STRONG)
    fapl.set_libver_bounds(h5py.h5f.LIBVER_LATEST, h5py.h5f.LIBVER_LATEST)
    fapl.set_file_locking(False, True)
    setter = _read_attempts_function()
    if setter is not None:
        setter(fapl.id, READ_ATTEMPTS)
    fid = h5py.h5f.open(os.fsencode(p), h5py.h5f.ACC_RDONLY | h5py.h5f.ACC_SWMR_READ, fapl=fapl)
    return h5py.File(fid)


def _chunks_inside(ds: Any, size: int) -> int:
    """How many leading elements of a 1-D or row-chunked dataset lie in chunks inside the first ``size``
    bytes of the file (a chunk past the end of a cut-short file would read as zeros, without an error)."""
    starts: dict[int, tuple[int, int]] = {}

    def visit(info: Any) -> None:
        starts[int(info.chunk_offset[0])] = (int(info.byte_offset), int(info.size))

    ds.id.chunk_iter(visit)
    step = int(ds.chunks[0])
    n = 0
    while n in starts and sum(starts[n]) <= size:
        n += step
    return min(n, int(ds.shape[0]))


def _check_inside(p: Path, ds: Any, n: int, size: int, eof_note: str, unfinished: bool) -> int:
    """How many of the ``n`` values ``ds`` lists can be read from inside the file.

    All of them, or (``unfinished``: a writer that stopped mid-flush, by a kill or a failed write,
    in a file not cut short afterwards) all but a part of the last chunk, which the writer listed
    but never wrote; anything else is refused.
    """
    inside = _chunks_inside(ds, size)
    if inside < n and not (unfinished and n - inside < int(ds.chunks[0])):
        raise RecordingError(
            f"{str(p)!r} is cut short{eof_note}: {ds.name} holds {n} values but only the first {inside} "
            f"are inside the file; {_SALVAGE_HINT}"
        )
    return min(n, inside)


def load(path: str | Path, *, salvage: bool = False, group: str | None = None) -> Recording:
    """Read a recording, complete or cut short (writer killed): everything up to its last flush.

    A damaged file (cut short, bytes changed) raises a one-line :class:`RecordingError` naming
    the file and what is wrong, within milliseconds. With ``salvage``, it gives instead the
    longest prefix of samples whose every value was read intact (see :func:`salvage_load`).
    A recording of several targets (:data:`GROUPS_FORMAT`) is read one target at a time:
    ``group`` names it (:func:`load_groups` reads them all); without it such a file is refused
    with the groups it holds.
    """
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{str(p)!r} does not exist")
    groups = recording_groups(p)
    if groups and group is None:
        raise RecordingError(
            f"{str(p)!r} holds the recordings of {len(groups)} targets ({', '.join(groups)}): "
            "`hbox plot` draws them together; a tool that reads one target needs its group named"
        )
    if group is not None and group not in groups:
        have = f"its groups are {', '.join(groups)}" if groups else "it is a one-target recording"
        raise RecordingError(f"{str(p)!r} has no group {group!r}: {have}")
    if salvage:
        return salvage_load(p)
    try:
        size = p.stat().st_size
        eof = _stored_eof(p)
    except OSError as e:
        raise RecordingError(f"cannot read {str(p)!r}: {_reason(e)}") from None
    eof_note = "" if eof is None or eof <= size else f" ({size} of the {eof} bytes it should have)"
    try:
        f = _open(p)
    except _H5_ERRORS as e:
        hint = f"; {_SALVAGE_HINT}" if eof is not None else ""
        raise RecordingError(
            f"{str(p)!r} is not a readable HDF5 recording{eof_note}: {_reason(e)}{hint}"
        ) from None
    try:
        with f:
            return _read(p, f if group is None else f[group], size, eof_note, group or "")
    except RecordingError:
        raise
    except _H5_ERRORS as e:
        damage = "is cut short" + eof_note if eof_note else "is damaged"
        raise RecordingError(f"{str(p)!r} {damage}: {_reason(e)}; {_SALVAGE_HINT}") from None


def recording_groups(path: str | Path) -> list[str]:
    """The target groups of a recording of several targets, in order; [] for a one-target one
    (or a file that is no readable recording: :func:`load` then says what is wrong)."""
    try:
        with _open(Path(path)) as f:
            if _attr(f.attrs.get("format", "")) != GROUPS_FORMAT:
                return []
            return [g for g in str(_attr(f.attrs.get("groups", ""))).split(",") if g]
    except (*_H5_ERRORS, OSError):
        return []


def load_groups(path: str | Path) -> dict[str, Recording]:
    """Every target of a recording, by group (a one-target recording: one, by its device id)."""
    groups = recording_groups(path)
    if not groups:
        rec = load(path)
        return {str(rec.attrs.get("device_id", "")) or rec.path.stem: rec}
    return {g: load(path, group=g) for g in groups}


def _read(p: Path, f: Any, size: int, eof_note: str, group: str = "") -> Recording:
    attrs = {k: _attr(v) for k, v in f.attrs.items()}
    if attrs.get("format") != FORMAT:
        raise RecordingError(f"{str(p)!r} is not a {FORMAT!r} file (format={attrs.get('format')!r})")
    try:
        seq_ds = f["seq"]
        grp = f["channels"]
        gaps_ds = f["gaps"]
    except KeyError as e:
        raise RecordingError(f"{str(p)!r} lacks a dataset: {_reason(e)}; {_SALVAGE_HINT}") from None
    names = [c for c in str(attrs.get("channels", "")).split(",") if c] or list(grp.keys())
    datasets = [grp[n] for n in names if n in grp]
    for ds in (seq_ds, gaps_ds, *datasets):
        ds.refresh()
    # after a kill, datasets may have been flushed to different lengths: keep the common part
    n = listed = min([seq_ds.shape[0], *(ds.shape[0] for ds in datasets)])
    unfinished = not attrs.get("complete", False)
    for ds in (seq_ds, *datasets):
        n = min(n, _check_inside(p, ds, listed, size, eof_note, unfinished))
    n_gaps = _check_inside(p, gaps_ds, gaps_ds.shape[0], size, eof_note, unfinished)
    damage = (
        f"the writer stopped mid-flush: the last {listed - n} of the {listed} samples it listed were "
        "never written"
        if n < listed
        else ""
    )
    seq = np.asarray(seq_ds[:n], dtype=np.int64)
    channels = {name: np.asarray(grp[name][:n], dtype=np.float64) for name in names if name in grp}
    units = {name: str(_attr(grp[name].attrs.get("unit", ""))) for name in channels}
    gaps = np.asarray(gaps_ds[:n_gaps], dtype=np.int64).reshape(-1, 4)
    gaps = gaps[gaps[:, 0] < max(n, 1)] if n else gaps[:0]
    return Recording(
        p, seq, channels, attrs, gaps, units, damage=damage, stored=int(seq_ds.shape[0]), group=group
    )


def gaps_of(seq: IntArray) -> IntArray:
    """The gap table (index, expected_seq, got_seq, lost) of a sequence, as the recorder stores it."""
    if len(seq) < 2:
        return np.zeros((0, 4), dtype=np.int64)
    i = np.flatnonzero(np.diff(seq) != 1)
    expected = seq[i] + 1
    got = seq[i + 1]
    return np.stack([i + 1, expected, got, got - expected], axis=1).astype(np.int64)


def _prefix(ds: Any, size: int, cuts: list[tuple[int, str, str]]) -> npt.NDArray[Any]:
    """The leading values of ``ds`` that read intact: chunk by chunk, up to the first one that is
    outside the file or fails (its checksum, its index)."""
    try:
        ds.refresh()
        inside = _chunks_inside(ds, size)
        step = int(ds.chunks[0])
    except _H5_ERRORS as e:
        cuts.append((0, ds.name, _reason(e)))
        return np.zeros((0, *ds.shape[1:]), dtype=ds.dtype)
    parts: list[npt.NDArray[Any]] = []
    for start in range(0, inside, step):
        try:
            parts.append(np.asarray(ds[start : min(start + step, inside)]))
        except _H5_ERRORS as e:
            cuts.append((start, ds.name, _reason(e)))
            return np.concatenate(parts) if parts else np.zeros((0, *ds.shape[1:]), dtype=ds.dtype)
    if inside < ds.shape[0]:
        cuts.append((inside, ds.name, "past the end of the file"))
    return np.concatenate(parts) if parts else np.zeros((0, *ds.shape[1:]), dtype=ds.dtype)


def salvage_load(path: str | Path) -> Recording:
    """What can be read of a damaged recording: the longest prefix of samples read intact.

    Every chunk is read on its own, checked to lie inside the file and (files written since
    chunk checksums were added) against its Fletcher-32 checksum; reading stops at the first
    chunk that fails. Attributes are read one by one (unreadable ones are left out), a channel
    with nothing readable is dropped, and the gap table is recomputed from the sequence.
    :attr:`Recording.damage` says what was wrong and :attr:`Recording.stored` how many samples
    the file claimed. Raises :class:`RecordingError` if not even the file's structure can be read.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        eof = _stored_eof(p)
    except OSError as e:
        raise RecordingError(f"cannot read {str(p)!r}: {_reason(e)}") from None
    problems: list[str] = []
    cuts: list[tuple[int, str, str]] = []  # (first value not read, dataset, why)
    if eof is not None and eof > size:
        problems.append(f"cut short: {size} of the {eof} bytes it should have")
    try:
        f = _open(p)
    except _H5_ERRORS as e:
        raise RecordingError(f"nothing can be salvaged from {str(p)!r}: {_reason(e)}") from None
    with f:
        attrs: dict[str, Any] = {}
        try:
            keys = list(f.attrs.keys())
        except _H5_ERRORS as e:
            keys = []
            problems.append(f"attributes: {_reason(e)}")
        for k in keys:
            try:
                attrs[k] = _attr(f.attrs[k])
            except _H5_ERRORS as e:
                problems.append(f"attribute {k}: {_reason(e)}")
        if "format" in attrs and attrs["format"] != FORMAT:
            raise RecordingError(f"{str(p)!r} is not a {FORMAT!r} file (format={attrs.get('format')!r})")
        try:
            seq_ds = f["seq"]
            stored = int(seq_ds.shape[0])
            grp = f["channels"]
            names = [c for c in str(attrs.get("channels", "")).split(",") if c] or list(grp.keys())
        except _H5_ERRORS as e:
            raise RecordingError(f"nothing can be salvaged from {str(p)!r}: {_reason(e)}") from None
        seq = _prefix(seq_ds, size, cuts).astype(np.int64)
        columns: dict[str, FloatArray] = {}
        units: dict[str, str] = {}
        dropped: list[str] = []
        for name in names:
            try:
                ds = grp[name]
            except _H5_ERRORS as e:
                problems.append(f"channel {name}: {_reason(e)}")
                continue
            col = _prefix(ds, size, cuts)
            if len(col) == 0 and len(seq):
                dropped.append(name)
                continue
            columns[name] = col.astype(np.float64)
            try:
                units[name] = str(_attr(ds.attrs.get("unit", "")))
            except _H5_ERRORS:
                units[name] = UNITS.get(name, "")
    n = min([len(seq), *(len(c) for c in columns.values())])
    seq = seq[:n]
    channels = {name: c[:n] for name, c in columns.items()}
    kept = [c for c in cuts if c[1].rsplit("/", 1)[-1] not in dropped] or cuts
    if kept:
        start, name, why = min(kept)
        others = f" ({len(cuts)} datasets end early)" if len(cuts) > 1 else ""
        problems.append(f"{name} unreadable from value {start}: {why}{others}")
    if dropped:
        problems.append(f"channel(s) with nothing readable left out: {', '.join(dropped)}")
    if n < stored:
        problems.append(f"{n} of {stored} samples recovered")
    return Recording(p, seq, channels, attrs, gaps_of(seq), units, damage="; ".join(problems), stored=stored)


def export_csv(recording: str | Path | Recording, out_csv: str | Path) -> Path:
    """Write a recording (a file, or one loaded or salvaged) as CSV: ``#`` header comments
    (attributes, gaps, the damage of a salvaged one), header row, one row a sample.

    NaN is written as an empty field, as in the public trace format. A failed write raises
    :class:`RecordingError` naming the output and removes the partial file.
    """
    rec = recording if isinstance(recording, Recording) else load(recording)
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
    with output(out, RecordingError) as fh:
        fh.write("# hapticbox recording csv v1\n")
        fh.write(f"# source={rec.path.name}\n")
        if rec.damage:
            fh.write(f"# salvaged={' '.join(rec.damage.split())}\n")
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
    timebase: as given; else the device's own (``device_*`` attributes, which ``hbox
    record`` stores from the target's ``device`` answer); else, for a simulator run
    (truth columns), the simulated plant's from the set stored in the file; else the
    Haptic Box's. A recording with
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
    # the device's own figures, as the target said them when it was recorded (hbox record)
    if counts_per_rev is None and float(rec.attrs.get("device_counts_per_rev", 0.0) or 0.0) > 0:
        counts_per_rev = float(rec.attrs["device_counts_per_rev"])
    if timebase_hz is None and float(rec.attrs.get("device_timebase_hz", 0.0) or 0.0) > 0:
        timebase_hz = float(rec.attrs["device_timebase_hz"])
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
