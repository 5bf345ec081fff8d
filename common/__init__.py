"""The layer both ends share: constants, errors, parameter sets, messages, key expressions."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("hapticbox")
except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
    __version__ = "0+unknown"

__all__ = ["__version__"]
