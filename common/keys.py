"""Every Zenoh key expression hapticbox uses, built in one place.

No key string is spelled anywhere else: the target daemon and the host CLI
both build their keys here. The layout, for a device id ``<id>`` (see
:func:`validate_device_id`)::

    hbox/<id>/telemetry   put/subscribe  TelemetryBatch: the 1 kHz samples, in batches
    hbox/<id>/status      put/subscribe  Status, about 10 Hz
    hbox/<id>/events      put/subscribe  Event: deploys, faults, e-stops, start/stop/reset
    hbox/<id>/alive       liveliness token, held by the daemon while it runs
    hbox/<id>/params      queryable      get (no payload) -> ParameterSet, the current set
    hbox/<id>/deploy      queryable      get with a ParameterSet -> Reply
    hbox/<id>/command     queryable      get with a Command -> Reply
    hbox/<id>/estop       queryable      get with a Command (kind estop) -> Reply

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


class Topic(enum.StrEnum):
    """The last chunk of each per-device key."""

    TELEMETRY = "telemetry"
    STATUS = "status"
    EVENTS = "events"
    ALIVE = "alive"
    PARAMS = "params"
    DEPLOY = "deploy"
    COMMAND = "command"
    ESTOP = "estop"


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
    def deploy(self) -> str:
        """Queryable: deploy a new parameter set."""
        return self.key(Topic.DEPLOY)

    @property
    def command(self) -> str:
        """Queryable: start, stop, estop, reset, heartbeat, release."""
        return self.key(Topic.COMMAND)

    @property
    def estop(self) -> str:
        """Queryable: e-stop only, open to every host that may read (a viewer too)."""
        return self.key(Topic.ESTOP)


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


def device_id_from_key(key: object) -> str:
    """The device id of a concrete hapticbox key (see :func:`parse_key`)."""
    return parse_key(key).device_id
