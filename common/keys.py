"""Every Zenoh key expression hapticbox uses, built in one place.

No key string is spelled anywhere else: the target daemon and the host CLI
both build their keys here. The layout, for a device id ``<id>`` (see
:func:`validate_device_id`)::

    hbox/<id>/telemetry   put/subscribe  TelemetryBatch: the 1 kHz samples, in batches
    hbox/<id>/status      put/subscribe  Status, about 10 Hz
    hbox/<id>/events      put/subscribe  Event: deploys, faults, e-stops, start/stop/reset
    hbox/<id>/alive       liveliness token, held by the daemon while it runs
    hbox/<id>/params      queryable      get (no payload) -> ParameterSet, the current set
    hbox/<id>/deploy/<host>   queryable  get with a Deploy sent by <host> -> Reply
    hbox/<id>/command/<host>  queryable  get with a Command sent by <host> -> Reply
    hbox/<id>/estop/<host>    queryable  get with a Command (kind estop) sent by <host> -> Reply
    hbox/<id>/host/<host>/<zid>  liveliness token of a host session <zid> that takes the lease
    hbox/<id>/teleop/state  put/subscribe  teleoperation: this side's state, every tick

The sender's name ``<host>`` (see :func:`validate_host_id`) is part of the key of a
deploy, command or e-stop, so that Zenoh's access control, which sees keys and not
payloads, can let the certificate ``operator:alice`` send only as ``alice``
(:mod:`hapticbox.common.security`). The target declares its queryables on
``hbox/<id>/deploy/**``, ``hbox/<id>/command/**`` and ``hbox/<id>/estop/**``: a request
on the bare ``hbox/<id>/command`` (no name) still reaches it and takes the name from the
payload (schema-2 clients; no TLS profile lets anyone send there). The bare
``hbox/<id>/estop`` stays open to every role (an e-stop is never refused), and its event's
name is then the payload's claim.

For discovery, :data:`ALL_ALIVE` (every device's liveliness token),
:data:`ALL_STATUS`, :data:`ALL_EVENTS` and :data:`ALL_TELEMETRY` match that
key of every device; :func:`pattern` builds the same for any :class:`Topic`.
:func:`parse_key` and :func:`device_id_from_key` take a concrete key (a
``str`` or a ``zenoh.KeyExpr``) back apart, and raise
:class:`~hapticbox.common.errors.KeyExprError` on a key that is not ours.

Use::

    keys = DeviceKeys("box1")
    session.declare_publisher(keys.status)
    session.liveliness().declare_token(keys.alive)
    session.liveliness().declare_subscriber(ALL_ALIVE, history=True)
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass
from typing import Final, NamedTuple

from hapticbox.common.errors import KeyExprError

#: the first chunk of every hapticbox key.
ROOT: Final = "hbox"
#: the longest device id allowed, characters.
DEVICE_ID_MAX_LEN: Final = 64
#: the rule a device id obeys, in words (quoted by every KeyExprError about an id).
DEVICE_ID_RULE: Final = f"1-{DEVICE_ID_MAX_LEN} characters of A-Z a-z 0-9 _ -"

_ID_CHARS = re.compile(r"[A-Za-z0-9_-]+")
_BAD_CHARS = re.compile(r"[^A-Za-z0-9_-]")

#: the longest host id allowed in a key, characters (the wire's Command.host_id bound).
HOST_ID_MAX_LEN: Final = 128
#: the rule a host id in a key obeys, in words.
HOST_ID_RULE: Final = f"1-{HOST_ID_MAX_LEN} characters of A-Z a-z 0-9 _ - . @, not starting with @ or ."
_HOST_CHARS = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.@-]*")
_BAD_HOST_CHARS = re.compile(r"[^A-Za-z0-9_.@-]")


class Topic(enum.StrEnum):
    """The last chunk of each per-device key."""

    TELEMETRY = "telemetry"
    STATUS = "status"
    EVENTS = "events"
    ALIVE = "alive"
    PARAMS = "params"
    DEVICE = "device"
    DEPLOY = "deploy"
    COMMAND = "command"
    ESTOP = "estop"
    HOST = "host"


#: the topics whose key carries the sender's name as one more chunk.
NAMED: Final = frozenset({Topic.DEPLOY, Topic.COMMAND})
#: the topics whose queryable also takes keys naming the sender: the named ones, and the
#: e-stop, whose bare key ``hbox/<id>/estop`` (documented as its key) stays open to every role.
SIGNED: Final = NAMED | {Topic.ESTOP}


def validate_host_id(host_id: object) -> str:
    """Return ``host_id`` if it may be a key chunk naming a host, else raise KeyExprError.

    A host id in a key is 1-128 of ``A-Z a-z 0-9 _ - . @`` and does not start with
    ``@`` (zenoh's verbatim chunks) or ``.``: one chunk, no wildcard. A certificate's
    name (the device-id rule) and ``user@hostname`` both fit.
    """
    if not isinstance(host_id, str):
        raise KeyExprError(
            f"invalid host id {host_id!r}: must be a str ({HOST_ID_RULE}), got {type(host_id).__name__}"
        )
    if not host_id:
        raise KeyExprError(f"invalid host id {host_id!r}: empty ({HOST_ID_RULE})")
    if len(host_id) > HOST_ID_MAX_LEN:
        raise KeyExprError(
            f"invalid host id {host_id[:16]!r}...: {len(host_id)} characters is too long ({HOST_ID_RULE})"
        )
    if _HOST_CHARS.fullmatch(host_id) is None:
        bad = "".join(sorted(set(_BAD_HOST_CHARS.findall(host_id)))) or host_id[0]
        raise KeyExprError(
            f"invalid host id {host_id!r}: character(s) {bad!r} not allowed there ({HOST_ID_RULE})"
        )
    return host_id


def validate_device_id(device_id: object) -> str:
    """Return ``device_id`` if it is a valid device id, else raise KeyExprError.

    A device id is 1-64 ASCII letters, digits, ``_`` or ``-``; so it is a
    single chunk of a key expression with no wildcard (``*``, ``$*``) or
    forbidden character (``/``, ``#``, ``?``) in it.
    """
    if not isinstance(device_id, str):
        raise KeyExprError(
            f"invalid device id {device_id!r}: must be a str ({DEVICE_ID_RULE}), "
            f"got {type(device_id).__name__}"
        )
    if not device_id:
        raise KeyExprError(f"invalid device id {device_id!r}: empty ({DEVICE_ID_RULE})")
    if len(device_id) > DEVICE_ID_MAX_LEN:
        raise KeyExprError(
            f"invalid device id {device_id[:16]!r}...: {len(device_id)} characters is too long "
            f"({DEVICE_ID_RULE})"
        )
    if _ID_CHARS.fullmatch(device_id) is None:
        bad = "".join(sorted(set(_BAD_CHARS.findall(device_id))))
        raise KeyExprError(
            f"invalid device id {device_id!r}: character(s) {bad!r} not allowed ({DEVICE_ID_RULE})"
        )
    return device_id


def pattern(topic: Topic) -> str:
    """The key expression matching ``topic`` of every device: ``hbox/*/<topic>``."""
    return f"{ROOT}/*/{Topic(topic).value}"


#: every device's liveliness token (discovery: ``liveliness().get`` / ``declare_subscriber``).
ALL_ALIVE: Final = pattern(Topic.ALIVE)
#: every device's status.
ALL_STATUS: Final = pattern(Topic.STATUS)
#: every device's events.
ALL_EVENTS: Final = pattern(Topic.EVENTS)
#: every device's telemetry.
ALL_TELEMETRY: Final = pattern(Topic.TELEMETRY)
#: everything hapticbox publishes or serves.
ALL: Final = f"{ROOT}/**"


@dataclass(frozen=True, slots=True)
class DeviceKeys:
    """The keys of one device. Building one validates the id (KeyExprError if bad)."""

    device_id: str

    def __post_init__(self) -> None:
        validate_device_id(self.device_id)

    def key(self, topic: Topic) -> str:
        """``hbox/<id>/<topic>``."""
        return f"{ROOT}/{self.device_id}/{Topic(topic).value}"

    @property
    def prefix(self) -> str:
        """``hbox/<id>``: the chunk every key of this device starts with."""
        return f"{ROOT}/{self.device_id}"

    @property
    def everything(self) -> str:
        """``hbox/<id>/**``: every key of this device."""
        return f"{ROOT}/{self.device_id}/**"

    @property
    def telemetry(self) -> str:
        """Telemetry batches (put/subscribe)."""
        return self.key(Topic.TELEMETRY)

    @property
    def status(self) -> str:
        """Status, about 10 Hz (put/subscribe)."""
        return self.key(Topic.STATUS)

    @property
    def events(self) -> str:
        """Events: deploys, faults, e-stops, start/stop/reset (put/subscribe)."""
        return self.key(Topic.EVENTS)

    @property
    def alive(self) -> str:
        """The liveliness token the daemon holds while it runs."""
        return self.key(Topic.ALIVE)

    @property
    def params(self) -> str:
        """Queryable: the current parameter set."""
        return self.key(Topic.PARAMS)

    @property
    def device(self) -> str:
        """Queryable: what the device said of itself at connect (counts/rev, time base, ...)."""
        return self.key(Topic.DEVICE)

    @property
    def deploy(self) -> str:
        """Queryable: deploy a new parameter set."""
        return self.key(Topic.DEPLOY)

    @property
    def command(self) -> str:
        """Queryable: start, stop, estop, reset, heartbeat, release."""
        return self.key(Topic.COMMAND)

    @property
    def estop(self) -> str:
        """Queryable: e-stop only, open to every host that may read (a viewer too); the bare key,
        whose sender is the payload's claim (see :meth:`estop_as`)."""
        return self.key(Topic.ESTOP)

    def estop_as(self, host_id: str) -> str:
        """``hbox/<id>/estop/<host_id>``: where ``host_id`` sends its e-stops (under TLS the
        access control binds the name to the certificate, so the event names who pressed it)."""
        return f"{self.key(Topic.ESTOP)}/{validate_host_id(host_id)}"

    def command_as(self, host_id: str) -> str:
        """``hbox/<id>/command/<host_id>``: where ``host_id`` sends its commands."""
        return f"{self.key(Topic.COMMAND)}/{validate_host_id(host_id)}"

    def deploy_as(self, host_id: str) -> str:
        """``hbox/<id>/deploy/<host_id>``: where ``host_id`` sends its deploys."""
        return f"{self.key(Topic.DEPLOY)}/{validate_host_id(host_id)}"

    def served(self, topic: Topic) -> str:
        """What the target declares its queryable on: ``hbox/<id>/<topic>/**`` for a named
        topic (deploy, command, estop: every sender's key and the bare one), else the key itself."""
        return f"{self.key(topic)}/**" if Topic(topic) in SIGNED else self.key(topic)

    def host_token(self, host_id: str, zid: str) -> str:
        """``hbox/<id>/host/<host_id>/<zid>``: the liveliness token a host session ``zid``
        holds while it may hold this target's control lease."""
        z = str(zid)
        if _ID_CHARS.fullmatch(z) is None:
            raise KeyExprError(f"invalid session id {z!r}: expected the zenoh id's hex digits")
        return f"{self.key(Topic.HOST)}/{validate_host_id(host_id)}/{z}"

    @property
    def teleop_state(self) -> str:
        """``hbox/<id>/teleop/state``: a teleoperating target's own state, published every tick
        (its peer subscribes; see docs/protocol.md "Teleoperation")."""
        return f"{self.prefix}/teleop/state"

    @property
    def hosts(self) -> str:
        """``hbox/<id>/host/**``: every host session's token for this target (the target watches it)."""
        return f"{self.key(Topic.HOST)}/**"


class ParsedKey(NamedTuple):
    """A concrete hapticbox key taken apart."""

    device_id: str
    topic: Topic


def parse_key(key: object) -> ParsedKey:
    """Take ``hbox/<id>/<topic>`` apart; KeyExprError if it is not exactly that.

    ``key`` is a ``str`` or anything whose ``str()`` is the key (a ``zenoh.KeyExpr``,
    e.g. ``sample.key_expr``). Wildcards are refused: this is for concrete keys.
    """
    text = key if isinstance(key, str) else str(key)
    parts = text.split("/")
    if len(parts) != 3 or parts[0] != ROOT:
        raise KeyExprError(f"not a hapticbox key {text!r}: expected '{ROOT}/<device-id>/<topic>'")
    try:
        device_id = validate_device_id(parts[1])
    except KeyExprError as exc:
        raise KeyExprError(f"not a hapticbox key {text!r}: {exc}") from None
    try:
        topic = Topic(parts[2])
    except ValueError:
        known = ", ".join(t.value for t in Topic)
        raise KeyExprError(
            f"not a hapticbox key {text!r}: unknown topic {parts[2]!r} (one of {known})"
        ) from None
    return ParsedKey(device_id, topic)


def sender_of(key: object, device_id: str, topic: Topic) -> str | None:
    """The host named by a request key: ``alice`` for ``hbox/<device_id>/<topic>/alice``,
    None for the bare ``hbox/<device_id>/<topic>``; KeyExprError for anything else (another
    device or topic, a wildcard, more chunks, a name that is not a host id)."""
    text = key if isinstance(key, str) else str(key)
    base = DeviceKeys(device_id).key(topic)
    if text == base:
        return None
    head, sep, name = text.rpartition("/")
    if head != base or not sep:
        raise KeyExprError(
            f"not a {Topic(topic).value} key of {device_id!r}: {text!r} (expected {base}/<host>)"
        )
    try:
        return validate_host_id(name)
    except KeyExprError as exc:
        raise KeyExprError(f"{text!r}: {exc}") from None


def host_of_token(key: object, device_id: str) -> tuple[str, str]:
    """``(host_id, zid)`` of a token key ``hbox/<device_id>/host/<host_id>/<zid>``; KeyExprError else."""
    text = key if isinstance(key, str) else str(key)
    prefix = DeviceKeys(device_id).key(Topic.HOST) + "/"
    host, sep, zid = text.removeprefix(prefix).partition("/")
    if not text.startswith(prefix) or not sep or _ID_CHARS.fullmatch(zid) is None:
        raise KeyExprError(f"not a host token of {device_id!r}: {text!r} (expected {prefix}<host>/<zid>)")
    try:
        return validate_host_id(host), zid
    except KeyExprError as exc:
        raise KeyExprError(f"{text!r}: {exc}") from None


def device_id_from_key(key: object) -> str:
    """The device id of a concrete hapticbox key (see :func:`parse_key`)."""
    return parse_key(key).device_id
