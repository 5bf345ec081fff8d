"""Telemetry recordings as MCAP files (``hbox record --format mcap``, ``hbox export --mcap``).

MCAP is the log format of Foxglove and ROS 2: a file opens in Foxglove as it is, with the
layout of ``deploy/foxglove/``. It holds the same samples as the HDF5 recording
(:mod:`hapticbox.host.recording`, still the default), one JSON message per loop tick on
``/telemetry`` with the JSON Schemas of :mod:`hapticbox.host.foxglove_schemas` (units in every
field's schema), ``/status`` and ``/events`` when the recorder is given them, and one
``/gaps`` message per sequence gap. A message's ``sequence`` is the sample's ``seq`` modulo
2³² (MCAP's field is 32 bits); its log and publish time is ``T₀ + t`` in ns (see
:class:`~hapticbox.host.foxglove_schemas.Clock`).

Metadata records (name → string map):

* ``hapticbox.run``: the recording's root attributes as an HDF5 recording has them (``format``
  is ``hapticbox mcap v1``; ``device_id``, ``params_toml``, ``params_hash``, ``params_name``,
  ``revision``, ``loop_rate``, ``telemetry_rate``, ``zenoh_config``, ``created``,
  ``version_*`` with ``version_mcap`` added). An export keeps the source file's attributes
  and names it in ``source``.
* ``hapticbox.set`` (one per revision after the first that the recording saw, as it saw it):
  ``revision`` and ``params_toml``, the set in force from that revision (fetched from the
  target), or ``revision`` and ``unknown``, why it could not be fetched. An HDF5 recording
  keeps the same as ``params_toml_r<N>`` / ``params_unknown_r<N>`` attributes.
* ``hapticbox.summary`` (written by a clean close only): ``complete = true``, ``samples``,
  ``lost`` and ``n_gaps``, as an HDF5 recording's summary attributes.

Chunks are zstd-compressed and flushed to the file at least every ``flush_interval``
(100 ms) while samples arrive, so a killed recorder leaves every chunk up to its last flush
readable by a streaming MCAP reader (no summary section: that is written at close). A write
that fails stops the recorder with a :class:`~hapticbox.common.errors.RecordingError` naming
the file, the reason and the samples safe in it, as the HDF5 recorder does.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import threading
import time
from collections.abc import Mapping
from datetime import datetime
from importlib import metadata
from pathlib import Path
from typing import IO, Any, Final

import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import RecordingError
from hapticbox.common.messages import Event, Status, TelemetryBatch
from hapticbox.common.telemetry import UNITS
from hapticbox.host.foxglove_schemas import (
    EVENT_SCHEMA,
    GAP_SCHEMA,
    STATUS_SCHEMA,
    TELEMETRY_SCHEMA,
    Clock,
    event_message,
    gap_message,
    status_message,
    telemetry_messages,
)
from hapticbox.host.recording import Recording, RunInfo, load
from mcap.writer import CompressionType, Writer

__all__ = ["FORMAT", "McapRecorder", "export_mcap"]

FORMAT: Final = "hapticbox mcap v1"
_SEQ_MOD: Final = 1 << 32


def _mcap_version() -> str:
    try:
        return metadata.version("mcap")
    except metadata.PackageNotFoundError:  # pragma: no cover - a dependency of the project
        return "unknown"


def _strings(attrs: Mapping[str, Any]) -> dict[str, str]:
    """Attribute values as MCAP metadata strings (floats with ``repr``: they read back exactly)."""
    out: dict[str, str] = {}
    for k, v in attrs.items():
        if isinstance(v, bool):
            out[k] = "true" if v else "false"
        elif isinstance(v, float):
            out[k] = repr(v)
        else:
            out[k] = str(v)
    return out


class McapRecorder:
    """Appends telemetry, status and events to a new MCAP file. Thread-safe.

    Feed it like :class:`~hapticbox.host.recording.Recorder`: :meth:`append_batch` (a
    :class:`~hapticbox.common.messages.TelemetryBatch`) or :meth:`append` (first seq and
    columns); :meth:`add_status` and :meth:`add_event` from the client's subscriptions.
    ``n``, ``lost`` and ``n_gaps`` count as the HDF5 recorder counts; :attr:`flushed` is the
    samples in the file at its last flush, :attr:`failure` the write error that stopped it.
    """

    def __init__(
        self,
        path: str | Path,
        info: RunInfo | None = None,
        *,
        flush_interval: float = 0.1,
        clock: Clock | None = None,
        attrs: Mapping[str, Any] | None = None,
    ) -> None:
        if not (math.isfinite(flush_interval) and flush_interval > 0):
            raise RecordingError(f"flush_interval: {flush_interval!r} s must be a finite number > 0")
        self.path = Path(path)
        self.flush_interval = float(flush_interval)
        self.n = 0
        self.lost = 0
        self.n_gaps = 0
        self.flushed = 0
        self.failure: RecordingError | None = None
        self._next_seq: int | None = None
        self._clock = clock if clock is not None else Clock()
        self._lock = threading.Lock()
        self._closed = False
        self._last_flush = time.monotonic()
        try:
            self._fh: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as e:
            raise RecordingError(f"cannot create {str(self.path)!r}: {e.strerror or e}") from None
        run = dict(attrs) if attrs is not None else (info if info is not None else RunInfo()).attrs()
        run["format"] = FORMAT
        run["version_mcap"] = _mcap_version()
        try:
            w = self._writer = Writer(self._fh, compression=CompressionType.ZSTD)
            w.start(profile="", library=f"hapticbox (mcap {_mcap_version()})")
            self._ch: dict[str, int] = {}
            for topic, schema, meta in (
                ("/telemetry", TELEMETRY_SCHEMA, {"units": json.dumps(dict(UNITS), ensure_ascii=False)}),
                ("/status", STATUS_SCHEMA, {}),
                ("/events", EVENT_SCHEMA, {}),
                ("/gaps", GAP_SCHEMA, {}),
            ):
                sid = w.register_schema(
                    name=str(schema["title"]), encoding="jsonschema", data=json.dumps(schema).encode()
                )
                self._ch[topic] = w.register_channel(
                    topic=topic, message_encoding="json", schema_id=sid, metadata=meta
                )
            w.add_metadata("hapticbox.run", _strings(run))
            self._fh.flush()
        except OSError as e:
            with contextlib.suppress(OSError):
                self._fh.close()
            raise RecordingError(f"cannot create {str(self.path)!r}: {e.strerror or e}") from None

    # --- appending ---------------------------------------------------------------
    def append_batch(self, batch: TelemetryBatch) -> int:
        """Store a telemetry batch (samples ``batch.seq`` … ``batch.seq + n − 1``)."""
        return self.append(int(batch.seq), batch.channels)

    def append(self, first_seq: int, columns: Mapping[str, npt.ArrayLike]) -> int:
        """Store ``n`` samples numbered from ``first_seq``; returns ``n``. A ``seq`` column is
        ignored (the numbers are ``first_seq + i``, as the HDF5 recorder stores them)."""
        cols = {k: v for k, v in columns.items() if k != "seq"}
        lengths = {len(np.asarray(v).reshape(-1)) for v in cols.values()}
        if len(lengths) > 1:
            raise RecordingError(f"{self.path}: channels of unequal lengths in one batch")
        n = lengths.pop() if lengths else 0
        with self._lock:
            self._check_open()
            if n == 0:
                return 0
            seqs = np.arange(n, dtype=np.int64) + int(first_seq)
            gaps = self._gaps(seqs)
            if any(g[3] < 0 for g in gaps):  # the target restarted: its device time did too
                self._clock.rebase()
            msgs = telemetry_messages(int(first_seq), cols, self._clock)
            try:
                for index, expected, got, lost in gaps:  # at the time of the first sample after it
                    self._add("/gaps", gap_message(index, expected, got, lost), msgs[0][1])
                ch = self._ch["/telemetry"]
                for seq, log_time, data in msgs:
                    self._writer.add_message(ch, log_time, data, log_time, seq % _SEQ_MOD)
                self.n += n
                self._next_seq = int(seqs[-1]) + 1
                if time.monotonic() - self._last_flush >= self.flush_interval:
                    self._flush_locked()
            except OSError as e:
                raise self._failed(e) from None
        return n

    def add_status(self, status: Status) -> None:
        """Store a status on ``/status`` (log time from its device time ``t``)."""
        self._add_locked("/status", status_message(status), status.t)

    def add_event(self, event: Event) -> None:
        """Store an event on ``/events`` (log time from its device time ``t``)."""
        self._add_locked("/events", event_message(event), event.t)

    def add_set(self, revision: int, toml: str | None, *, unknown: str = "") -> None:
        """Store revision ``revision``'s set as a ``hapticbox.set`` metadata record (``revision``,
        ``params_toml``), or, with ``toml`` None, why it is unknown (``revision``, ``unknown``):
        at once, so a killed recording keeps the sets it saw up to its last flush."""
        data = {"revision": str(int(revision))}
        data.update({"params_toml": toml} if toml is not None else {"unknown": unknown or "unknown"})
        with self._lock:
            if self._closed or self.failure is not None:
                return  # a fetch that ends after the recording: nothing to keep it in
            try:
                self._writer.add_metadata("hapticbox.set", data)
            except OSError as e:
                self._failed(e)

    def _add_locked(self, topic: str, msg: Mapping[str, Any], t: float) -> None:
        with self._lock:
            if self._closed or self.failure is not None:
                return  # status and events after the end (zenoh threads) are not an error
            try:
                self._add(topic, msg, self._clock.log_time(t))
            except OSError as e:
                self._failed(e)

    def _add(self, topic: str, msg: Mapping[str, Any], log_time: int) -> None:
        data = json.dumps(msg, allow_nan=False, ensure_ascii=False).encode()
        self._writer.add_message(self._ch[topic], log_time, data, log_time)

    def _gaps(self, seqs: npt.NDArray[np.int64]) -> list[tuple[int, int, int, int]]:
        """Rows (index, expected_seq, got_seq, lost), counted into ``lost`` and ``n_gaps``."""
        rows: list[tuple[int, int, int, int]] = []
        if self._next_seq is not None and int(seqs[0]) != self._next_seq:
            rows.append((self.n, self._next_seq, int(seqs[0]), int(seqs[0]) - self._next_seq))
        self.n_gaps += len(rows)
        self.lost += sum(r[3] for r in rows if r[3] > 0)
        return rows

    def _check_open(self) -> None:
        if self.failure is not None:
            raise self.failure
        if self._closed:
            raise RecordingError(f"{self.path} is closed")

    # --- flushing and closing ------------------------------------------------------
    def _flush_locked(self) -> None:
        self._writer.flush()  # type: ignore[no-untyped-call]
        self.flushed = self.n
        self._last_flush = time.monotonic()

    def flush(self) -> None:
        """Write the chunk in progress to the file (readable by a streaming reader from then on)."""
        with self._lock:
            self._check_open()
            try:
                self._flush_locked()
            except OSError as e:
                raise self._failed(e) from None

    def _failed(self, e: OSError) -> RecordingError:
        if self.failure is None:
            self.failure = RecordingError(
                f"writing {str(self.path)!r} failed: {e.strerror or e}; at least {self.flushed} sample(s) "
                f"are safe in it (up to its last flush), {self.n - self.flushed} may be lost"
            )
        return self.failure

    def raise_failure(self) -> None:
        """Raise the write error that stopped the recorder, if there was one."""
        if self.failure is not None:
            raise self.failure

    def close(self) -> None:
        """Write the summary metadata, the indexes and the footer, and close the file.

        After a write error the file is closed as it is (readable up to :attr:`flushed`
        samples by a streaming reader) and the error is raised.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self.failure is None:
                try:
                    self._writer.add_metadata(
                        "hapticbox.summary",
                        {
                            "complete": "true",
                            "samples": str(self.n),
                            "lost": str(self.lost),
                            "n_gaps": str(self.n_gaps),
                        },
                    )
                    self._writer.finish()  # type: ignore[no-untyped-call]
                    self._fh.close()
                    self.flushed = self.n
                except OSError as e:
                    self._failed(e)
            if self.failure is not None:
                with contextlib.suppress(OSError):
                    self._fh.close()
                raise self.failure

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, exc_type: object, exc: BaseException | None, tb: object) -> None:
        try:
            self.close()
        except RecordingError:
            if exc is None:
                raise


