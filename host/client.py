"""The host's view of the targets on the Zenoh network.

:class:`HostClient` finds targets (their liveliness tokens), queries them
(params, deploy, command), keeps a heartbeat going, and subscribes to their
status, events and telemetry. Every request has a timeout (s); each failure
mode has its own exception (all :class:`~hapticbox.common.errors.HapticBoxError`):

==========================  ================================================================
error                       when
==========================  ================================================================
``NetworkError``            the session cannot be opened (nothing listens on the endpoint)
``TargetNotFoundError``     no target with that id (a get matched no queryable: zenoh
                            returns at once with no reply), or no target at all
``AmbiguousTargetError``    no id given and several targets are on the network
``RequestTimeoutError``     a target matched but did not answer within the timeout
``RequestRejectedError``    the target answered with an error (malformed request, its
                            own internal error)
``DeployRefusedError``      the parameter set is invalid: ``.errors`` lists (field, message)
``CommandRefusedError``     the target refused a command (e.g. start while faulted)
``TargetIdentityError``     two zenoh sessions answer, or publish, for one target id
==========================  ================================================================

Who this host is. Deploys and commands go to ``hbox/<id>/deploy/<host_id>`` and
``hbox/<id>/command/<host_id>``, e-stops to ``hbox/<id>/estop/<host_id>`` (the e-stop's own
queryable): the key names the sender, so under mutual TLS the
target's access control lets the certificate ``operator:alice`` send only as
``alice``. With a TLS config (one naming ``transport/link/tls/connect_certificate``)
the host id is the certificate's name, and another ``host_id`` is refused here at
once. Without TLS the key names whatever the host says (no security claim).

Before its first deploy or command to a target, the client declares the liveliness
token ``hbox/<id>/host/<host_id>/<zid>`` and holds it until :meth:`close`: when its
process dies the target sees the token go and releases the control lease at once.

Impostors. A reply or a publication for a target id from a second zenoh session is
never believed: queries ask every queryable and refuse two answerers; status, events
and telemetry carry the publishing session's zid in their attachment, and a
subscription that sees samples from a source other than the one that answers the
target's queries (or, before any query, the first it saw) stops delivering and keeps a
:class:`TargetIdentityError` (``Subscription.identity_error``). :meth:`record` raises it.
:meth:`suspects` says which listed ids nobody, or more than one session, answers for (``hbox
list`` warns of them: without TLS anyone can declare a target's liveliness token).

Use::

    with HostClient() as client:           # client of tcp/127.0.0.1:7447
        box = client.resolve(None)         # the only target, or an error naming them
        client.deploy(box, Path("set.toml").read_text())
        client.start_heartbeat(box)
        client.subscribe_telemetry(box, on_batch)
        client.command(box, CommandKind.START)
"""

from __future__ import annotations

import getpass
import itertools
import json
import logging
import os
import re
import socket
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Final, TypeVar

