"""Telemetry, status and events as JSON messages with JSON Schemas, for Foxglove and MCAP.

The Foxglove bridge (:mod:`hapticbox.host.foxglove`) serves these messages and the MCAP writer
(:mod:`hapticbox.host.mcap_export`) stores them, so a live view and a file read the same way.

Topics and their messages (``encoding = "json"``, ``schema_encoding = "jsonschema"``):

==============  =========================  =====================================================
topic           schema (``title``)         one message per
==============  =========================  =====================================================
``/telemetry``  ``hapticbox.Telemetry``    loop tick: every channel of
                                           :data:`hapticbox.common.telemetry.CHANNELS`
``/status``     ``hapticbox.Status``       status of the target (about 10 Hz)
``/events``     ``hapticbox.Event``        event of the target (deploy, fault, e-stop, ...)
``/gaps``       ``hapticbox.Gap``          sequence gap (MCAP only; samples that never arrived)
==============  =========================  =====================================================

One topic carries all channels, one message a tick: Foxglove's Plot panel plots one point per
message at a message path such as ``/telemetry.position``, and every field of a tick then
shares its time stamp. Each field's schema has its SI unit in ``unit`` and in its
``description`` (``"estimated knob angle [rad]"``); counts and codes (``seq``, ``count``,
``mode``, ``safety_state``, ``fault``, ...) are ``integer``, the rest ``number`` (a count that
is not a whole number, which the target never sends, is written as it is, not rounded). JSON has no
NaN: a channel whose value is NaN in a tick ("none", e.g. ``theta_ref`` outside admittance, the
truth channels on hardware), or ±inf, is left out of that tick's message, so no field is
``required`` (a reader takes a missing field for NaN).
Python's ``json`` writes a float64 with ``repr``, which reads back bit for bit.

Time stamps. A message's log time is ``T = T₀ + t`` in ns since the Unix epoch, with ``t`` the
sample's device time (s) and ``T₀ = T_wall − t`` fixed at the first sample (and again when the
sequence goes backwards: the target restarted), so samples keep the device's spacing (1 ms at
1 kHz) rather than the batches' arrival jitter (about 10 ms).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from hapticbox.common.messages import Event, Status
from hapticbox.common.telemetry import CHANNELS

__all__ = [
    "EVENT_SCHEMA",
    "GAP_SCHEMA",
    "INTEGER_CHANNELS",
    "STATUS_SCHEMA",
    "TELEMETRY_SCHEMA",
    "TOPICS",
    "Clock",
    "event_message",
    "gap_message",
    "status_message",
    "telemetry_messages",
]

#: names of the channels stored as JSON integers (counts and codes)
INTEGER_CHANNELS: Final = frozenset(c.name for c in CHANNELS if c.dtype == "int64")

TELEMETRY_SCHEMA: Final[dict[str, Any]] = {
    "title": "hapticbox.Telemetry",
    "type": "object",
    "description": "one tick of the hapticbox loop; SI units; a channel that is NaN (none) is left out",
    "properties": {
        c.name: {
            "type": "integer" if c.dtype == "int64" else "number",
            "description": f"{c.meaning} [{c.unit}]",
            "unit": c.unit,
        }
        for c in CHANNELS
    },
}

_NUMBER: Final = {"type": "number"}
_LOOP_FIELDS: Final = {
    "ticks": {"type": "integer", "description": "ticks run [1]", "unit": "1"},
    "misses": {"type": "integer", "description": "ticks that started too late [1]", "unit": "1"},
    "lateness_p50": {**_NUMBER, "description": "wake-up lateness, median [s]", "unit": "s"},
    "lateness_p99": {**_NUMBER, "description": "wake-up lateness, 99th percentile [s]", "unit": "s"},
    "lateness_max": {**_NUMBER, "description": "wake-up lateness, maximum [s]", "unit": "s"},
    "body_p50": {**_NUMBER, "description": "tick execution time (TET), median [s]", "unit": "s"},
    "body_max": {**_NUMBER, "description": "tick execution time (TET), maximum [s]", "unit": "s"},
}

STATUS_SCHEMA: Final[dict[str, Any]] = {
    "title": "hapticbox.Status",
    "type": "object",
    "description": "the target's state, parameter revision and loop statistics (about 10 Hz)",
    "properties": {
        "device_id": {"type": "string", "description": "the target"},
        "state": {"type": "string", "description": "idle, running, stopping, fault or estop"},
        "revision": {"type": "integer", "description": "revision of the parameter set in force [1]"},
        "param_hash": {"type": "string", "description": "SHA-256 of the set in force (hex)"},
        "faults": {"type": "array", "items": {"type": "string"}, "description": "active faults"},
        "owner": {"type": "string", "description": "host holding the control lease ('' when free)"},
        "stopped": {"type": "string", "description": "why and when it last stopped running ('' if not yet)"},
        "t": {**_NUMBER, "description": "device time of the status [s]", "unit": "s"},
        "loop": {"type": "object", "description": "real-time loop statistics", "properties": _LOOP_FIELDS},
    },
    "required": ["device_id", "state", "revision", "param_hash", "faults", "owner", "stopped", "t", "loop"],
}

EVENT_SCHEMA: Final[dict[str, Any]] = {
    "title": "hapticbox.Event",
    "type": "object",
    "description": "something that happened on the target, published once",
    "properties": {
        "device_id": {"type": "string", "description": "the target"},
        "kind": {"type": "string", "description": "deploy, fault, estop, start, stop, reset, lease, ..."},
        "detail": {"type": "string", "description": "what happened, in words"},
        "t": {**_NUMBER, "description": "device time of the event [s]", "unit": "s"},
    },
    "required": ["device_id", "kind", "detail", "t"],
}

GAP_SCHEMA: Final[dict[str, Any]] = {
    "title": "hapticbox.Gap",
    "type": "object",
    "description": "a sequence gap: samples of the loop that never reached the file",
    "properties": {
        "index": {"type": "integer", "description": "samples stored before the gap [1]"},
        "expected_seq": {"type": "integer", "description": "sequence number that should have come"},
        "got_seq": {"type": "integer", "description": "sequence number that came"},
        "lost": {"type": "integer", "description": "got − expected; negative: the target restarted"},
    },
    "required": ["index", "expected_seq", "got_seq", "lost"],
}

#: topic -> schema
TOPICS: Final[Mapping[str, dict[str, Any]]] = {
    "/telemetry": TELEMETRY_SCHEMA,
    "/status": STATUS_SCHEMA,
    "/events": EVENT_SCHEMA,
    "/gaps": GAP_SCHEMA,
}

_NS: Final = 1_000_000_000


class Clock:
    """Log times of samples: ``T = T₀ + t`` (ns), ``T₀ = T_wall − t`` at the first sample.

    :meth:`rebase` fixes ``T₀`` anew (a target that restarted: its ``t`` starts again at 0).
    ``wall_ns`` gives the wall clock (default :func:`time.time_ns`), for an export the time the
    recording was made.
    """

    def __init__(self, wall_ns: int | None = None) -> None:
        self._wall_ns = wall_ns
        self._t0_ns: int | None = None

    def rebase(self) -> None:
        self._t0_ns = None

    def log_time(self, t: float) -> int:
        """The log time (ns since the epoch) of a sample at device time ``t`` (s); ``t`` NaN: now."""
        if not math.isfinite(t):
            return time.time_ns() if self._t0_ns is None else self._t0_ns
        t_ns = round(t * _NS)
        if self._t0_ns is None:
            wall = time.time_ns() if self._wall_ns is None else self._wall_ns
            self._t0_ns = wall - t_ns
        return max(0, self._t0_ns + t_ns)


def telemetry_messages(
    first_seq: int, channels: Mapping[str, npt.ArrayLike], clock: Clock, *, every: int = 1
) -> list[tuple[int, int, bytes]]:
    """``(seq, log_time_ns, json_bytes)`` for every ``every``-th sample of a batch of columns.

    ``channels`` maps channel names to equal-length columns (a
    :class:`~hapticbox.common.messages.TelemetryBatch`'s, or a recording's); names outside
    :data:`~hapticbox.common.telemetry.NAMES` are kept as numbers too. ``seq`` is the ``seq``
    column's value when there is one, else ``first_seq + i``. NaN values are left out.
    """
    names = [n for n in channels if n != "seq"]
    cols = [np.asarray(channels[n], dtype=np.float64).reshape(-1) for n in names]
    n = len(cols[0]) if cols else 0
    seq_col = (
        np.asarray(channels["seq"], dtype=np.float64).reshape(-1).astype(np.int64)
        if "seq" in channels
        else np.arange(n, dtype=np.int64) + int(first_seq)
    )
    t_index = names.index("t") if "t" in names else -1
    ints = [name in INTEGER_CHANNELS for name in names]
    rows = np.column_stack(cols).tolist() if cols else [[] for _ in range(n)]
    out: list[tuple[int, int, bytes]] = []
    for i in range(0, n, max(1, int(every))):
        row = rows[i]
        seq = int(seq_col[i])
        msg: dict[str, float | int] = {"seq": seq}
        for name, is_int, v in zip(names, ints, row, strict=True):
            if math.isfinite(v):  # JSON has neither NaN nor ±inf: such a value is left out
                msg[name] = int(v) if is_int and v.is_integer() else v  # never rounded
        t = row[t_index] if t_index >= 0 else math.nan
        out.append((seq, clock.log_time(t), json.dumps(msg, allow_nan=False).encode()))
    return out


def status_message(s: Status) -> dict[str, Any]:
    """A :class:`~hapticbox.common.messages.Status` as a ``hapticbox.Status`` message."""
    lp = s.loop
    return {
        "device_id": s.device_id,
        "state": s.state,
        "revision": s.revision,
        "param_hash": s.param_hash,
        "faults": list(s.faults),
        "owner": s.owner,
        "stopped": s.stopped,
        "t": s.t,
        "loop": {
            "ticks": lp.ticks,
            "misses": lp.misses,
            "lateness_p50": lp.lateness_p50,
            "lateness_p99": lp.lateness_p99,
            "lateness_max": lp.lateness_max,
            "body_p50": lp.body_p50,
            "body_max": lp.body_max,
        },
    }


def event_message(e: Event) -> dict[str, Any]:
    """An :class:`~hapticbox.common.messages.Event` as a ``hapticbox.Event`` message."""
    return {"device_id": e.device_id, "kind": e.kind, "detail": e.detail, "t": e.t}


def gap_message(index: int, expected_seq: int, got_seq: int, lost: int) -> dict[str, int]:
    """One row of the gap table as a ``hapticbox.Gap`` message."""
    return {"index": index, "expected_seq": expected_seq, "got_seq": got_seq, "lost": lost}
