"""A live Foxglove view of one target: a Foxglove WebSocket server fed from the Zenoh client.

:class:`FoxgloveBridge` serves, with the ``foxglove-sdk`` server (subprotocol
``foxglove.sdk.v1``):

* ``/telemetry``, ``/status`` and ``/events``: the target's telemetry (one JSON message per
  tick, every channel a typed field with its unit), status and events, with the JSON Schemas
  of :mod:`hapticbox.host.foxglove_schemas`. ``every = N`` sends every N-th tick only (the
  Plot panel needs no more than a few hundred points a second).
* the **parameters** capability: the target's active set as parameters named as ``hbox set``
  takes them (``environment.stiffness``, ``safety.torque_limit``, ...; every scalar field,
  not the arrays and tables, which ``hbox deploy`` sends). A ``setParameters`` goes through
  exactly what ``hbox set`` does (:func:`set_fields`: the active set fetched, the fields
  replaced and revalidated by :meth:`~hapticbox.common.params.ParameterSet.with_values`,
  deployed, validated again by the target, under this host's control lease). A refused edit
  changes nothing: the server answers with the values in force, and a status message
  (level error, id ``hbox-set-refused``) to every client names each field and the reason,
  e.g. ``hbox set refused: environment.stiffness: -2.0 is out of range: must be ≥ 0 and ≤ 1e+06``.
  A deploy from anywhere (an event ``deploy``) publishes the new values to the clients that
  subscribed to parameter updates.
* a warning status message for each fault, e-stop and watchdog event.

The server binds where it is told (:data:`DEFAULT_HOST` ``127.0.0.1`` by default); it has no
authentication, so ``hbox foxglove`` refuses any other address unless asked twice. Imports
nothing from :mod:`hapticbox.target`: the target is reached over Zenoh only.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections.abc import Callable, Mapping
from typing import Any, Final

import foxglove
from foxglove import Capability, Parameter, StatusLevel
from foxglove.websocket import ChannelView, Client, ServerListener, WebSocketServer
from hapticbox.common.errors import DeployRefusedError, HapticBoxError, NetworkError, ParameterError
from hapticbox.common.messages import Event, Reply, Status, TelemetryBatch
from hapticbox.common.params import ParameterSet, Scalar
from hapticbox.host.client import HostClient, Subscription
from hapticbox.host.foxglove_schemas import (
    EVENT_SCHEMA,
    STATUS_SCHEMA,
    TELEMETRY_SCHEMA,
    Clock,
    event_message,
    status_message,
    telemetry_messages,
)

__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "REFUSED_STATUS_ID",
    "FoxgloveBridge",
    "parameter_fields",
    "set_fields",
]

_log = logging.getLogger(__name__)

DEFAULT_HOST: Final = "127.0.0.1"
DEFAULT_PORT: Final = 8765
#: the id of the status message that says why an edit was refused
REFUSED_STATUS_ID: Final = "hbox-set-refused"
#: event kinds that are also shown as a warning status message
_ALARM_EVENTS: Final = frozenset({"fault", "estop", "watchdog"})


def parameter_fields(pset: ParameterSet) -> dict[str, Scalar]:
    """Every scalar field of a set by its dotted name, as ``hbox set`` names it
    (``environment.stiffness``, ``device.settings.baud``); arrays and tables of tables
    (operator rows, scheduled faults) are left out."""
    out: dict[str, Scalar] = {}

    def walk(node: Mapping[str, Any], prefix: str) -> None:
        for k, v in node.items():
            if isinstance(v, Mapping):
                walk(v, f"{prefix}{k}.")
            elif isinstance(v, (bool, int, float, str)):
                out[f"{prefix}{k}"] = v

    walk(pset.to_dict(), "")
    return out


def set_fields(
    client: HostClient, target: str, updates: Mapping[str, Any], *, force: bool = False
) -> tuple[ParameterSet, Reply]:
    """What ``hbox set KEY=VALUE ...`` does, for values already typed: :meth:`HostClient.set_fields`
    (the one implementation both use)."""
    return client.set_fields(target, updates, force=force)


def _parameter(name: str, value: Scalar) -> Parameter:
    if isinstance(value, float):  # a whole-valued float stays a float on the wire
        return Parameter(name, value=value, type=foxglove.ParameterType.Float64)
    return Parameter(name, value=value)


class _Listener(ServerListener):
    def __init__(self, bridge: FoxgloveBridge) -> None:
        self._bridge = bridge

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        _log.debug("client %d subscribed to %s", client.id, channel.topic)

    def on_get_parameters(
        self, client: Client, param_names: list[str], request_id: str | None = None
    ) -> list[Parameter]:
        return self._guarded(lambda: self._bridge._get_parameters(param_names), param_names)

    def on_set_parameters(
        self, client: Client, parameters: list[Parameter], request_id: str | None = None
    ) -> list[Parameter]:
        names = [p.name for p in parameters]
        return self._guarded(lambda: self._bridge._set_parameters(parameters), names)

    def _guarded(self, call: Callable[[], list[Parameter]], names: list[str]) -> list[Parameter]:
        """A failure of ours is logged and said to the clients (the SDK would only drop the answer)."""
        try:
            return call()
        except Exception as exc:
            _log.exception("foxglove parameter request failed")
            self._bridge._say(f"hbox foxglove: internal error: {exc!r}", StatusLevel.Error)
            return self._bridge._current(names)


class FoxgloveBridge:
    """One target's telemetry, status, events and parameters on a Foxglove WebSocket server.

    Args:
        client: an open :class:`~hapticbox.host.client.HostClient` (left open by :meth:`close`).
        target: the target's id (resolved already).
        host, port: where the server listens (``port = 0``: a free port, see :attr:`port`).
        every: send every ``every``-th tick of telemetry (≥ 1).

    :meth:`start` subscribes and starts the server; :meth:`close` stops both. Counters:
    :attr:`samples_sent` (ticks logged to ``/telemetry`` while a client subscribed),
    :attr:`sets_applied`, :attr:`sets_refused` and :attr:`last_refusal` (the (field, reason)
    pairs of the last refused edit).
    """

    def __init__(
        self,
        client: HostClient,
        target: str,
        *,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        every: int = 1,
        name: str | None = None,
    ) -> None:
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ParameterError([("every", f"{every!r}: must be an integer ≥ 1")])
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ParameterError([("port", f"{port!r}: must be an integer in 0 … 65535")])
        self.client = client
        self.target = target
        self.host = host
        self.every = every
        self._port = port
        self._name = name or f"hapticbox {target}"
        self.samples_sent = 0
        self.sets_applied = 0
        self.sets_refused = 0
        self.last_refusal: list[tuple[str, str]] = []
        self._clock = Clock()
        self._next_seq: int | None = None
        self._phase = 0  # ticks to skip before the next one sent (every > 1)
        self._values: dict[str, Scalar] = {}
        self._set_lock = threading.Lock()
        self._refresh: queue.SimpleQueue[bool] = queue.SimpleQueue()
        self._subs: list[Subscription] = []
        self._server: WebSocketServer | None = None
        self._worker: threading.Thread | None = None
        self._ctx = foxglove.Context()
        self._telemetry = foxglove.Channel("/telemetry", schema=TELEMETRY_SCHEMA, context=self._ctx)
        self._status = foxglove.Channel("/status", schema=STATUS_SCHEMA, context=self._ctx)
        self._events = foxglove.Channel("/events", schema=EVENT_SCHEMA, context=self._ctx)

    @property
    def port(self) -> int:
        """The port the server listens on (the one chosen when ``port = 0`` was asked)."""
        return self._server.port if self._server is not None else self._port

    @property
    def url(self) -> str:
        """``ws://HOST:PORT``: what Foxglove's "Open connection" → Foxglove WebSocket takes."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def app_url(self) -> str | None:
        """A Foxglove web-app link that opens this server as its data source (None: stopped)."""
        return self._server.app_url() if self._server is not None else None

    # --- life cycle ------------------------------------------------------------------
    def start(self) -> FoxgloveBridge:
        """Fetch the active set, start the server, subscribe to the target. Raises
        NetworkError if the server cannot listen there (port taken, address not local)."""
        self._values = parameter_fields(ParameterSet.from_toml(self.client.get_params(self.target).toml))
        try:
            self._server = foxglove.start_server(
                name=self._name,
                host=self.host,
                port=self._port,
                capabilities=[Capability.Parameters],
                server_listener=_Listener(self),
                context=self._ctx,
            )
        except Exception as exc:  # the SDK raises its own error type (a RuntimeError today)
            raise NetworkError(
                f"cannot serve the Foxglove WebSocket on {self.host}:{self._port}: {exc}"
            ) from None
        self._worker = threading.Thread(target=self._refresh_loop, name="hbox-foxglove-params", daemon=True)
        self._worker.start()
        self._subs = [
            self.client.subscribe_telemetry(self.target, self._on_batch),
            self.client.subscribe_status(self.target, self._on_status),
            self.client.subscribe_events(self.target, self._on_event),
        ]
        return self

    def close(self) -> None:
        """Unsubscribe and stop the server (idempotent)."""
        subs, self._subs = self._subs, []
        for sub in subs:
            sub.close()
        self._refresh.put(False)
        worker, self._worker = self._worker, None
        if worker is not None:
            worker.join(timeout=5.0)
        server, self._server = self._server, None
        if server is not None:
            server.stop()

    def __enter__(self) -> FoxgloveBridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- from the target (zenoh threads) -------------------------------------------------
    def _on_batch(self, batch: TelemetryBatch) -> None:
        seq = int(batch.seq)
        if self._next_seq is not None and seq < self._next_seq:
            self._clock.rebase()  # the target restarted: so did its device time
        self._next_seq = seq + batch.n
        if not self._telemetry.has_sinks():
            return  # nobody looks: encode nothing
        skip = self._phase
        if skip >= batch.n:
            self._phase -= batch.n
            return
        cols = {k: v[skip:] for k, v in batch.channels.items() if k != "seq"}
        msgs = telemetry_messages(seq + skip, cols, self._clock, every=self.every)
        self._phase = (skip - batch.n) % self.every
        for _seq, log_time, data in msgs:
            self._telemetry.log(data, log_time=log_time)
        self.samples_sent += len(msgs)

    def _on_status(self, s: Status) -> None:
        self._status.log(status_message(s), log_time=self._clock.log_time(s.t))

    def _on_event(self, e: Event) -> None:
        self._events.log(event_message(e), log_time=self._clock.log_time(e.t))
        if e.kind == "deploy":
            self._refresh.put(True)
        server = self._server
        if e.kind in _ALARM_EVENTS and server is not None:
            server.publish_status(f"{self.target}: {e.kind}: {e.detail}", StatusLevel.Warning)

    def _refresh_loop(self) -> None:
        """Publish the values of a newly deployed set (the zenoh thread that brings the event
        may not make a request of its own, so this thread does)."""
        while self._refresh.get():
            try:
                fields = parameter_fields(ParameterSet.from_toml(self.client.get_params(self.target).toml))
            except HapticBoxError as exc:
                _log.warning("cannot read %s's parameters: %s", self.target, exc)
                continue
            with self._set_lock:
                changed = [n for n, v in fields.items() if self._values.get(n, _MISSING) != v]
                self._values = fields
            server = self._server
            if changed and server is not None:
                server.publish_parameter_values([_parameter(n, fields[n]) for n in changed])

    # --- parameters (the server's threads) -------------------------------------------------
    def _current(self, names: list[str]) -> list[Parameter]:
        values = self._values
        wanted = names or list(values)
        return [_parameter(n, values[n]) for n in wanted if n in values]

    def _get_parameters(self, names: list[str]) -> list[Parameter]:
        try:
            fields = parameter_fields(ParameterSet.from_toml(self.client.get_params(self.target).toml))
        except HapticBoxError as exc:  # the target is away: what was last seen, and why
            self._say(f"{self.target}: cannot read the active parameter set: {exc}", StatusLevel.Warning)
            return self._current(names)
        with self._set_lock:
            self._values = fields
        return self._current(names)

    def _set_parameters(self, parameters: list[Parameter]) -> list[Parameter]:
        names = [p.name for p in parameters]
        updates: dict[str, Any] = {}
        errors: list[tuple[str, str]] = []
        for p in parameters:
            value = p.get_value()
            if value is None:
                errors.append((p.name, "no value: a field of the set cannot be unset"))
            elif isinstance(value, (bytes, list, dict)):
                kind = type(value).__name__
                errors.append(
                    (p.name, f"a {kind} value: only scalar fields are set here (hbox deploy sends arrays)")
                )
            elif isinstance(value, float) and not math.isfinite(value):
                errors.append((p.name, f"{value!r} is not finite (NaN and Inf are refused)"))
            else:
                updates[p.name] = value
        text = "; ".join(f"{field}: {why}" for field, why in errors)
        with self._set_lock:
            if not errors:
                try:
                    pset, _reply = set_fields(self.client, self.target, updates)
                except (ParameterError, DeployRefusedError) as exc:
                    errors = list(exc.errors) or [("<set>", getattr(exc, "message", str(exc)))]
                    text = str(exc)  # word for word what `hbox set` prints
                except HapticBoxError as exc:
                    errors, text = [("<target>", str(exc))], str(exc)
                else:
                    self._values = parameter_fields(pset)
                    self.sets_applied += 1
                    return self._current(names)
            self.sets_refused += 1
            self.last_refusal = errors
        self._say(f"hbox set refused: {text}", StatusLevel.Error, REFUSED_STATUS_ID)
        return self._current(names)  # the values in force: the panel shows the edit undone

    def _say(self, message: str, level: StatusLevel, status_id: str | None = None) -> None:
        server = self._server
        if server is not None:
            server.publish_status(message, level, status_id)


_MISSING: Final = object()