def _created_ns(attrs: Mapping[str, Any]) -> int | None:
    """The recording's ``created`` attribute (ISO 8601) in ns since the epoch, or None."""
    text = str(attrs.get("created", ""))
    try:
        return int(datetime.fromisoformat(text).timestamp()) * 1_000_000_000
    except ValueError:
        return None


def export_mcap(recording: str | Path | Recording, out: str | Path) -> Path:
    """Write an HDF5 recording (a file, or one loaded or salvaged) as MCAP.

    The same samples, in the same order, as one ``/telemetry`` message each; its gap table as
    ``/gaps`` messages; its attributes as ``hapticbox.run`` metadata (with ``source``). Log
    times are ``T₀ + t`` with ``T₀`` the recording's ``created`` time less the first sample's
    ``t``. A failed write raises :class:`RecordingError` naming the output and removes it.
    """
    rec = recording if isinstance(recording, Recording) else load(recording)
    dest = Path(out)
    attrs = {k: v for k, v in rec.attrs.items() if k not in ("complete", "samples", "lost", "n_gaps")}
    attrs["source"] = rec.path.name
    if rec.damage:
        attrs["salvaged"] = " ".join(rec.damage.split())
    # a gap splits the samples into runs of consecutive seq; the writer notes each jump in seq
    # as the HDF5 recorder did (same index, expected and got seq, lost)
    cuts = sorted({0, rec.n, *(int(row[0]) for row in rec.gaps.tolist() if 0 < row[0] < rec.n)})
    w = McapRecorder(dest, clock=Clock(_created_ns(rec.attrs)), attrs=attrs, flush_interval=1e9)
    try:
        with w:
            for a, b in itertools.pairwise(cuts):
                w.append(int(rec.seq[a]), {name: col[a:b] for name, col in rec.channels.items()})
    except RecordingError as e:
        with contextlib.suppress(OSError):
            dest.unlink()
        raise RecordingError(f"cannot write {str(dest)!r}: {e}") from None
    return dest
