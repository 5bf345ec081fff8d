"""Typed, versioned msgpack messages: everything the target and the host say to each other.

Each message is a frozen dataclass with ``encode() -> bytes`` and
``decode(data) -> Self``; :func:`decode_any` decodes whichever message a
payload holds. On the wire a message is one msgpack map::

    {"v": SCHEMA_VERSION, "type": <tag>, <field>: <value>, ...}

with exactly the fields of its class, in declaration order. Tags:

=============  ================  =============================================
tag            class             carried on (see :mod:`hapticbox.common.keys`)
=============  ================  =============================================
``sample``     DeviceSample      one device read (tests, tools, slow links)
``telemetry``  TelemetryBatch    ``hbox/<id>/telemetry``
``status``     Status            ``hbox/<id>/status``
``command``    Command           query payload on ``hbox/<id>/command``
``params``     ParamsMessage      ``hbox/<id>/params`` reply, ``hbox/<id>/deploy`` query
``reply``      Reply             reply to deploy and command queries
``event``      Event             ``hbox/<id>/events``
=============  ================  =============================================

Zenoh has no msgpack encoding constant: pass ``zenoh.Encoding(ENCODING)``.

Validation is the same at both ends: a constructor refuses what ``decode``
refuses, so a message that cannot be valid cannot be built. Every refusal is a
:class:`~hapticbox.common.errors.MessageError` whose text names the message
type, the field and the reason, e.g. ``Command.seq: bool True is not a number:
must be an integer >= 0 and <= 18446744073709551615`` (scalars are checked by
:class:`hapticbox.common.settings.Rule`, the checker and wording parameter sets
and settings use). ``decode`` never raises anything else, whatever the bytes. A type's
``decode`` refuses payloads above :data:`MAX_MESSAGE_BYTES` (1 MiB) before
unpacking; telemetry batches have their own cap, :data:`MAX_TELEMETRY_BYTES`
(16 MiB); ``decode_any`` reads up to that cap, then applies the type's.

Each field's rules live in its annotation, ``Annotated[<type>, <spec>]``; one
generic codec (:class:`_Struct`) reads them, so no class has its own decoder.
"""

from __future__ import annotations

import dataclasses
import enum
import re
import reprlib
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Annotated, Any, ClassVar, Final, Protocol, Self, TypeVar

import msgpack
import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import FieldError, KeyExprError, MessageError
from hapticbox.common.keys import validate_device_id
from hapticbox.common.settings import Rule, SettingValue

__all__ = [
    "ENCODING",
    "MAX_MESSAGE_BYTES",
    "MAX_TELEMETRY_BYTES",
    "SCHEMA_VERSION",
    "Command",
    "CommandKind",
    "Deploy",
    "DeviceMessage",
    "DeviceSample",
    "Event",
    "EventKind",
    "LoopStats",
    "Message",
    "ParamsMessage",
    "Reply",
    "Status",
    "TelemetryBatch",
    "decode_any",
]

#: the wire schema version, the ``"v"`` of every message. 2: the control lease (Command.force,
#: Status.owner, the Deploy request naming its host).
SCHEMA_VERSION: Final = 2
#: the encoding string to give Zenoh: ``zenoh.Encoding(ENCODING)``.
ENCODING: Final = "application/msgpack"
#: the largest payload any message but a telemetry batch may have, bytes.
MAX_MESSAGE_BYTES: Final = 1 << 20
#: the largest telemetry batch payload, bytes.
MAX_TELEMETRY_BYTES: Final = 16 << 20
#: the most channels a telemetry batch may carry.
MAX_CHANNELS: Final = 256
#: the most samples a telemetry batch may carry (one channel filling the cap).
MAX_BATCH_SAMPLES: Final = MAX_TELEMETRY_BYTES // 8

INT64_MIN: Final = -(1 << 63)
INT64_MAX: Final = (1 << 63) - 1
UINT64_MAX: Final = (1 << 64) - 1

_HEADER: Final = frozenset({"v", "type"})
_MAX_ARRAY_LEN: Final = 4096
_MAX_MAP_LEN: Final = 1024

FloatArray = npt.NDArray[np.float64]

_repr = reprlib.Repr()
_repr.maxstring = 40
_repr.maxother = 40
_repr.maxlevel = 2


def _describe(value: object) -> str:
    """``<type> <short repr>``, for error messages; safe on any value."""
    return f"{type(value).__name__} {_repr.repr(value)}"


# --- the field-spec mechanism ------------------------------------------------


class _RuleError(Exception):
    """Internal: a value broke a rule. Carries the reason and the path to the field.

    Never escapes this module: constructors and decoders turn it into a
    MessageError named after the message type.
    """

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason
        self.path: list[str] = []

    def under(self, segment: str) -> _RuleError:
        """Prefix the path with ``segment`` (a field name, or ``[i]``); returns self."""
        self.path.insert(0, segment)
        return self

    def render(self, owner: str) -> str:
        where = owner + "".join(s if s.startswith("[") else "." + s for s in self.path)
        return f"{where}: {self.reason}"