import zenoh
from hapticbox.common.errors import (
    AmbiguousTargetError,
    CommandRefusedError,
    DeployRefusedError,
    KeyExprError,
    MessageError,
    NetworkError,
    ParameterError,
    RequestRejectedError,
    RequestTimeoutError,
    TargetIdentityError,
    TargetNotFoundError,
)
from hapticbox.common.keys import (
    ALL_ALIVE,
    HOST_ID_MAX_LEN,
    DeviceKeys,
    device_id_from_key,
    validate_device_id,
    validate_host_id,
)
from hapticbox.common.messages import (
    ENCODING,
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
from hapticbox.common.netconfig import _reason, endpoints_of, host_config
from hapticbox.common.params import ParameterSet

__all__ = ["DEFAULT_TIMEOUT", "DISCOVERY_TIMEOUT", "HostClient", "Subscription"]

_log = logging.getLogger(__name__)

#: default timeout of a request (params, deploy, command), s.
DEFAULT_TIMEOUT: Final = 2.0
#: default time to wait for liveliness tokens when listing targets, s.
DISCOVERY_TIMEOUT: Final = 0.5
#: default heartbeat period, s.
DEFAULT_HEARTBEAT_PERIOD: Final = 0.1
#: how long (s) a request refused because this host's earlier sessions were seen to go is sent
#: again, waiting for the target to see this session's token (declared just before the request)
TOKEN_SEEN_BOUND: Final = 2.0

_M = TypeVar("_M", bound=Message)


def _default_host_id() -> str:
    """``user@hostname``: one identity for all of a user's hbox commands on one machine (so a
    `hbox set` in a second terminal may tune what `hbox start` runs under the same lease)."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):  # no login name (a container's uid without a passwd entry)
        user = f"uid{os.getuid()}"
    # the id is a key chunk (keys.validate_host_id): anything else becomes "_"
    text = re.sub(r"[^A-Za-z0-9_.@-]", "_", f"{user[:40]}@{socket.gethostname()[:80]}")
    return ("_" + text if text[0] in "@." else text)[:HOST_ID_MAX_LEN]


def _certificate_name(config: zenoh.Config) -> str | None:
    """The name in a TLS config's own certificate (``CN=<role>:<name>``), None without one."""
    try:
        path = json.loads(config.get_json("transport/link/tls/connect_certificate"))
    except (zenoh.ZError, ValueError):
        return None
    if not isinstance(path, str) or not path:
        return None
    from hapticbox.common.certs import CertificateError, identity_of

    try:
        return identity_of(path).name
    except (CertificateError, OSError, ValueError):
        return None


class Subscription:
    """A live subscription; :meth:`close` ends it. ``received`` and ``decode_errors`` count samples."""

    def __init__(self, key: str) -> None:
        self.key = key
        self.received = 0
        self.decode_errors = 0
        self.callback_errors = 0
        #: samples not delivered because they came from another source than the target's
        self.refused = 0
        #: set once samples from two sources were seen: from then on nothing is delivered
        self.identity_error: TargetIdentityError | None = None
        self._source: str | None = None
        self._sub: Any = None

    def _admit(self, target_id: str, source: str, known: str | None) -> bool:
        """Whether a sample from ``source`` (its attachment) may be delivered. The source is the
        zid that answered the target's queries (``known``), else the first one seen."""
        if self.identity_error is not None:
            self.refused += 1
            return False
        expected = known or self._source
        if expected is None:
            self._source = source
            return True
        if source == expected:
            return True
        self.refused += 1
        self.identity_error = TargetIdentityError(
            f"two sessions publish for target {target_id!r} on {self.key} "
            f"({expected[:12]} and {(source or '(no source)')[:12]}): refusing to record or show "
            f"them; use mutual TLS with access control (deploy/zenoh/README.md)"
        )
        return False

    def raise_identity_error(self) -> None:
        """Raise :attr:`identity_error` if samples came from two sources (else nothing)."""
        if self.identity_error is not None:
            raise self.identity_error

    def close(self) -> None:
        """Undeclare the subscriber (idempotent)."""
        sub, self._sub = self._sub, None
        if sub is not None:
            try:
                sub.undeclare()
            except Exception:
                _log.debug("undeclare failed", exc_info=True)


class HostClient:
    """The host's connection to the targets.

    Args:
        session: an open ``zenoh.Session`` (left open by :meth:`close`), a
            ``zenoh.Config`` (opened and closed here), or None for
            :func:`~hapticbox.common.netconfig.host_config` defaults (client of
            ``tcp/127.0.0.1:7447``).
        host_id: who this host is in commands and deploys (default: the name in the TLS
            config's certificate, else ``<user>@<hostname>``); a key chunk
            (:func:`~hapticbox.common.keys.validate_host_id`).
        timeout: default request timeout, s.

    Raises:
        NetworkError: the session could not be opened, e.g. nothing listens on
            the endpoint (a client fails at once).
        ParameterError: ``host_id`` is not a valid host id, or it differs from the name in
            the TLS config's certificate (the target's access control would drop every
            request).
    """

    def __init__(
        self,
        session: zenoh.Session | zenoh.Config | None = None,
        *,
        host_id: str | None = None,
        timeout: float = DEFAULT_TIMEOUT,
    ) -> None:
        certified = _certificate_name(session) if isinstance(session, zenoh.Config) else None
        if host_id is not None and certified is not None and host_id != certified:
            raise ParameterError(
                [
                    (
                        "host_id",
                        f"{host_id!r} is not the name in this TLS config's certificate "
                        f"({certified!r}): a host sends only under its certificate's name",
                    )
                ]
            )
        self.host_id = host_id or certified or _default_host_id()
        try:
            validate_host_id(self.host_id)
        except KeyExprError as exc:
            raise ParameterError([("host_id", str(exc))]) from None
        Command(CommandKind.HEARTBEAT, self.host_id, 0)  # validates host_id early
        self.timeout = float(timeout)
        #: the zid that answered each target's queries (alone): its publications' source
        self._sources: dict[str, str] = {}
        self._tokens: dict[str, Any] = {}  # target id -> this session's host token for it
        self._seq = itertools.count(1)
        self._lock = threading.Lock()
        self._subs: list[Subscription] = []
        self._hb_thread: threading.Thread | None = None
        self._hb_stop = threading.Event()
        #: heartbeats sent and heartbeats that failed (no target, timeout, refused).
        self.heartbeats_sent = 0
        self.heartbeat_failures = 0
        self.last_heartbeat_error: BaseException | None = None
        self._encoding = zenoh.Encoding(ENCODING)
        self._closed = False
        if isinstance(session, zenoh.Session):
            self._session = session
            self._owns_session = False
        else:
            config = session if session is not None else host_config()
            _, connect = endpoints_of(config)
            try:
                self._session = zenoh.open(config)
            except zenoh.ZError as exc:
                where = ", ".join(connect) or "no endpoint"
                raise NetworkError(
                    f"cannot open the zenoh session (connect: {where}): {_reason(exc)}. Is a target "
                    f"(or router) running there? See --zenoh / HBOX_ZENOH_CONFIG."
                ) from None
            self._owns_session = True

    # --- discovery ---------------------------------------------------------------

    def list_targets(self, timeout: float = DISCOVERY_TIMEOUT) -> list[str]:
        """The ids of the targets whose liveliness token is visible, sorted.

        ``timeout`` (s) bounds the wait; the answer usually comes in well under 1 ms.
        """
        ids: set[str] = set()
        for reply in self._session.liveliness().get(ALL_ALIVE, timeout=timeout):
            sample = reply.ok
            if sample is None:
                continue
            try:
                ids.add(device_id_from_key(sample.key_expr))
            except KeyExprError:
                _log.debug("ignoring foreign token %s", sample.key_expr)
        return sorted(ids)

    def suspects(self, target_ids: Sequence[str], timeout: float = DISCOVERY_TIMEOUT) -> dict[str, str]:
        """The listed targets that are not what their liveliness token says, with why.

        Without TLS anyone on the network can declare ``hbox/<id>/alive``. A liveliness reply
        carries no session id (and zenoh merges two tokens on one key), so a token cannot be
        traced to the session that declared it; what can be seen is who answers the id's
        ``params`` (every queryable asked, no consolidation): nobody (a token with no target
        behind it: forged, or a target half gone), or more than one session (an impostor beside
        the target). A fake token beside a live real target is not seen. Under mutual TLS with
        access control only the target's certificate may declare its token. ``timeout`` (s)
        bounds each query; a target that answers is not waited for longer.
        """
        out: dict[str, str] = {}
        for target_id in target_ids:
            key = DeviceKeys(target_id).params
            replies = list(
                self._session.get(
                    key,
                    timeout=timeout,
                    target=zenoh.QueryTarget.ALL,
                    consolidation=zenoh.ConsolidationMode.NONE,
                )
            )
            repliers = {
                str(getattr(r.replier_id, "zid", r.replier_id)) for r in replies if r.replier_id is not None
            }
            if not repliers:
                out[target_id] = (
                    f"its liveliness token {DeviceKeys(target_id).alive} is there, but no session "
                    f"answers {key}: a forged token (without TLS anyone on the network can declare "
                    "one) or a target half gone"
                )
            elif len(repliers) > 1:
                out[target_id] = (
                    f"{len(repliers)} zenoh sessions answer {key} "
                    f"({', '.join(sorted(r[:12] for r in repliers))}): at most one of them is the target"
                )
        return out

    def resolve(self, target_id: str | None = None, timeout: float = DISCOVERY_TIMEOUT) -> str:
        """The target to talk to.

        With ``target_id`` given, checks that it is on the network; with None,
        picks the only target there is. Raises TargetNotFoundError (none, or not that
        one: the message lists those present) or AmbiguousTargetError (several, none named).
        """
        if target_id is not None:
            validate_device_id(target_id)
        found = tuple(self.list_targets(timeout))
        if target_id is not None:
            if target_id in found:
                return target_id
            raise TargetNotFoundError(self._not_found_text(target_id, found), target_id, found)
        if len(found) == 1:
            return found[0]
        if not found:
            raise TargetNotFoundError(
                f"no target found on the zenoh network within {timeout:g} s "
                f"(is hbox-target running? check --zenoh / HBOX_ZENOH_CONFIG)",
                None,
                found,
            )
        raise AmbiguousTargetError(
            f"{len(found)} targets on the network, name one: {', '.join(found)}", found
        )

    @staticmethod
    def _not_found_text(target_id: str, found: tuple[str, ...]) -> str:
        others = f"targets on the network: {', '.join(found)}" if found else "no target is on the network"
        return f"no target {target_id!r} ({others})"

    # --- requests ----------------------------------------------------------------

    def _request(
        self,
        target_id: str,
        key: str,
        payload: bytes | None,
        cls: type[_M],
        timeout: float | None,
        *,
        probe: bool = False,
        any_ok: bool = False,
    ) -> _M:
        """One get on ``key``; the first reply decoded as ``cls``. See the module doc for errors.

        ``probe``: first ask the target's read-only ``params`` key, so that a request that
        changes something is not sent at all when several sessions answer for the target.
        ``any_ok`` (an e-stop): several answers are no reason to refuse one that was taken.
        """
        if probe:
            self._request(target_id, DeviceKeys(target_id).params, None, ParamsMessage, timeout)
        t = self.timeout if timeout is None else float(timeout)
        # every queryable that claims the key answers (not just the nearest): an impostor beside
        # the target is seen, never silently preferred
        # (no consolidation: two answers for one key would otherwise be merged into one)
        kwargs: dict[str, Any] = {
            "timeout": t,
            "target": zenoh.QueryTarget.ALL,
            "consolidation": zenoh.ConsolidationMode.NONE,
        }
        if payload is not None:
            kwargs["payload"] = payload
            kwargs["encoding"] = self._encoding
        replies = list(self._session.get(key, **kwargs))
        repliers = {
            str(getattr(r.replier_id, "zid", r.replier_id)) for r in replies if r.replier_id is not None
        }
        if len(repliers) > 1 and not any_ok:  # an impostor's queryable beside the target's
            raise TargetIdentityError(
                f"{len(repliers)} zenoh sessions answer {key} for target {target_id!r} "
                f"({', '.join(sorted(r[:12] for r in repliers))}): at most one of them is the target, "
                f"so none is believed; use mutual TLS with access control (deploy/zenoh/README.md)"
            )
        if len(repliers) == 1:
            self._sources[target_id] = next(iter(repliers))
        if any_ok:  # an e-stop: the first reply that says it was taken
            replies.sort(key=lambda r: r.ok is None)
        if not replies:
            found = tuple(self.list_targets())
            if target_id in found:  # it is there, and nothing answered: access control dropped it
                raise RequestRejectedError(
                    f"target {target_id!r} is on the network but nothing answered {key}: access "
                    f"control refused it (with --tls, this host's role may not do that: a viewer "
                    f"may only read, and an operator sends only under its certificate's name)"
                )
            raise TargetNotFoundError(self._not_found_text(target_id, found), target_id, found)
        errors: list[str] = []
        for reply in replies:
            ok = reply.ok
            if ok is not None:
                try:
                    return cls.decode(ok.payload.to_bytes())
                except MessageError as exc:
                    errors.append(f"undecodable answer: {exc}")
                    continue
            err = reply.err
            data = err.payload.to_bytes() if err is not None else b""
            try:
                message = Reply.decode(data).message
            except MessageError:
                text = data.decode("utf-8", "replace")
                if text == "Timeout":
                    raise RequestTimeoutError(
                        f"target {target_id!r} did not answer {key} within {t:g} s"
                    ) from None
                message = text
            errors.append(message)
        raise RequestRejectedError(f"target {target_id!r} refused {key}: {'; '.join(errors)}")

    def get_params(self, target_id: str, timeout: float | None = None) -> ParamsMessage:
        """The parameter set in force on the target."""
        return self._request(target_id, DeviceKeys(target_id).params, None, ParamsMessage, timeout)

    def get_device(self, target_id: str, timeout: float | None = None) -> DeviceMessage:
        """What the target's device said of itself at connect (counts/rev, time base, ...)."""
        return self._request(target_id, DeviceKeys(target_id).device, None, DeviceMessage, timeout)

    def _until_token_seen(self, send: Callable[[], Reply]) -> Reply:
        """``send()``, sent again while the target refuses this host as gone (a host whose
        earlier session died is refused until the target sees a new session's liveliness
        token; this session's token, just declared, may reach it after the request does), for
        at most :data:`TOKEN_SEEN_BOUND` s. A refused request changed nothing, so it is safe to
        send again."""
        reply = send()
        gone = f"every session of {self.host_id} is gone"
        deadline = time.monotonic() + TOKEN_SEEN_BOUND
        while not reply.ok and gone in reply.message and time.monotonic() < deadline:
            time.sleep(0.05)
            reply = send()
        return reply

    def deploy(
        self, target_id: str, toml_text: str, timeout: float | None = None, *, force: bool = False
    ) -> Reply:
        """Send a parameter set (TOML text); the target validates and applies it.

        The request is a :class:`Deploy` naming this host: it takes the target's control lease,
        or is refused while another host holds it (``force`` takes it over).

        Raises:
            DeployRefusedError: the target refused the set; ``.errors`` holds its
                (field, message) pairs.
        """
        payload = Deploy(toml_text, self.host_id, force).encode()
        keys = DeviceKeys(target_id)
        self._hold_token(keys)
        key = keys.deploy_as(self.host_id)
        reply = self._until_token_seen(
            lambda: self._request(target_id, key, payload, Reply, timeout, probe=True)
        )
        if not reply.ok:
            raise DeployRefusedError(
                reply.message or f"target {target_id!r} refused the parameter set", reply.errors, reply
            )
        return reply

    def set_fields(
        self, target_id: str, updates: Mapping[str, object], *, force: bool = False
    ) -> tuple[ParameterSet, Reply]:
        """Live tuning (``hbox set``, Foxglove's parameters): fetch the active set, replace the
        fields, revalidate the whole set as a file is validated, deploy it (the target validates
        again). Returns the set deployed and the target's reply.

        Raises:
            ParameterError: a field is unknown or its value breaks its rule (``.errors``).
            DeployRefusedError: the target refused the set, or another host holds its lease.
        """
        current = ParameterSet.from_toml(self.get_params(target_id).toml)
        pset = current.with_values(dict(updates))  # same validation as a file
        return pset, self.deploy(target_id, pset.to_toml(), force=force)

    def command(
        self,
        target_id: str,
        kind: CommandKind | str,
        timeout: float | None = None,
        *,
        check: bool = True,
        force: bool = False,
    ) -> Reply:
        """Send a command; the target's Reply. Every kind but estop takes the target's control
        lease or is refused while another host holds it (``force`` takes it over).

        Raises:
            CommandRefusedError: the reply is not ok (unless ``check`` is False).
        """
        cmd = Command(CommandKind(kind), self.host_id, next(self._seq), force)
        keys = DeviceKeys(target_id)
        if cmd.kind is CommandKind.ESTOP:
            # the e-stop's own queryable, on this host's own key (under TLS the event then names the
            # certificate, not a claim); open to every role, it takes no lease
            key = keys.estop_as(self.host_id)
        else:
            key = keys.command_as(self.host_id)  # the key names the sender (TLS binds it)
            self._hold_token(keys)
        # a start, reset or drill is not sent where an impostor answers too (heartbeats are not probed:
        # they follow a start that was); an e-stop or stop always goes, and counts if taken
        probe = cmd.kind in (CommandKind.START, CommandKind.RESET, CommandKind.DRILL)
        safe = cmd.kind in (CommandKind.ESTOP, CommandKind.STOP)
        try:
            reply = self._until_token_seen(
                lambda: self._request(target_id, key, cmd.encode(), Reply, timeout, probe=probe, any_ok=safe)
            )
        except (RequestRejectedError, TargetNotFoundError):
            if cmd.kind is not CommandKind.ESTOP:
                raise
            # nothing answered the named key: a target, or an ACL profile, from before the named
            # e-stop keys. The e-stop must still reach it: the bare key (its event then says the
            # sender is a claim)
            reply = self._request(target_id, keys.estop, cmd.encode(), Reply, timeout, any_ok=True)
        if check and not reply.ok:
            raise CommandRefusedError(
                f"target {target_id!r} refused {cmd.kind.value}: {reply.message or 'no reason given'}", reply
            )
        return reply

    def _hold_token(self, keys: DeviceKeys) -> None:
        """Declare this session's host token for the target (once): while it lives the target
        knows this host's process is there; when it goes (exit, kill) the lease is released."""
        with self._lock:
            if keys.device_id in self._tokens or self._closed:
                return
            key = keys.host_token(self.host_id, str(self._session.zid()))
            try:
                self._tokens[keys.device_id] = self._session.liveliness().declare_token(key)
            except zenoh.ZError as exc:  # the request still goes: the lease then lapses by silence
                _log.warning("cannot declare the host token %s: %s", key, exc)
                self._tokens[keys.device_id] = None

    # --- heartbeat -----------------------------------------------------------------

    def start_heartbeat(self, target_id: str, period: float = DEFAULT_HEARTBEAT_PERIOD) -> None:
        """Send CommandKind.HEARTBEAT to ``target_id`` every ``period`` s from a background thread.

        Failures are counted (:attr:`heartbeat_failures`, :attr:`last_heartbeat_error`),
        never raised. Replaces a heartbeat already running.
        """
        if period <= 0:
            raise ParameterError([("heartbeat period", f"{period!r} s: must be > 0")])
        DeviceKeys(target_id)
        self.stop_heartbeat()
        self._hb_stop = stop = threading.Event()
        timeout = max(min(self.timeout, 5 * period), period)

        def beat() -> None:
            next_t = time.monotonic()
            while not stop.is_set():
                try:
                    self.command(target_id, CommandKind.HEARTBEAT, timeout=timeout)
                    self.heartbeats_sent += 1
                except Exception as exc:
                    self.heartbeat_failures += 1
                    self.last_heartbeat_error = exc
                next_t += period
                delay = next_t - time.monotonic()
                if delay < 0:
                    next_t = time.monotonic()
                    delay = 0.0
                stop.wait(delay)

        self._hb_thread = threading.Thread(target=beat, name=f"hbox-heartbeat-{target_id}", daemon=True)
        self._hb_thread.start()

    def stop_heartbeat(self, timeout: float = DEFAULT_TIMEOUT) -> None:
        """Stop the heartbeat thread (join up to ``timeout`` s). No-op if none runs."""
        self._hb_stop.set()
        thread, self._hb_thread = self._hb_thread, None
        if thread is not None:
            thread.join(timeout)

    # --- subscriptions -----------------------------------------------------------------

    def _subscribe(
        self, key: str, cls: type[_M], callback: Callable[[_M], object], target_id: str | None = None
    ) -> Subscription:
        sub = Subscription(key)

        def on_sample(sample: zenoh.Sample) -> None:
            if target_id is not None:
                att = sample.attachment
                source = att.to_bytes().decode("utf-8", "replace") if att is not None else ""
                if not sub._admit(target_id, source, self._sources.get(target_id)):
                    return
            try:
                msg = cls.decode(sample.payload.to_bytes())
            except MessageError:
                sub.decode_errors += 1
                return
            except Exception:
                sub.decode_errors += 1
                return
            sub.received += 1
            try:
                callback(msg)
            except Exception:
                sub.callback_errors += 1
                _log.exception("%s: callback failed", key)

        sub._sub = self._session.declare_subscriber(key, on_sample)
        with self._lock:
            self._subs.append(sub)
        return sub

    def subscribe_status(self, target_id: str, callback: Callable[[Status], object]) -> Subscription:
        """Call ``callback(Status)`` for each status of the target (about 10 Hz), on a zenoh thread."""
        return self._subscribe(DeviceKeys(target_id).status, Status, callback, target_id)

    def subscribe_events(self, target_id: str, callback: Callable[[Event], object]) -> Subscription:
        """Call ``callback(Event)`` for each event of the target, in order, on a zenoh thread."""
        return self._subscribe(DeviceKeys(target_id).events, Event, callback, target_id)

    def subscribe_telemetry(
        self, target_id: str, callback: Callable[[TelemetryBatch], object]
    ) -> Subscription:
        """Call ``callback(TelemetryBatch)`` for each batch, in order, on a zenoh thread.

        The callback should be quick (copy and hand off): it delays later batches.
        """
        return self._subscribe(DeviceKeys(target_id).telemetry, TelemetryBatch, callback, target_id)

    def record(self, target_id: str, seconds: float, on_batch: Callable[[TelemetryBatch], object]) -> int:
        """Deliver ``seconds`` of the target's telemetry to ``on_batch``; the batches delivered.

        The target's source is learned first (a params query: two answerers raise), and a
        batch from any other session is never delivered.

        Raises:
            TargetIdentityError: two sessions publish telemetry for ``target_id`` (checked at
                the end, and as soon as it is seen).
        """
        if not (isinstance(seconds, int | float) and not isinstance(seconds, bool) and seconds > 0):
            raise ParameterError([("seconds", f"{seconds!r}: must be a number of s > 0")])
        self.get_params(target_id)  # who the target is: its zid answers alone, or this raises
        done = threading.Event()
        count = [0]

        def deliver(batch: TelemetryBatch) -> None:
            count[0] += 1
            on_batch(batch)

        sub = self.subscribe_telemetry(target_id, deliver)
        try:
            deadline = time.monotonic() + float(seconds)
            while (left := deadline - time.monotonic()) > 0 and sub.identity_error is None:
                done.wait(min(left, 0.05))
        finally:
            sub.close()
        sub.raise_identity_error()
        return count[0]

    def watch_liveliness(self, target_id: str, on_gone: Callable[[str], object]) -> Subscription:
        """Call ``on_gone(target_id)`` when the target's liveliness token goes away.

        That is at once when the target closes or is killed, and after the
        target's lease (about 2 s with the hapticbox configs) when it hangs.
        Called once per disappearance, on a zenoh thread.
        """
        key = DeviceKeys(target_id).alive
        sub = Subscription(key)

        def on_sample(sample: zenoh.Sample) -> None:
            sub.received += 1
            if sample.kind == zenoh.SampleKind.DELETE:
                try:
                    on_gone(target_id)
                except Exception:
                    sub.callback_errors += 1
                    _log.exception("%s: on_gone failed", key)

        sub._sub = self._session.liveliness().declare_subscriber(key, on_sample, history=True)
        with self._lock:
            self._subs.append(sub)
        return sub

    # --- shutdown ----------------------------------------------------------------------

    def close(self) -> None:
        """Stop the heartbeat, end every subscription, close the session if it is ours. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self.stop_heartbeat()
        with self._lock:
            subs, self._subs = self._subs, []
            tokens, self._tokens = self._tokens, {}
        for sub in subs:
            sub.close()
        for token in tokens.values():
            if token is not None:
                try:
                    token.undeclare()
                except Exception:
                    _log.debug("token undeclare failed", exc_info=True)
        if self._owns_session:
            try:
                self._session.close()  # type: ignore[no-untyped-call]
            except Exception:
                _log.debug("session close failed", exc_info=True)

    def __enter__(self) -> HostClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
