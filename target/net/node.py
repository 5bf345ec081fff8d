"""The target's network face: liveliness, queryables and publishers on Zenoh.

:class:`TargetNode` serves one device id (keys from :class:`~hapticbox.common.keys.DeviceKeys`):

* the liveliness token ``hbox/<id>/alive``, declared *after* the queryables (so
  a host that sees it can query at once) and undeclared first on close;
* queryables ``params`` (no payload -> :class:`ParamsMessage`), ``deploy``
  (:class:`Deploy` -> :class:`Reply`), ``command`` (:class:`Command`
  -> :class:`Reply`) and ``estop`` (a :class:`Command` of kind estop only).
  A deploy or command is sent on ``.../deploy/<host>`` or ``.../command/<host>``:
  the key names the sender (so TLS access control, which sees keys, binds it to
  the certificate), and a request whose payload names another ``host_id`` is
  refused; on the bare key (no name) the payload's ``host_id`` is taken as is.
  An e-stop on ``.../estop/<host>`` is taken as ``<host>``'s whatever its payload
  says (a payload naming someone else is reported in the event, never refused: an
  e-stop always acts); on the bare ``.../estop`` its payload's name is taken, and
  under access control the event says that name is a claim;
* a liveliness subscriber on ``hbox/<id>/host/**``: each host session that may
  hold the control lease holds a token ``hbox/<id>/host/<host>/<zid>``; when the
  last one of a host goes (its process died or closed), ``service.host_gone(host)``
  is called (if the service has it), on zenoh's thread;
  A request that does not decode (malformed, over the 1 MiB cap, wrong
  schema version or type) gets ``reply_err`` with an encoded
  ``Reply(ok=False, message=...)``; so does a service that raises. The
  service is never called with garbage, and no callback lets an exception
  escape into zenoh;
* publishers ``status`` (a thread calls ``service.status()`` every
  ``status_period`` s, 0.1 s by default), ``events`` and ``telemetry``. Every
  publication's zenoh attachment is this session's zid (its text, UTF-8), the one
  that answers the target's queries: a host refuses samples for this id from
  another source (an impostor session; without TLS that is a check, not a proof:
  a forger can copy the zid).

Hand-off. :meth:`publish_telemetry` and :meth:`publish_event` are called by
the daemon's telemetry pump (the loop itself runs in another process and never
touches the network) and never block it: each is one ``qsize()`` and one
``put_nowait()`` on a ``queue.SimpleQueue`` (C-implemented, lock-free from
Python's point of view, never blocks), or a counted drop when the queue holds
its bound. No lock in this module is ever taken by those calls. Publisher
threads drain the queues; encoding and ``put`` happen there.

QoS, chosen by measurement (a subscriber in another process on loopback, 21
float64 channels, this 2-vCPU VM; numbers in the module's commit report):

* telemetry: reliable, ``CongestionControl.BLOCK``, express off, priority
  DATA. Paced at 1 kHz (2000 one-sample batches) every mode delivered all
  2000 in order, latency p50 0.25 ms / p99 0.7-1.9 ms; express only added
  latency (p50 0.30-0.36 ms). With the subscriber SIGSTOPped for 1.5 s at a
  17 MB/s stress load, BLOCK lost nothing inside zenoh (the bounded queue
  here refused 150 batches, counted in :attr:`NodeStats.telemetry_dropped`),
  whereas DROP lost 331 of 3000 *silently*. Blocking stalls only the
  telemetry publisher thread (zenoh releases the GIL while it waits; the
  caller's ``publish_telemetry`` stayed under 3 ms worst case, 0.2 ms p99),
  never the caller. So loss happens in one place and is counted; the host
  also sees it as a gap in ``TelemetryBatch.seq``. Express stays off: with
  express and default queues samples were lost during VM stalls (field
  notes). A subscriber hung longer than the lease (2 s) is disconnected, and
  what was in flight to it is lost;
* events: reliable, BLOCK, priority INTERACTIVE_HIGH (rare, must not be lost);
* status: ``CongestionControl.DROP``, priority DATA (the next one comes in 0.1 s).

Thread safety of the service: queryable callbacks run on zenoh's threads and
may overlap (an e-stop is not queued behind a slow deploy); ``status()`` runs
on the status thread. The service must make its own methods thread-safe.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any, Final, Protocol, TypeVar, runtime_checkable

import zenoh
from hapticbox.common.errors import MessageError, NetworkError, ParameterError
from hapticbox.common.keys import DeviceKeys, Topic, host_of_token, sender_of
from hapticbox.common.messages import (
    ENCODING,
    MAX_MESSAGE_BYTES,
    Command,
    CommandKind,
    Deploy,
    DeviceMessage,
    Event,
    Message,
    ParamsMessage,
    Reply,
    Status,
    TelemetryBatch,
)
from hapticbox.common.netconfig import _reason
from hapticbox.common.security import AclFacts, acl_facts

__all__ = ["CouplesPeers", "NodeStats", "TargetNode", "TargetService", "WatchesHosts"]

_log = logging.getLogger(__name__)

#: default bound of the telemetry queue, batches (e.g. 2.56 s of 10-sample batches at 1 kHz).
DEFAULT_TELEMETRY_QUEUE: Final = 256
#: default bound of the event queue, events.
DEFAULT_EVENT_QUEUE: Final = 1024
#: default status period, s (10 Hz).
DEFAULT_STATUS_PERIOD: Final = 0.1
#: how long close() waits for each thread, s.
JOIN_TIMEOUT: Final = 2.0

_STOP: Final = object()
_HOST_ID_MAX: Final = 128  # Command.host_id's bound, characters
_Req = TypeVar("_Req", bound=Message)


@runtime_checkable
class TargetService(Protocol):
    """What the node needs from the daemon. Every method must be thread-safe."""

    def params(self) -> ParamsMessage | None:
        """The parameter set in force, or None when none is loaded."""
        ...

    def deploy(self, toml_text: str, host_id: str = "", force: bool = False) -> Reply:
        """Validate and (if valid) apply a parameter set given as TOML text, sent by ``host_id``
        (``force``: take the control lease over).

        A refused set is ``Reply(ok=False, errors=((field, message), ...))``.
        """
        ...

    def command(self, command: Command) -> Reply:
        """Carry out a command (start, stop, estop, reset, heartbeat)."""
        ...

    def status(self) -> Status:
        """The daemon's current status (called about every 0.1 s)."""
        ...