def _at(segment: str, fn: Callable[[Any], Any], value: object) -> Any:
    """``fn(value)``, with any _RuleError it raises located under ``segment``."""
    try:
        return fn(value)
    except _RuleError as exc:
        raise exc.under(segment) from None


class _Spec:
    """The rules of one field.

    ``check`` takes a Python value, returns it normalized (e.g. a list to a
    tuple, a numpy int to an int) or raises _RuleError; constructors and
    decoders both run it. ``from_wire`` turns what msgpack gave into what
    ``check`` accepts (most specs: unchanged); ``to_wire`` is its inverse.
    """

    __slots__ = ()

    def check(self, value: object) -> Any:
        raise NotImplementedError

    def from_wire(self, value: object) -> object:
        return value

    def to_wire(self, value: Any) -> object:
        return value

    def decode(self, value: object) -> Any:
        return self.check(self.from_wire(value))


def _scalar(rule: Rule, value: object) -> SettingValue:
    """``value`` checked with the one scalar-rule checker (:class:`~hapticbox.common.settings.Rule`,
    as parameter sets and settings are), a numpy scalar taken as its Python value; the error in
    the one wording, the value shown with its type (``bool True is not a number: ...``)."""
    plain = value.item() if isinstance(value, np.generic) else value
    what, checked = rule.problem(plain)
    if what:
        raise _RuleError(rule.message(value, what, shown=_describe(value)))
    return checked


class _Bool(_Spec):
    __slots__ = ()
    RULE: Final = Rule("bool")

    def check(self, value: object) -> bool:
        return bool(_scalar(self.RULE, value))


class _Int(_Spec):
    """An int in [lo, hi]; bool (and 1.0) is refused."""

    __slots__ = ("hi", "lo", "rule")

    def __init__(self, lo: int, hi: int) -> None:
        self.lo = lo
        self.hi = hi
        self.rule = Rule("int", lo, hi, strict=True)

    def check(self, value: object) -> int:
        return int(_scalar(self.rule, value))


class _Float(_Spec):
    """A finite float (an int is accepted and converted; bool is refused), optionally >= minimum."""

    __slots__ = ("minimum", "rule")

    def __init__(self, minimum: float | None = None) -> None:
        self.minimum = minimum
        self.rule = Rule("float", minimum)

    def check(self, value: object) -> float:
        return float(_scalar(self.rule, value))


class _Str(_Spec):
    """A str of min_len..max_len characters, optionally matching a pattern."""

    __slots__ = ("max_len", "min_len", "pattern", "rule")

    def __init__(
        self, min_len: int = 0, max_len: int = MAX_MESSAGE_BYTES, pattern: str = "", rule: str = ""
    ) -> None:
        self.min_len = min_len
        self.max_len = max_len
        self.pattern = re.compile(pattern) if pattern else None
        self.rule = rule

    def check(self, value: object) -> str:
        if not isinstance(value, str):
            raise _RuleError(f"expected a str, got {_describe(value)}")
        n = len(value)
        if n < self.min_len:
            raise _RuleError(
                "must not be empty" if n == 0 else f"must have at least {self.min_len} characters"
            )
        if n > self.max_len:
            raise _RuleError(f"{n} characters is more than {self.max_len}")
        if self.pattern is not None and self.pattern.fullmatch(value) is None:
            raise _RuleError(f"{_repr.repr(value)} is not {self.rule}")
        return str.__str__(value)  # a plain str, even from a StrEnum member


class _DeviceId(_Spec):
    """A device id, by the rule of :func:`hapticbox.common.keys.validate_device_id`."""

    __slots__ = ()

    def check(self, value: object) -> str:
        try:
            return str.__str__(validate_device_id(value))
        except KeyExprError as exc:
            raise _RuleError(str(exc)) from None


_E = TypeVar("_E", bound=enum.Enum)


class _Enum(_Spec, typing.Generic[_E]):
    """A member of an enum whose values are str; on the wire, the value."""

    __slots__ = ("enum",)

    def __init__(self, enum_cls: type[_E]) -> None:
        self.enum = enum_cls

    def check(self, value: object) -> _E:
        if isinstance(value, self.enum):
            return value
        if isinstance(value, str):
            try:
                return self.enum(value)
            except ValueError:
                pass
            known = ", ".join(repr(m.value) for m in self.enum)
            raise _RuleError(f"unknown {self.enum.__name__} {_repr.repr(value)} (one of {known})")
        raise _RuleError(f"expected a str, got {_describe(value)}")

    def to_wire(self, value: Any) -> object:
        return value.value


