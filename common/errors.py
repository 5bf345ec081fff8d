"""Every exception hapticbox raises on purpose, in one module.

All derive from :class:`HapticBoxError`, so a caller can catch the family.
"""

from __future__ import annotations


class HapticBoxError(Exception):
    """Base class of every hapticbox error."""


#: one problem: the field it is about (a dotted path, e.g. ``estimator.settings.q``) and why
FieldMessage = tuple[str, str]


class FieldError(HapticBoxError, ValueError):
    """Base of the errors that carry ``(field, message)`` pairs end to end.

    ``errors`` holds one pair per problem found, so a reply can list them all (the
    loop process's pipe and the Zenoh reply carry the pairs, never the joined text);
    ``str()`` joins them as ``field: message; field: message``.
    """

    def __init__(self, errors: list[FieldMessage]) -> None:
        self.errors = list(errors)
        super().__init__("; ".join(f"{field}: {msg}" for field, msg in self.errors))

    def __reduce__(self) -> tuple[type[FieldError], tuple[list[FieldMessage]]]:
        # across processes (worker pools) with its field list intact
        return (type(self), (self.errors,))


class ParameterError(FieldError):
    """A parameter set (or one field of it) is invalid: one ``(field, message)`` pair per problem."""


class MessageError(HapticBoxError, ValueError):
    """A wire message could not be decoded or does not match its schema."""


class KeyExprError(HapticBoxError, ValueError):
    """A device id or key expression part is not allowed."""


class DeviceError(HapticBoxError):
    """A device backend refused an operation."""


class DeviceStateError(DeviceError):
    """An operation is not allowed in the device's current lifecycle state."""


class DeviceProtocolError(DeviceError):
    """A device-protocol frame could not be encoded or decoded, or the device speaks another
    protocol version (docs/device-protocol.md)."""


class FirmwareBuildError(DeviceError):
    """The firmware's software-in-the-loop library could not be built or loaded (no C compiler,
    a compile error, a library that does not match its sources)."""


class ConformanceError(DeviceError, AssertionError):
    """A device backend failed a check of :mod:`hapticbox.target.device.conformance`."""


class TraceError(HapticBoxError, ValueError):
    """A trace file is malformed or lacks the columns an operation needs."""


class EstimatorError(FieldError):
    """An estimator was asked for by an unknown name, with bad settings, or on unfit input.

    Built from ``(field, message)`` pairs, as every other field error: no text is parsed
    back into a field.
    """


class RegistryError(HapticBoxError, ValueError):
    """A pluggable part (a control mode, an operator script, an environment) declares itself
    wrongly: no name, a name or telemetry code already taken, an incomplete class."""


class NetworkError(HapticBoxError):
    """The Zenoh network could not be opened, or a request over it failed."""


class NetConfigError(NetworkError, ValueError):
    """A Zenoh configuration (file, environment variable or option) is invalid.

    The text names the file (or option) and zenoh's reason.
    """


class TargetNotFoundError(NetworkError, LookupError):
    """No target with the requested id answers (or no target at all).

    ``target_id`` is the id asked for (None when any was acceptable);
    ``available`` lists the ids that are on the network.
    """

    def __init__(self, message: str, target_id: str | None = None, available: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.target_id = target_id
        self.available = tuple(available)


class AmbiguousTargetError(NetworkError, LookupError):
    """Several targets are on the network and none was named; ``available`` lists them."""

    def __init__(self, message: str, available: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.available = tuple(available)


class RequestTimeoutError(NetworkError, TimeoutError):
    """A request was sent but no answer came within its timeout."""


class TargetIdentityError(NetworkError):
    """More than one zenoh session answers for one target id: one of them is not the target,
    so nothing it says is believed (mutual TLS with access control prevents this)."""


class RequestRejectedError(NetworkError):
    """The target answered a request with an error (malformed request, internal error).

    ``message`` is the target's explanation.
    """

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class DeployRefusedError(HapticBoxError):
    """A target refused a parameter set.

    ``errors`` holds the target's ``(field, message)`` pairs; ``reply`` the whole
    :class:`~hapticbox.common.messages.Reply` (typed loosely here to avoid an import cycle).
    """

    def __init__(self, message: str, errors: tuple[tuple[str, str], ...] = (), reply: object = None) -> None:
        detail = "; ".join(f"{field}: {msg}" for field, msg in errors)
        super().__init__(f"{message}: {detail}" if detail else message)
        self.message = message
        self.errors = tuple(errors)
        self.reply = reply


class CommandRefusedError(HapticBoxError):
    """A target refused a command; ``reply`` holds its :class:`~hapticbox.common.messages.Reply`."""

    def __init__(self, message: str, reply: object = None) -> None:
        super().__init__(message)
        self.message = message
        self.reply = reply


class LoopProcessError(HapticBoxError):
    """The loop process did not start, or stopped answering."""


class LoopProcessDiedError(LoopProcessError):
    """The loop process ended before it was ready (a crash at start, a kill, or a script that
    spawns it without the main-module guard); ``exitcode`` is its exit code, if known."""

    def __init__(self, message: str, exitcode: int | None = None) -> None:
        super().__init__(message)
        self.exitcode = exitcode


class RecordingError(HapticBoxError, ValueError):
    """A recording cannot be written, opened or read."""


class SceneError(HapticBoxError):
    """The meshcat server could not be started or reached."""


class BenchError(HapticBoxError):
    """A bench run cannot go ahead (bad estimator list, no trace, unreadable file)."""


class LoopBenchError(HapticBoxError):
    """The loop bench could not run a phase (the target did not start, the recording is empty, ...)."""


class IdentificationError(HapticBoxError, ValueError):
    """A plant identification cannot go ahead: a record too short or without excitation, an
    excitation that cannot meet its limits, an interrupted run (``hbox identify``)."""