@runtime_checkable
class DescribesDevice(Protocol):
    """A service that can say what its device said of itself at connect."""

    def device(self) -> DeviceMessage | None:
        """The device's figures, or None before the loop connected it."""
        ...


@runtime_checkable
class WatchesHosts(Protocol):
    """A service that releases the control lease when its holder's sessions are all gone."""

    def host_gone(self, host_id: str) -> None:
        """The last liveliness token of ``host_id`` went away (called on zenoh's thread)."""
        ...


@runtime_checkable
class CouplesPeers(Protocol):
    """A service that couples its loop to a teleoperation peer over this node's session."""

    def attach_teleop(self, session: zenoh.Session) -> None:
        """The node's session is open (called once, after its keys are declared)."""
        ...


@dataclass
class NodeStats:
    """Counters of a :class:`TargetNode` (counts; single writers, read anywhere).

    The ``*_dropped`` counters are written by the producers and may undercount
    by a few if several threads drop at the same instant.
    """

    telemetry_sent: int = 0
    telemetry_dropped: int = 0
    events_sent: int = 0
    events_dropped: int = 0
    status_sent: int = 0
    requests: int = 0
    bad_requests: int = 0
    service_errors: int = 0
    publish_errors: int = 0
    hosts_gone: int = 0


def _payload_bytes(query: zenoh.Query) -> bytes | None:
    """The query's payload as bytes (``b""`` if absent), or None if it is over the size cap."""
    payload = query.payload
    if payload is None:
        return b""
    if len(payload) > MAX_MESSAGE_BYTES:
        return None
    return payload.to_bytes()