class _Optional(_Spec):
    """None, or what ``inner`` accepts."""

    __slots__ = ("inner",)

    def __init__(self, inner: _Spec) -> None:
        self.inner = inner

    def check(self, value: object) -> Any:
        return None if value is None else self.inner.check(value)

    def from_wire(self, value: object) -> object:
        return None if value is None else self.inner.from_wire(value)

    def to_wire(self, value: Any) -> object:
        return None if value is None else self.inner.to_wire(value)


class _Tuple(_Spec):
    """A tuple of up to ``max_items`` items (a list is accepted); on the wire, an array."""

    __slots__ = ("inner", "max_items")

    def __init__(self, inner: _Spec, max_items: int) -> None:
        self.inner = inner
        self.max_items = max_items

    def check(self, value: object) -> tuple[Any, ...]:
        if not isinstance(value, list | tuple):
            raise _RuleError(f"expected a list, got {_describe(value)}")
        if len(value) > self.max_items:
            raise _RuleError(f"{len(value)} items is more than {self.max_items}")
        return tuple(_at(f"[{i}]", self.inner.check, item) for i, item in enumerate(value))

    def from_wire(self, value: object) -> object:
        if isinstance(value, list) and len(value) <= self.max_items:
            return [_at(f"[{i}]", self.inner.from_wire, item) for i, item in enumerate(value)]
        return value

    def to_wire(self, value: Any) -> object:
        return [self.inner.to_wire(item) for item in value]


class _Record(_Spec):
    """A fixed-length tuple, one spec per position; on the wire, an array."""

    __slots__ = ("items",)

    def __init__(self, *items: _Spec) -> None:
        self.items = items

    def check(self, value: object) -> tuple[Any, ...]:
        if not isinstance(value, list | tuple) or len(value) != len(self.items):
            raise _RuleError(f"expected a list of {len(self.items)} items, got {_describe(value)}")
        return tuple(
            _at(f"[{i}]", s.check, v) for i, (s, v) in enumerate(zip(self.items, value, strict=True))
        )

    def to_wire(self, value: Any) -> object:
        return [s.to_wire(v) for s, v in zip(self.items, value, strict=True)]


class _Nested(_Spec):
    """A :class:`_Struct`; on the wire, a map of its fields (no header)."""

    __slots__ = ("struct",)

    def __init__(self, struct: type[_Struct]) -> None:
        self.struct = struct

    def check(self, value: object) -> Any:
        if not isinstance(value, self.struct):
            raise _RuleError(f"expected a {self.struct.__name__}, got {_describe(value)}")
        return value

    def from_wire(self, value: object) -> object:
        if not isinstance(value, dict):
            raise _RuleError(f"expected a map, got {_describe(value)}")
        return self.struct._from_wire_map(value)

    def to_wire(self, value: Any) -> object:
        return value._to_wire_map()


class _Channels(_Spec):
    """Named float64 columns: a mapping name -> 1-D float64 array.

    Arrays are kept read-only (a writeable input is copied, so later writes
    to the caller's buffer don't change the message). On the wire, a map
    name -> raw little-endian float64 bytes. NaN and inf are allowed.
    """

    __slots__ = ()
    NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_.]{0,63}")
    NAME_RULE = "1-64 characters of A-Z a-z 0-9 _ . (not starting with a digit or '.')"

    def _array(self, value: object) -> FloatArray:
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError, OverflowError) as exc:
            raise _RuleError(f"not an array of numbers ({exc})") from None
        if arr.dtype.kind not in "fiu":
            raise _RuleError(f"expected real numbers, got dtype {arr.dtype}")
        if arr.ndim != 1:
            raise _RuleError(f"expected a 1-D array, got shape {arr.shape}")
        if arr.dtype != np.float64 or arr.flags.writeable or not arr.flags.c_contiguous:
            arr = np.array(arr, dtype=np.float64, copy=True)
            arr.flags.writeable = False
        return arr

    def check(self, value: object) -> Mapping[str, FloatArray]:
        if not isinstance(value, Mapping):
            raise _RuleError(f"expected a mapping of name to array, got {_describe(value)}")
        if len(value) > MAX_CHANNELS:
            raise _RuleError(f"{len(value)} channels is more than {MAX_CHANNELS}")
        out: dict[str, FloatArray] = {}
        for name, column in value.items():
            if not isinstance(name, str) or self.NAME.fullmatch(name) is None:
                raise _RuleError(f"channel name {_describe(name)} is not {self.NAME_RULE}")
            out[name] = _at(f"[{name!r}]", self._array, column)
        return MappingProxyType(out)

    def from_wire(self, value: object) -> object:
        if not isinstance(value, dict):
            raise _RuleError(f"expected a map of name to bytes, got {_describe(value)}")
        out: dict[object, object] = {}
        for name, raw in value.items():
            if not isinstance(raw, bytes):
                raise _RuleError(f"expected bytes, got {_describe(raw)}").under(f"[{name!r}]")
            if len(raw) % 8:
                raise _RuleError(f"{len(raw)} bytes is not a whole number of float64").under(f"[{name!r}]")
            out[name] = np.frombuffer(raw, dtype="<f8").astype(np.float64, copy=False)
        return out

    def to_wire(self, value: Any) -> object:
        return {name: np.ascontiguousarray(arr, dtype="<f8").tobytes() for name, arr in value.items()}


