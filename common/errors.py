"""Every exception hapticbox raises on purpose, in one module.

All derive from :class:`HapticBoxError`, so a caller can catch the family.
"""

from __future__ import annotations


class HapticBoxError(Exception):
    """Base class of every hapticbox error."""


class ParameterError(HapticBoxError, ValueError):
    """A parameter set (or one field of it) is invalid.

    ``errors`` holds one ``(field, message)`` pair per problem found, so a
    reply can list them all; ``str()`` joins them.
    """

    def __init__(self, errors: list[tuple[str, str]]) -> None:
        self.errors = list(errors)
        super().__init__("; ".join(f"{field}: {msg}" for field, msg in self.errors))


class MessageError(HapticBoxError, ValueError):
    """A wire message could not be decoded or does not match its schema."""


class KeyExprError(HapticBoxError, ValueError):
    """A device id or key expression part is not allowed."""


class DeviceError(HapticBoxError):
    """A device backend refused an operation."""


class DeviceStateError(DeviceError):
    """An operation is not allowed in the device's current lifecycle state."""


class TraceError(HapticBoxError, ValueError):
    """A trace file is malformed or lacks the columns an operation needs."""


class EstimatorError(HapticBoxError, ValueError):
    """An estimator was asked for by an unknown name, with bad settings, or on unfit input."""