class TargetNode:
    """The network face of one target device.

    Args:
        session: an open ``zenoh.Session`` (not closed by :meth:`close`), or a
            ``zenoh.Config`` (a session is opened and closed by the node), or
            None for :func:`~hapticbox.common.netconfig.target_config` defaults.
        device_id: the device's id (KeyExprError if invalid).
        service: the daemon side, see :class:`TargetService`.
        status_period: seconds between status publications.
        telemetry_queue: bound of the telemetry queue, batches.
        event_queue: bound of the event queue, events.
        telemetry_congestion: congestion control of telemetry (default BLOCK, see the module doc).
        telemetry_express: express mode for telemetry (default off, see the module doc).
        identified: whether the names in request keys are bound to certificates (mutual TLS
            with access control); default: from ``session`` when it is a ``zenoh.Config``
            (its ``access_control`` is enabled), else False.
        revoked: certificate CNs (``<role>:<name>``) revoked (``hbox certs --revoke``); default:
            the deny list of ``session``'s access control when it is a ``zenoh.Config``. Deploys
            and commands on a revoked operator's key (or naming one) are refused, its host tokens
            ignored, a revoked target's teleoperation states refused (the link's
            ``refuse_peers``), even when a router in front of this node still lets them through;
            its e-stop still acts (the event says the certificate is revoked).

    Raises:
        NetworkError: the session could not be opened (e.g. the port is taken).
    """

    def __init__(
        self,
        session: zenoh.Session | zenoh.Config | None,
        device_id: str,
        service: TargetService,
        *,
        status_period: float = DEFAULT_STATUS_PERIOD,
        telemetry_queue: int = DEFAULT_TELEMETRY_QUEUE,
        event_queue: int = DEFAULT_EVENT_QUEUE,
        telemetry_congestion: zenoh.CongestionControl | None = None,
        telemetry_express: bool = False,
        identified: bool | None = None,
        revoked: Collection[str] | None = None,
    ) -> None:
        if status_period <= 0:
            raise ParameterError([("status_period", f"{status_period!r} s: must be > 0")])
        if telemetry_queue < 1 or event_queue < 1:
            raise ParameterError([("telemetry_queue/event_queue", "queue bounds must be >= 1")])
        self.keys = DeviceKeys(device_id)
        self.device_id = device_id
        self.stats = NodeStats()
        self._service = service
        self._status_period = float(status_period)
        self._tq_max = int(telemetry_queue)
        self._eq_max = int(event_queue)
        self._tq: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._eq: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._closed = False
        self._close_lock = threading.Lock()  # taken by close() only
        self._encoding = zenoh.Encoding(ENCODING)
        # host id -> zids of its sessions whose token is alive; written on zenoh's liveliness
        # thread only (one subscriber's callbacks do not overlap), under its own lock
        self._host_sessions: dict[str, set[str]] = {}
        self._hosts_lock = threading.Lock()

        facts = acl_facts(session) if isinstance(session, zenoh.Config) else AclFacts()
        #: the names in request keys are the certificates' (mutual TLS with access control)
        self.identified = facts.enabled if identified is None else bool(identified)
        #: the revoked certificates' CNs this node refuses (see the ``revoked`` argument)
        self.revoked = facts.revoked if revoked is None else frozenset(revoked)
        if isinstance(session, zenoh.Session):
            self._session = session
            self._owns_session = False
        else:
            if session is None:
                from hapticbox.common.netconfig import target_config

                session = target_config()
            try:
                self._session = zenoh.open(session)
            except zenoh.ZError as exc:
                raise NetworkError(
                    f"target {device_id!r}: cannot open the zenoh session: {_reason(exc)}"
                ) from None
            self._owns_session = True

        s = self._session
        self._declared: list[Any] = []
        self._attachment = str(s.zid()).encode()
        try:
            self._status_pub = s.declare_publisher(
                self.keys.status,
                encoding=self._encoding,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA,
                express=False,
            )
            self._event_pub = s.declare_publisher(
                self.keys.events,
                encoding=self._encoding,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.INTERACTIVE_HIGH,
                reliability=zenoh.Reliability.RELIABLE,
                express=False,
            )
            self._telemetry_pub = s.declare_publisher(
                self.keys.telemetry,
                encoding=self._encoding,
                congestion_control=telemetry_congestion or zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA,
                reliability=zenoh.Reliability.RELIABLE,
                express=telemetry_express,
            )
            self._declared += [self._status_pub, self._event_pub, self._telemetry_pub]
            for topic, handler in (
                (Topic.PARAMS, self._on_params),
                (Topic.DEVICE, self._on_device),
                (Topic.DEPLOY, self._on_deploy),
                (Topic.COMMAND, self._on_command),
                (Topic.ESTOP, self._on_estop),
            ):
                key = self.keys.served(topic)
                self._declared.append(s.declare_queryable(key, self._guard(key, handler), complete=True))
            self._declared.append(
                s.liveliness().declare_subscriber(self.keys.hosts, self._on_host_token, history=True)
            )
            self._token: Any = s.liveliness().declare_token(self.keys.alive)
            if isinstance(service, CouplesPeers):  # teleoperation: the daemon's link uses this session
                service.attach_teleop(s)
                peers = sorted(cn.partition(":")[2] for cn in self.revoked if cn.startswith("target:"))
                refuse = getattr(getattr(service, "teleop", None), "refuse_peers", None)
                if peers and callable(refuse):
                    refuse(peers)
        except BaseException:
            self._undeclare_all()
            if self._owns_session:
                self._session.close()  # type: ignore[no-untyped-call]
            raise

        self._stop = threading.Event()
        self._threads = [
            threading.Thread(
                target=self._telemetry_worker, name=f"hbox-net-telemetry-{device_id}", daemon=True
            ),
            threading.Thread(target=self._status_worker, name=f"hbox-net-status-{device_id}", daemon=True),
        ]
        for t in self._threads:
            t.start()

    # --- real-time hand-off ---------------------------------------------------

    def publish_telemetry(self, batch: TelemetryBatch) -> bool:
        """Queue a batch for publication; never blocks, takes no lock.

        Returns False (and counts a drop) when the queue is full or the node is closed.
        """
        if self._closed or self._tq.qsize() >= self._tq_max:
            self.stats.telemetry_dropped += 1
            return False
        self._tq.put_nowait(batch)
        return True

    def publish_event(self, event: Event) -> bool:
        """Queue an event for publication; callable from any thread, never blocks, takes no lock.

        Returns False (and counts a drop) when the queue is full or the node is closed.
        """
        if self._closed or self._eq.qsize() >= self._eq_max:
            self.stats.events_dropped += 1
            return False
        self._eq.put_nowait(event)
        return True

    def has_subscribers(self, topic: Topic = Topic.TELEMETRY) -> bool:
        """Whether anyone subscribes to this device's ``topic`` (status, events or telemetry).

        Cheap (no network round trip): the loop may skip building telemetry
        batches nobody listens to. False once closed.
        """
        pubs = {
            Topic.STATUS: self._status_pub,
            Topic.EVENTS: self._event_pub,
            Topic.TELEMETRY: self._telemetry_pub,
        }
        if topic not in pubs:
            raise NetworkError(f"{topic!r} is not a published topic (one of {', '.join(map(str, pubs))})")
        if self._closed:
            return False
        try:
            status = pubs[Topic(topic)].matching_status
        except Exception:
            return False
        return bool(getattr(status, "matching", status))

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has begun."""
        return self._closed

    # --- queryables -------------------------------------------------------------

    def _guard(self, key: str, handler: Callable[[zenoh.Query], Message]) -> Callable[[zenoh.Query], None]:
        """Wrap a handler: reply with its answer, or reply_err; always finalize the query."""

        named = key.endswith("/**")

        def callback(query: zenoh.Query) -> None:
            try:
                with query:
                    self.stats.requests += 1
                    try:
                        answer = handler(query)
                        payload = answer.encode()
                    except _BadRequestError as exc:
                        self.stats.bad_requests += 1
                        self._reply_err(query, str(exc))
                        return
                    except Exception as exc:
                        self.stats.service_errors += 1
                        _log.exception("%s: request failed", key)
                        self._reply_err(
                            query, f"internal error on {self.device_id!r}: {type(exc).__name__}: {exc}"
                        )
                        return
                    # a named request is answered on its own (concrete, checked) key
                    query.reply(str(query.key_expr) if named else key, payload, encoding=self._encoding)
            except Exception:  # never into zenoh
                _log.exception("%s: cannot reply", key)

        return callback

    def _reply_err(self, query: zenoh.Query, message: str) -> None:
        query.reply_err(Reply.failure(message[:4000]).encode(), encoding=self._encoding)

    @staticmethod
    def _decode(query: zenoh.Query, cls: type[_Req], what: str) -> _Req:
        data = _payload_bytes(query)
        if data is None:
            raise _BadRequestError(f"bad {what} request: payload exceeds the {MAX_MESSAGE_BYTES}-byte limit")
        try:
            return cls.decode(data)
        except MessageError as exc:
            raise _BadRequestError(f"bad {what} request: {exc}") from None

    def _on_params(self, query: zenoh.Query) -> ParamsMessage:
        params = self._service.params()
        if params is None:
            raise _BadRequestError(f"{self.device_id!r} has no parameter set loaded")
        if not isinstance(params, ParamsMessage):
            raise TypeError(f"service.params() returned {type(params).__name__}, not ParamsMessage")
        return params

    def _on_device(self, query: zenoh.Query) -> DeviceMessage:
        service = self._service
        info = service.device() if isinstance(service, DescribesDevice) else None
        if info is None:
            raise _BadRequestError(f"{self.device_id!r} has no device information yet")
        return info

    def _sender(self, query: zenoh.Query, topic: Topic, host_id: str) -> None:
        """Check that the key's name (if any) is the payload's ``host_id``: under TLS the key is
        what access control bound to the certificate, so a payload naming another host is
        refused, never believed."""
        try:
            name = sender_of(query.key_expr, self.device_id, topic)
        except Exception as exc:
            raise _BadRequestError(f"bad {topic.value} request: {exc}") from None
        if name is not None and name != host_id:
            raise _BadRequestError(
                f"{topic.value} refused: sent on {query.key_expr} as {name!r}, but its host_id "
                f"says {host_id!r}: a host sends only under its own name"
            )
        if self._revoked_operator(host_id):
            raise _BadRequestError(
                f"{topic.value} refused: the certificate operator:{host_id} is revoked "
                "(hbox certs --revoke): a router in front of this target still let it through"
            )

    def _revoked_operator(self, name: str) -> bool:
        return bool(self.revoked) and f"operator:{name}" in self.revoked

    def _on_deploy(self, query: zenoh.Query) -> Reply:
        msg = self._decode(query, Deploy, "deploy")
        self._sender(query, Topic.DEPLOY, msg.host_id)
        return self._checked(self._service.deploy(msg.toml, msg.host_id, msg.force), "deploy")

    def _on_command(self, query: zenoh.Query) -> Reply:
        msg = self._decode(query, Command, "command")
        self._sender(query, Topic.COMMAND, msg.host_id)
        return self._checked(self._service.command(msg), "command")

    def _on_host_token(self, sample: zenoh.Sample) -> None:
        """A host session's token came or went; the last of a host gone: ``service.host_gone``.
        On zenoh's thread: takes only this node's own small lock (never one the loop holds)."""
        try:
            host, zid = host_of_token(sample.key_expr, self.device_id)
        except Exception:
            return
        if self._revoked_operator(host):  # a revoked certificate holds no lease
            return
        gone = False
        with self._hosts_lock:
            sessions = self._host_sessions.setdefault(host, set())
            if sample.kind == zenoh.SampleKind.DELETE:
                if zid in sessions:
                    sessions.discard(zid)
                    gone = not sessions
                if not sessions:
                    del self._host_sessions[host]
            else:
                sessions.add(zid)
        if gone:
            self.stats.hosts_gone += 1
        if gone and isinstance(self._service, WatchesHosts):
            try:
                self._service.host_gone(host)
            except Exception:
                _log.exception("host_gone(%r) failed", host)

    def _on_estop(self, query: zenoh.Query) -> Reply:
        """The e-stop's own key: access control may open it to every host (a viewer too), and
        no other command is taken on it. Its own queryable, so its callback thread is never
        behind a slow command."""
        msg = self._decode(query, Command, "estop")
        if msg.kind is not CommandKind.ESTOP:
            raise _BadRequestError(
                f"bad estop request: Command.kind: {msg.kind.value!r}: only estop is taken here"
            )
        return self._checked(self._service.command(self._estop_sender(query, msg)), "command")

    def _estop_sender(self, query: zenoh.Query, msg: Command) -> Command:
        """The e-stop as the key's name sent it: ``.../estop/alice`` is alice's whatever the payload
        says (the service's event reads ``from <host_id>``, so a payload naming someone else is
        said there, in ``host_id``: the e-stop is never refused for it). On the bare key the
        payload's name stands, marked as a claim when names are otherwise certificates'."""
        try:
            name = sender_of(query.key_expr, self.device_id, Topic.ESTOP)
        except Exception:
            name = None
            who = f"{msg.host_id} (a claim: sent on {str(query.key_expr)[:40]!r})"
        else:
            if name is None:
                who = f"{msg.host_id} (a claim: sent on the bare key)" if self.identified else msg.host_id
            elif name != msg.host_id:
                who = f"{name} (its payload says {msg.host_id!r})"
            else:
                who = name
        named = name or msg.host_id
        if self.revoked and (f"operator:{named}" in self.revoked or f"viewer:{named}" in self.revoked):
            who = f"{who} (a revoked certificate: the e-stop still acts)"
        return Command(CommandKind.ESTOP, who[:_HOST_ID_MAX], msg.seq, msg.force)

    @staticmethod
    def _checked(reply: object, what: str) -> Reply:
        if not isinstance(reply, Reply):
            raise TypeError(f"service.{what}() returned {type(reply).__name__}, not Reply")
        return reply

    # --- publisher threads --------------------------------------------------------

    def _telemetry_worker(self) -> None:
        """Drain the telemetry queue in order: encode and put each batch."""
        q, pub = self._tq, self._telemetry_pub
        while True:
            item = q.get()
            if item is _STOP:
                return
            try:
                pub.put(item.encode(), attachment=self._attachment)
                self.stats.telemetry_sent += 1
            except Exception:
                self.stats.publish_errors += 1
                _log.exception("telemetry: cannot publish batch")

    def _status_worker(self) -> None:
        """Publish status every period; publish events as they come, in order."""
        q = self._eq
        next_status = time.monotonic()
        while True:
            timeout = next_status - time.monotonic()
            if timeout <= 0:
                if self._stop.is_set():
                    return
                self._publish_status()
                next_status += self._status_period
                now = time.monotonic()
                if next_status < now:  # fell behind (stall): do not burst
                    next_status = now + self._status_period
                continue
            try:
                item = q.get(timeout=timeout)
            except queue.Empty:
                continue
            if item is _STOP:
                return
            try:
                self._event_pub.put(item.encode(), attachment=self._attachment)
                self.stats.events_sent += 1
            except Exception:
                self.stats.publish_errors += 1
                _log.exception("events: cannot publish event")

    def _publish_status(self) -> None:
        try:
            status = self._service.status()
            self._status_pub.put(status.encode(), attachment=self._attachment)
            self.stats.status_sent += 1
        except Exception:
            self.stats.publish_errors += 1
            _log.exception("status: cannot publish")

    # --- shutdown -------------------------------------------------------------------

    def _undeclare_all(self) -> None:
        token = getattr(self, "_token", None)
        for obj in [token, *reversed(self._declared)]:
            if obj is None:
                continue
            try:
                obj.undeclare()
            except Exception:  # the session may already be closed
                _log.debug("undeclare failed", exc_info=True)
        self._declared.clear()
        self._token = None

    def close(self, timeout: float = JOIN_TIMEOUT) -> None:
        """Withdraw the token, stop the threads (join up to ``timeout`` s each), undeclare all.

        Events and telemetry still queued are published before the threads stop
        (within the timeout). Idempotent.
        """
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        token = self._token
        self._token = None
        if token is not None:
            try:
                token.undeclare()
            except Exception:
                _log.debug("token undeclare failed", exc_info=True)
        self._stop.set()
        self._tq.put(_STOP)
        self._eq.put(_STOP)
        for t in self._threads:
            t.join(timeout)
            if t.is_alive():
                _log.warning("%s did not stop within %.1f s", t.name, timeout)
        self._undeclare_all()
        if self._owns_session:
            try:
                self._session.close()  # type: ignore[no-untyped-call]
            except Exception:
                _log.debug("session close failed", exc_info=True)

    def __enter__(self) -> TargetNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _BadRequestError(Exception):
    """Internal: the request cannot be served; its text goes back in a reply_err."""