# the specs fields share
_BOOL: Final = _Bool()
_INT64: Final = _Int(INT64_MIN, INT64_MAX)
_UINT64: Final = _Int(0, UINT64_MAX)
_COUNT: Final = _Int(0, INT64_MAX)
_REVISION: Final = _Int(0, INT64_MAX)
_FINITE: Final = _Float()
_NONNEG: Final = _Float(minimum=0.0)
_DEVICE_ID: Final = _DeviceId()
_TEXT: Final = _Str()
_NAME: Final = _Str(1, 64)
_HEX_RULE: Final = "lowercase hex digits (at most 128)"
_HASH: Final = _Str(1, 128, "[0-9a-f]+", _HEX_RULE)
_HASH_OR_EMPTY: Final = _Str(0, 128, "[0-9a-f]*", _HEX_RULE)
_CHANNELS: Final = _Channels()


class _Struct:
    """The generic codec: fields, their specs (from the annotations), checks, wire maps.

    A subclass is a frozen, slotted dataclass whose every field is annotated
    ``Annotated[<type>, <_Spec>]``, registered with :func:`_struct` or
    :func:`_message`. It may override :meth:`_check` for rules that span
    fields.
    """

    __slots__ = ()
    _SPECS: ClassVar[tuple[tuple[str, _Spec], ...]] = ()
    _NAMES: ClassVar[frozenset[str]] = frozenset()

    def __post_init__(self) -> None:
        try:
            for name, spec in self._SPECS:
                value = getattr(self, name)
                normalized = _at(name, spec.check, value)
                if normalized is not value:
                    object.__setattr__(self, name, normalized)
            self._check()
        except _RuleError as exc:
            raise MessageError(exc.render(type(self).__name__)) from None

    def _check(self) -> None:
        """Rules that span fields (fields are checked and normalized already); raise _RuleError."""

    def _to_wire_map(self) -> dict[str, object]:
        return {name: spec.to_wire(getattr(self, name)) for name, spec in self._SPECS}

    @classmethod
    def _from_wire_map(cls, body: dict[Any, Any], header: frozenset[str] = frozenset()) -> Self:
        missing = [name for name, _ in cls._SPECS if name not in body]
        if missing:
            raise _RuleError("missing field(s) " + ", ".join(map(repr, missing)))
        extra = [key for key in body if key not in cls._NAMES and key not in header]
        if extra:
            raise _RuleError("unknown field(s) " + ", ".join(_repr.repr(k) for k in extra))
        obj = object.__new__(cls)  # every field is set below and checked once
        for name, spec in cls._SPECS:
            object.__setattr__(obj, name, _at(name, spec.decode, body[name]))
        obj._check()
        return obj


_S = TypeVar("_S", bound=_Struct)


def _collect_specs(cls: type[_Struct]) -> None:
    hints = typing.get_type_hints(cls, include_extras=True)
    specs: list[tuple[str, _Spec]] = []
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        hint = hints[f.name]
        found = [a for a in typing.get_args(hint)[1:] if isinstance(a, _Spec)]
        if typing.get_origin(hint) is not Annotated or len(found) != 1:
            raise TypeError(f"{cls.__name__}.{f.name}: annotate as Annotated[<type>, <one _Spec>]")
        if f.name in _HEADER:
            raise TypeError(f"{cls.__name__}.{f.name}: the name is reserved for the header")
        specs.append((f.name, found[0]))
    cls._SPECS = tuple(specs)
    cls._NAMES = frozenset(name for name, _ in specs)


def _struct(cls: type[_S]) -> type[_S]:
    """Register a nested struct (a :class:`_Struct` that is not a message)."""
    _collect_specs(cls)
    return cls


# --- messages ----------------------------------------------------------------

_DECODE_ERRORS: Final = (
    _RuleError,
    msgpack.UnpackException,
    ValueError,  # MessageError, UnicodeDecodeError, msgpack's ExtraData/FormatError/StackError
    TypeError,
    OverflowError,
    RecursionError,
    LookupError,
    AttributeError,
)


def _exc_text(exc: BaseException) -> str:
    """``Name: text`` of an exception, shortened; just ``Name`` when it has no text."""
    text = str(exc)
    if len(text) > 80:
        text = text[:77] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _as_message_error(owner: str, exc: BaseException) -> MessageError:
    if isinstance(exc, MessageError):
        return exc
    if isinstance(exc, _RuleError):
        return MessageError(exc.render(owner))
    return MessageError(f"{owner}: undecodable payload ({_exc_text(exc)})")


