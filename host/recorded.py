"""Telemetry in memory as named numpy arrays with units: what :meth:`Rig.record` returns.

A :class:`Recorded` holds every sample of a stretch of telemetry, joined from its
:class:`~hapticbox.common.messages.TelemetryBatch` messages in arrival order (the
caller never joins batches): ``rec["velocity"]`` or ``rec.velocity`` is a float64 array
(rad/s), ``rec.units["velocity"] == "rad/s"`` (the wire schema's units,
:data:`hapticbox.host.recording.UNITS`), ``rec.time`` is t − t[0] (s from the first
sample, the time base of the plots and the demo's summary), ``rec.seq`` the sequence
numbers and ``rec.gaps`` the gap table (index, expected seq, got seq, lost) exactly as a
recording stores it, so lost samples are counted, never hidden.

:attr:`Recorded.sets` lists the parameter-set revisions in force during the stretch
(revision → the set's TOML, when the rig deployed it and so knows it) and
:attr:`Recorded.changes` the live changes made meanwhile (device time, revision,
fields). :meth:`Recorded.save` writes an ordinary recording (``hbox plot``,
``hbox export`` read it) with the set of every later revision in a root attribute
``params_toml_r<N>`` (:func:`revision_sets` reads them back), so the figures' captions
follow the set in force.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import RecordingError
from hapticbox.common.messages import TelemetryBatch
from hapticbox.common.params import ParameterSet
from hapticbox.host.recording import UNITS, Recorder, RunInfo, gaps_of

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: root attribute holding revision N's set (TOML) in a saved recording (revisions after the first)
REVISION_SET_ATTR: Final = "params_toml_r{revision}"


def revision_sets(attrs: Mapping[str, Any]) -> dict[int, str]:
    """Revision → set TOML stored in a recording's root attributes: the run's own
    (``params_toml`` at ``revision``) and every ``params_toml_r<N>``."""
    out: dict[int, str] = {}
    first = attrs.get("params_toml", "")
    if first:
        out[int(attrs.get("revision", 0))] = str(first)
    prefix = REVISION_SET_ATTR.split("{", 1)[0]
    for k, v in attrs.items():
        if k.startswith(prefix) and k[len(prefix) :].isdigit() and v:
            out[int(k[len(prefix) :])] = str(v)
    return out


@dataclass(frozen=True)
class SetChange:
    """A live change made during a recording: requested at device time ``t`` (s from the first
    sample), in force from revision ``revision`` (the ``revision`` channel says from which tick)."""

    t: float
    revision: int
    fields: Mapping[str, object]


@dataclass
class Recorded:
    """Telemetry samples as named arrays (see the module docstring)."""

    seq: IntArray
    channels: dict[str, FloatArray]
    units: Mapping[str, str]
    device_id: str = ""
    loop_rate: float = math.nan
    #: revision → the set's TOML, for the revisions the rig knows (the first one's at least)
    sets: dict[int, str] = field(default_factory=dict)
    changes: list[SetChange] = field(default_factory=list)

    @classmethod
    def from_batches(cls, batches: Iterable[TelemetryBatch], **kw: Any) -> Recorded:
        """Join batches, in the order given, into one array per channel (``seq`` apart)."""
        bs = [b for b in batches if b.n]
        if not bs:
            raise RecordingError("no telemetry samples arrived")
        names = [n for n in bs[0].channels if n != "seq"]
        seq = np.concatenate([np.arange(b.seq, b.seq + b.n, dtype=np.int64) for b in bs])
        channels = {
            n: np.concatenate([np.asarray(b.channels[n], dtype=np.float64) for b in bs]) for n in names
        }
        units = {n: UNITS.get(n, "") for n in names}
        return cls(seq, channels, units, **kw)

    # --- access ----------------------------------------------------------------------
    def __getitem__(self, name: str) -> FloatArray:
        try:
            return self.channels[name]
        except KeyError:
            raise KeyError(f"no channel {name!r}: one of {', '.join(self.channels)}") from None

    def __getattr__(self, name: str) -> FloatArray:
        channels: dict[str, FloatArray] | None = self.__dict__.get("channels")
        if channels is not None and name in channels:
            return channels[name]
        raise AttributeError(f"{type(self).__name__} has no attribute or channel {name!r}")

    @property
    def n(self) -> int:
        """Samples held."""
        return len(self.seq)

    @property
    def time(self) -> FloatArray:
        """t − t[0], s: device time from the first sample."""
        t = self.channels["t"]
        out: FloatArray = t - t[0]
        return out

    @property
    def gaps(self) -> IntArray:
        """(g, 4): index, expected seq, got seq, lost, as :func:`~hapticbox.host.recording.gaps_of`."""
        return gaps_of(self.seq)

    @property
    def lost(self) -> int:
        """Samples lost in forward sequence jumps."""
        g = self.gaps
        return int(g[:, 3][g[:, 3] > 0].sum()) if len(g) else 0

    def revisions(self) -> list[tuple[float, int]]:
        """(s from the first sample, revision) at the first sample and at every change of the
        ``revision`` channel."""
        rev = self.channels["revision"]
        at = np.concatenate(([0], np.flatnonzero(np.diff(rev) != 0) + 1))
        tt = self.time
        return [(float(tt[i]), int(rev[i])) for i in at]

    # --- saving ----------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write an HDF5 recording (the format of ``hbox record``), each known later revision's
        set in ``params_toml_r<N>``."""
        first = int(self.channels["revision"][0]) if "revision" in self.channels and self.n else 0
        toml = self.sets.get(first, "")
        extra: dict[str, str | float | int | bool] = {
            REVISION_SET_ATTR.format(revision=r): text for r, text in self.sets.items() if r != first
        }
        if toml:
            info = RunInfo.from_params(
                ParameterSet.from_toml(toml), device_id=self.device_id, revision=first, extra=extra
            )
        else:
            info = RunInfo(device_id=self.device_id, revision=first, loop_rate=self.loop_rate, extra=extra)
        p = Path(path)
        with Recorder(p, list(self.channels), info) as rec:
            rec.append(self.seq, self.channels)
        return p
