"""The public encoder trace format (CSV), read and written in one place.

A trace is a CSV file with ``#`` header comments followed by one header row
and one row per sample tick::

    # hapticbox trace v1
    # counts_per_rev=14222.222222222223
    # timebase_hz=80000000.0
    # period=0.001
    # <any other key=value settings>
    t,count,edge_time,edge_count,monitor_count,theta_true,omega_true,alpha_true
    0.001,0,,0,0,0.0,0.0,0.0

Columns (units at the knob):

* ``t`` (s) and ``count`` (position encoder, 4X) are required;
* ``edge_time`` (s, time stamp of the latest encoder edge, empty before the
  first) and ``edge_count`` (count just after that edge; may be empty where
  ``edge_time`` is, and is then read as the row's ``count``) are optional,
  and needed only by estimators that use edge time stamps;
* ``monitor_count`` (validation encoder) is optional;
* ``theta_true``, ``omega_true``, ``alpha_true`` (rad, rad/s, rad/s²) are
  optional ground truth, absent from recordings of real devices.

``counts_per_rev`` is required in the header; ``timebase_hz`` defaults to
80 MHz and ``period`` to the median spacing of ``t``. Unknown columns are
kept in :attr:`Trace.extra`.

A trace must be UTF-8 text: a file that is not (a binary file given by
mistake) is refused with a :class:`TraceError` naming it. :func:`write` and
:func:`output` turn a failed write (a full disk, ``-o /dev/full``) into a
:class:`TraceError` naming the file and the reason, and remove the partly
written file (a regular file only: never a device or a pipe).
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import sys
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final, TextIO

import numpy as np
import numpy.typing as npt
from hapticbox.common import constants as C
from hapticbox.common.errors import HapticBoxError, TraceError

FORMAT_LINE = "hapticbox trace v1"
REQUIRED = ("t", "count")
OPTIONAL = (
    "edge_time",
    "edge_count",
    "monitor_count",
    "theta_true",
    "omega_true",
    "alpha_true",
)
COLUMNS = REQUIRED + OPTIONAL

#: Units of the validation (monitor) encoder's columns, which the loop's telemetry does not carry
#: (see :data:`hapticbox.common.telemetry.UNITS` for those): ``monitor_count`` is the trace column
#: (counts, ``monitor_counts_per_rev`` in the header), ``theta_monitor`` the same encoder's angle
#: θ_m = 2π·monitor_count / monitor_counts_per_rev (rad), as a recording of a rig with a monitor
#: encoder may carry it instead; the plots take either as the reference when there is no truth.
MONITOR_UNITS: Final[Mapping[str, str]] = {"theta_monitor": "rad", "monitor_count": "counts"}

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass
class Trace:
    """A trace in memory. Optional columns are ``None`` when absent.

    ``edge_time`` is NaN before the first edge; ``edge_count`` is then the
    initial count.
    """

    t: FloatArray
    count: IntArray
    counts_per_rev: float
    timebase_hz: float = C.COUNTER_TIMEBASE_HZ
    period: float = C.SAMPLE_PERIOD
    edge_time: FloatArray | None = None
    edge_count: IntArray | None = None
    monitor_count: IntArray | None = None
    theta_true: FloatArray | None = None
    omega_true: FloatArray | None = None
    alpha_true: FloatArray | None = None
    meta: dict[str, str] = field(default_factory=dict)
    extra: dict[str, FloatArray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.t)
        for name in COLUMNS:
            col = getattr(self, name)
            if col is not None and len(col) != n:
                raise TraceError(f"column {name!r} has {len(col)} rows, expected {n}")
        if not (self.counts_per_rev > 0 and math.isfinite(self.counts_per_rev)):
            raise TraceError(f"counts_per_rev must be a positive number, got {self.counts_per_rev}")

    def __len__(self) -> int:
        return len(self.t)

    @property
    def has_edges(self) -> bool:
        return self.edge_time is not None and self.edge_count is not None

    @property
    def has_truth(self) -> bool:
        return self.theta_true is not None and self.omega_true is not None

    @property
    def step(self) -> float:
        """Encoder step Δ at the knob, rad."""
        return 2.0 * math.pi / self.counts_per_rev

    def edge_ticks(self) -> IntArray:
        """Edge time stamps in timebase ticks, -1 before the first edge."""
        if self.edge_time is None:
            raise TraceError("trace has no edge_time column (edge time stamps)")
        out = np.full(len(self.t), -1, dtype=np.int64)
        ok = np.isfinite(self.edge_time)
        out[ok] = np.rint(self.edge_time[ok] * self.timebase_hz).astype(np.int64)
        return out


def _fmt(x: float) -> str:
    return "" if math.isnan(x) else repr(float(x))


def _remove_partial(path: Path) -> None:
    """Remove what a failed write left at ``path``: a regular file only (never a device, a pipe, a link)."""
    with contextlib.suppress(OSError):
        if path.is_file() and not path.is_symlink():
            os.unlink(path)


#: the output name that means standard output
STDOUT: Final = "-"


@contextlib.contextmanager
def output(dest: str | Path, error: Callable[[str], HapticBoxError] = TraceError) -> Iterator[TextIO]:
    """``dest`` opened for writing UTF-8 text (newlines as written); ``-`` is standard output
    (flushed, not closed), as ``-o -`` means in every hbox command.

    An :class:`OSError` while opening, writing or closing it (the last buffer is written at
    close: ``/dev/full`` fails there) raises ``error("cannot write 'DEST': REASON")``; on any
    failure a partly written regular file is removed.
    """
    if str(dest) == STDOUT:
        yield sys.stdout
        sys.stdout.flush()  # a reader gone (BrokenPipeError) is the caller's to handle
        return
    path = Path(dest)
    try:
        fh = open(path, "w", newline="", encoding="utf-8")  # noqa: SIM115 - closed below, errors mapped
    except OSError as e:
        raise error(f"cannot write {str(path)!r}: {e.strerror or e}") from None
    try:
        with fh:
            yield fh
    except OSError as e:
        _remove_partial(path)
        raise error(f"cannot write {str(path)!r}: {e.strerror or e}") from None
    except BaseException:
        _remove_partial(path)
        raise


def write(trace: Trace, dest: str | Path | TextIO) -> None:
    """Write ``trace`` in the public format (to a path or an open text file).

    To a path: a failed write raises :class:`TraceError` naming the file (see :func:`output`).
    """
    if isinstance(dest, (str, Path)):
        with output(dest) as out:
            write(trace, out)
        return
    f: TextIO = dest
    f.write(f"# {FORMAT_LINE}\n")
    f.write(f"# counts_per_rev={trace.counts_per_rev!r}\n")
    f.write(f"# timebase_hz={trace.timebase_hz!r}\n")
    f.write(f"# period={trace.period!r}\n")
    for k, v in trace.meta.items():
        if k in ("counts_per_rev", "timebase_hz", "period") or "\n" in f"{k}{v}":
            continue
        f.write(f"# {k}={v}\n")
    names = [n for n in COLUMNS if getattr(trace, n) is not None] + list(trace.extra)
    cols = [getattr(trace, n) if n in COLUMNS else trace.extra[n] for n in names]
    w = csv.writer(f, lineterminator="\n")
    w.writerow(names)
    ints = {"count", "edge_count", "monitor_count"}
    for i in range(len(trace)):
        w.writerow(
            [str(int(c[i])) if n in ints else _fmt(float(c[i])) for n, c in zip(names, cols, strict=True)]
        )


def _header(lines: Iterator[str]) -> tuple[dict[str, str], str]:
    meta: dict[str, str] = {}
    for line in lines:
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            body = s[1:].strip()
            if "=" in body:
                k, v = body.split("=", 1)
                meta[k.strip()] = v.strip()
            continue
        return meta, line
    raise TraceError("trace has no header row (expected a row naming the columns)")


def read(src: str | Path | TextIO) -> Trace:
    """Read a trace; raise :class:`TraceError` naming the problem if it is malformed.

    A path that cannot be read, or is not UTF-8 text, is refused naming the file.
    """
    if isinstance(src, (str, Path)):
        try:
            with open(src, newline="", encoding="utf-8") as f:
                return read(f)
        except OSError as e:
            raise TraceError(f"cannot read trace {str(src)!r}: {e.strerror or e}") from None
        except UnicodeDecodeError as e:
            raise TraceError(
                f"cannot read trace {str(src)!r}: it is not UTF-8 text (byte 0x{e.object[e.start]:02x} "
                "cannot be decoded): a trace is a CSV text file"
            ) from None
        except TraceError as e:
            raise TraceError(f"trace {str(src)!r}: {e}") from None
    try:
        return _read(src)
    except csv.Error as e:
        raise TraceError(f"trace is not readable CSV: {e}") from None


def _read(src: TextIO) -> Trace:
    lines = iter(src)
    meta, header_line = _header(lines)
    names = [n.strip() for n in next(csv.reader([header_line]))]
    for req in REQUIRED:
        if req not in names:
            raise TraceError(f"trace lacks the required column {req!r} (has {names})")
    if len(set(names)) != len(names):
        raise TraceError(f"trace has duplicate columns: {names}")
    rows = list(csv.reader(lines))
    rows = [r for r in rows if r and not r[0].startswith("#")]
    data: dict[str, FloatArray] = {}
    for j, name in enumerate(names):
        values = np.empty(len(rows))
        for i, r in enumerate(rows):
            if len(r) != len(names):
                raise TraceError(f"row {i + 1} has {len(r)} fields, expected {len(names)}")
            cell = r[j].strip()
            try:
                values[i] = float(cell) if cell else math.nan
            except ValueError:
                raise TraceError(f"row {i + 1}, column {name!r}: {cell!r} is not a number") from None
        data[name] = values
    if len(rows) == 0:
        raise TraceError("trace has no rows")
    for name in ("t", "count"):
        if not np.all(np.isfinite(data[name])):
            raise TraceError(f"column {name!r} has empty or non-finite values")
    if np.any(np.diff(data["t"]) <= 0):
        raise TraceError("column 't' must be strictly increasing")
    try:
        cpr = float(meta["counts_per_rev"])
    except KeyError:
        raise TraceError("trace header lacks '# counts_per_rev=<number>'") from None
    except ValueError:
        raise TraceError(f"counts_per_rev={meta['counts_per_rev']!r} is not a number") from None

    def num(key: str, default: float) -> float:
        if key not in meta:
            return default
        try:
            v = float(meta[key])
        except ValueError:
            raise TraceError(f"{key}={meta[key]!r} is not a number") from None
        if not (v > 0 and math.isfinite(v)):
            raise TraceError(f"{key} must be positive, got {v}")
        return v

    period_default = float(np.median(np.diff(data["t"]))) if len(rows) > 1 else C.SAMPLE_PERIOD

    def floats(name: str) -> FloatArray | None:
        return data.get(name)

    def integers(name: str) -> IntArray | None:
        if name not in data:
            return None
        c = data[name]
        if not np.all(np.isfinite(c)) or np.any(c != np.rint(c)):
            raise TraceError(f"column {name!r} must hold integers in every row")
        return c.astype(np.int64)

    count = integers("count")
    if count is None:  # pragma: no cover - REQUIRED was checked above
        raise TraceError("trace lacks the required column 'count'")
    edge_time = floats("edge_time")
    if "edge_count" in data:
        # before the first edge both edge cells may be empty: edge_count is then the count
        ec = data["edge_count"]
        blank = np.isnan(ec)
        if blank.any():
            if edge_time is None:
                i = int(np.argmax(blank))
                raise TraceError(
                    f"row {i + 1}, column 'edge_count' is empty: it may be empty only where edge_time "
                    "is too (before the first edge), and this trace has no edge_time column"
                )
            stamped = blank & np.isfinite(edge_time)
            if stamped.any():
                i = int(np.argmax(stamped))
                raise TraceError(
                    f"row {i + 1}, column 'edge_count' is empty although edge_time is not: it may be "
                    "empty only before the first edge, where edge_time is empty too"
                )
            data["edge_count"] = np.where(blank, data["count"], ec)
    extra = {n: data[n] for n in names if n not in COLUMNS}
    return Trace(
        t=data["t"],
        count=count,
        counts_per_rev=cpr,
        timebase_hz=num("timebase_hz", C.COUNTER_TIMEBASE_HZ),
        period=num("period", period_default),
        edge_time=edge_time,
        edge_count=integers("edge_count"),
        monitor_count=integers("monitor_count"),
        theta_true=floats("theta_true"),
        omega_true=floats("omega_true"),
        alpha_true=floats("alpha_true"),
        meta={k: v for k, v in meta.items() if k not in ("counts_per_rev", "timebase_hz", "period")},
        extra=extra,
    )


def dumps(trace: Trace) -> str:
    buf = io.StringIO()
    write(trace, buf)
    return buf.getvalue()


def loads(text: str) -> Trace:
    return read(io.StringIO(text))