def _unpack(data: object, cap: int) -> tuple[dict[Any, Any], int]:
    """The payload's top-level map and its size in bytes; _RuleError if it is not one."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise _RuleError(f"expected bytes, got {type(data).__name__}")
    size = memoryview(data).nbytes
    if size > cap:
        raise _RuleError(f"payload of {size} bytes exceeds the {cap}-byte limit")
    if size == 0:
        raise _RuleError("empty payload")
    try:
        body = msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_str_len=cap,
            max_bin_len=cap,
            max_array_len=_MAX_ARRAY_LEN,
            max_map_len=_MAX_MAP_LEN,
            max_ext_len=0,
        )
    except (msgpack.UnpackException, ValueError, TypeError, OverflowError, RecursionError) as exc:
        raise _RuleError(f"not a valid msgpack payload ({_exc_text(exc)})") from None
    if not isinstance(body, dict):
        raise _RuleError(f"expected a msgpack map, got {_describe(body)}")
    return body, size


def _header(body: dict[Any, Any]) -> str:
    """Check the schema version and return the type tag."""
    if "v" not in body:
        raise _RuleError("missing field 'v' (schema version)")
    v = _at("v", _Int(INT64_MIN, INT64_MAX).check, body["v"])
    if v != SCHEMA_VERSION:
        raise _RuleError(f"unsupported schema version {v} (expected {SCHEMA_VERSION})").under("v")
    if "type" not in body:
        raise _RuleError("missing field 'type' (message type tag)")
    tag = body["type"]
    if not isinstance(tag, str):
        raise _RuleError(f"expected a str, got {_describe(tag)}").under("type")
    return tag


class Message(_Struct):
    """Base of every message: ``encode``, ``decode``, a type tag and a size cap."""

    __slots__ = ()
    #: the wire type tag.
    TYPE: ClassVar[str] = ""
    #: the largest payload this message may have, bytes.
    MAX_BYTES: ClassVar[int] = MAX_MESSAGE_BYTES

    def encode(self) -> bytes:
        """The msgpack payload. MessageError if it would exceed :attr:`MAX_BYTES`."""
        body: dict[str, object] = {"v": SCHEMA_VERSION, "type": self.TYPE}
        body.update(self._to_wire_map())
        owner = type(self).__name__
        try:
            data: bytes = msgpack.packb(body, use_bin_type=True)
        except (TypeError, ValueError, OverflowError) as exc:  # only if a field was forced past its check
            raise MessageError(f"{owner}: cannot encode ({exc})") from None
        if len(data) > self.MAX_BYTES:
            raise MessageError(
                f"{owner}: encoded size {len(data)} bytes exceeds the {self.MAX_BYTES}-byte limit"
            )
        return data

    @classmethod
    def decode(cls, data: bytes) -> Self:
        """Decode a payload of this type; MessageError on anything else, never another exception."""
        try:
            body, _ = _unpack(data, cls.MAX_BYTES)
            tag = _header(body)
            if tag != cls.TYPE:
                raise _RuleError(f"wrong message type {_repr.repr(tag)} (expected {cls.TYPE!r})").under(
                    "type"
                )
            return cls._from_wire_map(body, _HEADER)
        except _DECODE_ERRORS as exc:
            raise _as_message_error(cls.__name__, exc) from None


_REGISTRY: dict[str, type[Message]] = {}
_M = TypeVar("_M", bound=Message)


def _message(tag: str, max_bytes: int = MAX_MESSAGE_BYTES) -> Callable[[type[_M]], type[_M]]:
    """Register a message class under its wire type tag."""

    def register(cls: type[_M]) -> type[_M]:
        if tag in _REGISTRY:
            raise TypeError(f"message type tag {tag!r} is already taken by {_REGISTRY[tag].__name__}")
        _collect_specs(cls)
        cls.TYPE = tag
        cls.MAX_BYTES = max_bytes
        _REGISTRY[tag] = cls
        return cls

    return register


def decode_any(data: bytes) -> Message:
    """Decode a payload of any message type, dispatching on its ``"type"`` tag.

    MessageError on anything that is not a valid message, never another exception.
    """
    owner = "Message"
    try:
        body, size = _unpack(data, max(MAX_MESSAGE_BYTES, MAX_TELEMETRY_BYTES))
        tag = _header(body)
        cls = _REGISTRY.get(tag)
        if cls is None:
            known = ", ".join(map(repr, sorted(_REGISTRY)))
            raise _RuleError(f"unknown message type {_repr.repr(tag)} (one of {known})").under("type")
        owner = cls.__name__
        if size > cls.MAX_BYTES:
            raise _RuleError(f"payload of {size} bytes exceeds the {cls.MAX_BYTES}-byte limit")
        return cls._from_wire_map(body, _HEADER)
    except _DECODE_ERRORS as exc:
        raise _as_message_error(owner, exc) from None


class _ReadingLike(Protocol):
    """What :meth:`DeviceSample.from_reading` reads (a ``DeviceReading``)."""

    @property
    def t(self) -> float: ...
    @property
    def count(self) -> int: ...
    @property
    def edge_ticks(self) -> int: ...
    @property
    def edge_count(self) -> int: ...
    @property
    def transducer_v(self) -> float: ...
    @property
    def amp_fault(self) -> bool: ...
    @property
    def estop(self) -> bool: ...


@_message("sample")
@dataclass(frozen=True, slots=True)
class DeviceSample(Message):
    """One read of the device (as :class:`hapticbox.target.device.base.DeviceReading`).

    Attributes:
        t: device time of the read, s (finite).
        count: position encoder count, 4X decoded (int64).
        edge_ticks: time stamp of the latest encoder edge, in 80 MHz counter
            timebase ticks; -1 before the first edge.
        edge_count: the count just after that edge (int64).
        transducer_v: torque transducer voltage, V (finite).
        amp_fault: the amplifier's fault output is asserted.
        estop: the e-stop line is asserted.
    """

    t: Annotated[float, _FINITE]
    count: Annotated[int, _INT64]
    edge_ticks: Annotated[int, _Int(-1, INT64_MAX)]
    edge_count: Annotated[int, _INT64]
    transducer_v: Annotated[float, _FINITE]
    amp_fault: Annotated[bool, _BOOL]
    estop: Annotated[bool, _BOOL]

    @classmethod
    def from_reading(cls, reading: _ReadingLike) -> DeviceSample:
        """A sample of a device reading (allocates: not for the real-time path)."""
        return cls(
            reading.t,
            reading.count,
            reading.edge_ticks,
            reading.edge_count,
            reading.transducer_v,
            reading.amp_fault,
            reading.estop,
        )


@_message("telemetry", max_bytes=MAX_TELEMETRY_BYTES)
@dataclass(frozen=True, slots=True, eq=False)
class TelemetryBatch(Message):
    """``n`` consecutive samples of named float64 channels, in columns.

    Attributes:
        device_id: the device the samples come from.
        seq: sequence number of the first sample (uint64; the batch holds
            ``seq .. seq + n - 1``, so a gap in ``seq`` shows lost samples).
        n: number of samples; every channel has exactly ``n`` values.
        channels: channel name -> read-only 1-D float64 array of length
            ``n``, units as the channel's name says (NaN allowed). On the wire
            each is raw little-endian float64 bytes, 8 * n of them. At most
            :data:`MAX_CHANNELS` channels.

    Build one from arrays with :meth:`from_arrays`, which works ``n`` out.
    Two batches are equal if their fields are, NaN equal to NaN.
    """

    device_id: Annotated[str, _DEVICE_ID]
    seq: Annotated[int, _UINT64]
    n: Annotated[int, _Int(0, MAX_BATCH_SAMPLES)]
    channels: Annotated[Mapping[str, FloatArray], _CHANNELS]

    def _check(self) -> None:
        if self.n and self.seq + self.n - 1 > UINT64_MAX:
            raise _RuleError(f"seq {self.seq} + n {self.n} overflows uint64").under("seq")
        for name, column in self.channels.items():
            if column.shape[0] != self.n:
                raise (
                    _RuleError(
                        f"{column.shape[0]} samples ({8 * column.shape[0]} bytes), expected n = {self.n} "
                        f"({8 * self.n} bytes)"
                    )
                    .under(f"[{name!r}]")
                    .under("channels")
                )

    @classmethod
    def from_arrays(cls, device_id: str, seq: int, channels: Mapping[str, npt.ArrayLike]) -> TelemetryBatch:
        """A batch of equal-length columns; ``n`` is their length (0 with no channels)."""
        try:
            columns = _at("channels", _CHANNELS.check, channels)
        except _RuleError as exc:
            raise MessageError(exc.render(cls.__name__)) from None
        lengths = {name: len(column) for name, column in columns.items()}
        if len(set(lengths.values())) > 1:
            raise MessageError(f"{cls.__name__}.channels: unequal lengths {lengths}")
        return cls(device_id, seq, next(iter(lengths.values()), 0), columns)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TelemetryBatch):
            return NotImplemented
        return (
            (self.device_id, self.seq, self.n) == (other.device_id, other.seq, other.n)
            and self.channels.keys() == other.channels.keys()
            and all(np.array_equal(a, other.channels[k], equal_nan=True) for k, a in self.channels.items())
        )


@_struct
@dataclass(frozen=True, slots=True)
class LoopStats(_Struct):
    """Statistics of the real-time loop since it started (a field of :class:`Status`).

    Attributes:
        ticks: ticks run (count).
        misses: ticks that started too late to meet their deadline (count).
        lateness_p50, lateness_p99, lateness_max: wake-up lateness, s (finite;
            may be negative if a tick woke early).
        body_p50, body_max: time spent in a tick's body, s (finite, >= 0).
    """

    ticks: Annotated[int, _COUNT] = 0
    misses: Annotated[int, _COUNT] = 0
    lateness_p50: Annotated[float, _FINITE] = 0.0
    lateness_p99: Annotated[float, _FINITE] = 0.0
    lateness_max: Annotated[float, _FINITE] = 0.0
    body_p50: Annotated[float, _NONNEG] = 0.0
    body_max: Annotated[float, _NONNEG] = 0.0


@_message("status")
@dataclass(frozen=True, slots=True)
class Status(Message):
    """The daemon's state, published about 10 Hz.

    Attributes:
        device_id: the device.
        state: the safety state: ``"idle"``, ``"running"``, ``"stopping"``, ``"fault"`` or
            ``"estop"`` (1-64 characters).
        revision: revision of the parameter set in force (>= 0).
        param_hash: its hash, lowercase hex; empty if no set is loaded.
        faults: the active faults, one reason each (up to 64, non-empty).
        loop: real-time loop statistics.
        t: time of the status, s, on the target's clock (finite).
        owner: the host that holds the control lease ("" when none does).
        stopped: why and when the target last stopped running (a stop and who sent it, the
            heartbeat watchdog, an e-stop, a fault and its reason), with the device time; ""
            when it has not run and stopped since the daemon started (0-1024 characters).
    """

    device_id: Annotated[str, _DEVICE_ID]
    state: Annotated[str, _NAME]
    revision: Annotated[int, _REVISION]
    param_hash: Annotated[str, _HASH_OR_EMPTY]
    faults: Annotated[tuple[str, ...], _Tuple(_Str(1, 1024), 64)]
    loop: Annotated[LoopStats, _Nested(LoopStats)]
    t: Annotated[float, _FINITE]
    owner: Annotated[str, _Str(0, 128)] = ""
    stopped: Annotated[str, _Str(0, 1024)] = ""


class CommandKind(enum.StrEnum):
    """What a :class:`Command` asks for."""

    START = "start"
    STOP = "stop"
    ESTOP = "estop"
    RESET = "reset"
    HEARTBEAT = "heartbeat"
    RELEASE = "release"  # the lease's holder gives it up
    #: the device-watchdog drill (hbox check): the device backend withholds its commands
    DRILL = "drill"


@_message("command")
@dataclass(frozen=True, slots=True)
class Command(Message):
    """A command from a host to a device; the payload of a query on the command key.

    Attributes:
        kind: start, stop, estop, reset, heartbeat, release or drill (a plain str is
            accepted and converted).
        host_id: who sends it (1-128 characters). Every kind but estop takes or needs the
            target's control lease.
        seq: the host's sequence number of the command (uint64).
        force: take the lease over from another host that holds it.
    """

    kind: Annotated[CommandKind, _Enum(CommandKind)]
    host_id: Annotated[str, _Str(1, 128)]
    seq: Annotated[int, _UINT64]
    force: Annotated[bool, _BOOL] = False


@_message("deploy")
@dataclass(frozen=True, slots=True)
class Deploy(Message):
    """A parameter set to deploy, from a host; the payload of a query on the deploy key.

    Attributes:
        toml: the TOML document (parsed and checked by the target).
        host_id: who sends it (1-128 characters): a deploy takes or needs the control lease.
        force: take the lease over from another host that holds it.
    """

    toml: Annotated[str, _TEXT]
    host_id: Annotated[str, _Str(1, 128)]
    force: Annotated[bool, _BOOL] = False


@_message("params")
@dataclass(frozen=True, slots=True)
class ParamsMessage(Message):
    """A parameter set as TOML text (parsed and checked by :mod:`hapticbox.common.params`).

    Attributes:
        toml: the TOML document.
        revision: its revision (>= 0).
        hash: its hash, lowercase hex (1-128 digits). This module does not
            recompute it: that is the parameter layer's job.
    """

    toml: Annotated[str, _TEXT]
    revision: Annotated[int, _REVISION]
    hash: Annotated[str, _HASH]


@_message("device")
@dataclass(frozen=True, slots=True)
class DeviceMessage(Message):
    """What the target's device said of itself at connect; the answer to a query on ``device``.

    The recorder stores these figures with every recording, so a trace exported from it
    carries the device's own encoder resolution and time base, never a constant.

    Attributes:
        backend: the device backend's name, e.g. ``sim`` or ``serial`` (1-64 characters).
        description: one line about the device (may be empty).
        counts_per_rev: position encoder, 4X counts per knob revolution (finite, >= 0; 0: unknown).
        timebase_hz: the clock of the edge time stamps, Hz (finite, >= 0).
        torque_per_volt: knob torque per reference volt, N·m/V (finite; its sign is the amplifier's).
        transducer_gain: K_t, N·m/V (finite; 0 when the device has no transducer).
        reference_limit: the reference range, ±V (finite, >= 0).
        paced: the device's own timer paces the loop.
        simulated: ground truth is available (the simulator).
        extra: backend-specific ``(key, value)`` pairs (firmware version, port, ...; up to 64).
    """

    backend: Annotated[str, _Str(1, 64)]
    description: Annotated[str, _Str(0, 1024)]
    counts_per_rev: Annotated[float, _NONNEG]
    timebase_hz: Annotated[float, _NONNEG]
    torque_per_volt: Annotated[float, _FINITE]
    transducer_gain: Annotated[float, _FINITE]
    reference_limit: Annotated[float, _NONNEG]
    paced: Annotated[bool, _BOOL] = False
    simulated: Annotated[bool, _BOOL] = False
    extra: Annotated[tuple[tuple[str, str], ...], _Tuple(_Record(_Str(0, 256), _Str(0, 1024)), 64)] = ()


#: the most ``(field, message)`` pairs a Reply carries.
_MAX_ERRORS: Final = 1024


@_message("reply")
@dataclass(frozen=True, slots=True)
class Reply(Message):
    """The answer to a deploy or command query.

    Attributes:
        ok: the request was carried out.
        revision: the parameter revision in force after it, or None.
        message: a human-readable summary (may be empty).
        errors: one ``(field, message)`` pair per problem; empty when ``ok``.
    """

    ok: Annotated[bool, _BOOL]
    revision: Annotated[int | None, _Optional(_REVISION)] = None
    message: Annotated[str, _TEXT] = ""
    errors: Annotated[
        tuple[tuple[str, str], ...], _Tuple(_Record(_Str(0, 256), _Str(0, 4096)), _MAX_ERRORS)
    ] = ()

    def _check(self) -> None:
        if self.ok and self.errors:
            raise _RuleError("an ok reply cannot carry errors").under("errors")

    @classmethod
    def success(cls, revision: int | None = None, message: str = "") -> Reply:
        return cls(True, revision, message)

    @classmethod
    def failure(
        cls, message: str, errors: tuple[tuple[str, str], ...] = (), revision: int | None = None
    ) -> Reply:
        return cls(False, revision, message, errors)

    @classmethod
    def from_parameter_error(cls, exc: FieldError, revision: int | None = None) -> Reply:
        """A failed reply listing a ParameterError's (or any FieldError's) ``(field, message)``
        pairs, kept as pairs on the wire, each cut to the wire's bounds (256 and 4096
        characters) with an ellipsis: a long refused value is still a field error.

        The reply always encodes within :data:`MAX_MESSAGE_BYTES`: those bounds are in
        characters, and 1024 pairs of 4096 four-byte UTF-8 characters are 16 MiB. Pairs are
        kept in order while their msgpack size fits (and at most 1023 when more are left);
        what is dropped from the end is counted by a last pair ``("", "(N more errors)")``.
        """

        def cut(text: str, n: int) -> str:
            return text if len(text) <= n else text[: n - 1] + "…"

        message = "invalid parameter set"
        errors = exc.errors
        # the reply without its pairs, plus the array's largest header (5 bytes) and the
        # counting pair's largest size: what the kept pairs may not use
        budget = MAX_MESSAGE_BYTES - len(cls(False, revision, message).encode()) - 5
        budget -= len(msgpack.packb(("", f"({len(errors)} more errors)"), use_bin_type=True))
        room = _MAX_ERRORS if len(errors) <= _MAX_ERRORS else _MAX_ERRORS - 1
        kept: list[tuple[str, str]] = []
        for f, m in errors[:room]:
            pair = (cut(str(f), 256), cut(str(m), 4096))
            size = len(msgpack.packb(pair, use_bin_type=True))
            if size > budget:
                break
            budget -= size
            kept.append(pair)
        if len(kept) < len(errors):
            kept.append(("", f"({len(errors) - len(kept)} more errors)"))
        return cls(False, revision, message, tuple(kept))


class EventKind(enum.StrEnum):
    """The usual :attr:`Event.kind` values (any 1-64 character str is allowed)."""

    DEPLOY = "deploy"
    FAULT = "fault"
    ESTOP = "estop"
    START = "start"
    STOP = "stop"
    RESET = "reset"
    LEASE = "lease"
    WATCHDOG = "watchdog"
    DRILL = "drill"


@_message("event")
@dataclass(frozen=True, slots=True)
class Event(Message):
    """Something that happened on a device, published once.

    Attributes:
        device_id: the device.
        kind: what happened, see :class:`EventKind` (1-64 characters; stored as a plain str).
        detail: free text, e.g. the fault reason or the deployed revision.
        t: when, s, on the target's clock (finite).
    """

    device_id: Annotated[str, _DEVICE_ID]
    kind: Annotated[str, _NAME]
    detail: Annotated[str, _TEXT]
    t: Annotated[float, _FINITE]
