"""Device backends by name: the built-in ones and any installed package's.

A backend is a :class:`Backend` row: a name, one line of description, what
its ``ARG`` is (``hbox-target --device NAME[:ARG]``), its settings (the
``[device.settings]`` table of a parameter set, checked with field-level
errors) and a factory that builds the :class:`~hapticbox.target.device.base.Device`
from a :class:`DeviceConfig`. The device is always built in the loop's own
process, from the parameter set (a picklable TOML text), never handed over.

A third-party package adds a backend without touching hapticbox, through the
entry-point group ``hapticbox.devices``: the entry point's name is the backend
name and its object a :class:`Backend` (or a callable returning one)::

    [project.entry-points."hapticbox.devices"]
    mybox = "mybox.hapticbox_backend:BACKEND"

``hbox devices`` lists what is installed, and every entry point that could
not be used (it cannot be imported, its object is no Backend, or its name is
taken) with why; such a one is never used (the loading is
:class:`hapticbox.common.plugins.Plugins`, shared by every extensible table).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.common.plugins import HAPTICBOX, Broken, Plugins
from hapticbox.common.settings import Setting, SettingValue, resolve
from hapticbox.target.device.base import Device

#: the entry-point group third-party backends register under
ENTRY_POINT_GROUP = "hapticbox.devices"


@dataclass(frozen=True)
class DeviceConfig:
    """What a backend's factory gets: the set, the ARG, the checked settings and the period."""

    pset: ParameterSet
    arg: str
    settings: Mapping[str, SettingValue]
    period: float  # s, 1 / loop.rate


@dataclass(frozen=True)
class Backend:
    """One device backend, as the registry lists it."""

    name: str
    description: str
    factory: Callable[[DeviceConfig], Device]
    arg: str = ""  # what ARG means, e.g. "PORT: the serial device"; "" = takes no ARG
    arg_required: bool = False
    settings: tuple[Setting, ...] = ()
    source: str = "hapticbox"  # the distribution that provides it


#: an entry point that could not be loaded (listed by ``hbox devices``, never used)
BrokenBackend = Broken


def _accept(name: str, obj: object, source: str, known: Mapping[str, Backend]) -> Backend:
    """An entry point's object as a backend: a Backend, or a callable returning one."""
    backend = obj if isinstance(obj, Backend) or not callable(obj) else obj()
    if not isinstance(backend, Backend):
        raise TypeError(f"{obj!r} is not a hapticbox Backend (got {type(backend).__name__})")
    if backend.name != name:
        raise ValueError(f"entry point {name!r} names backend {backend.name!r}")
    return backend if backend.source != HAPTICBOX else _with_source(backend, source)


#: the backends: the built-ins (:func:`register_builtin`), then the group's entry points
PLUGINS: Final = Plugins[Backend](ENTRY_POINT_GROUP, _accept)


def register_builtin(backend: Backend) -> None:
    """Add a backend that ships with hapticbox (called by this module at import)."""
    PLUGINS.add(backend.name, backend)


def _with_source(b: Backend, source: str) -> Backend:
    return Backend(b.name, b.description, b.factory, b.arg, b.arg_required, b.settings, source)


def backends() -> dict[str, Backend]:
    """Every usable backend by name (built-in first, then entry points)."""
    return dict(PLUGINS)


def broken() -> list[Broken]:
    """Entry points that failed to load, with why."""
    return PLUGINS.broken()


def parse(text: str) -> tuple[str, str]:
    """``NAME[:ARG]`` → (name, arg); the name is checked, the ARG is the backend's business."""
    name, _, arg = text.partition(":")
    get(name, field="--device")
    return name, arg


def apply(pset: ParameterSet, text: str) -> ParameterSet:
    """``pset`` with ``--device NAME[:ARG]`` applied: a given ARG replaces the set's; without
    one the set's ARG stays when the set already names this backend (else it is cleared)."""
    name, arg = parse(text)
    values: dict[str, Any] = {"device.name": name}
    if ":" in text:
        values["device.arg"] = arg
    elif name != pset.device.name:
        values["device.arg"] = ""
    return pset.with_values(values)


def get(name: str, field: str = "device.name") -> Backend:
    """The backend ``name``, or ParameterError naming ``field`` and listing the known ones."""
    backend = PLUGINS.find(name)
    if backend is None:
        why = PLUGINS.unknown_suffix(name)
        known = ", ".join(PLUGINS.names())
        raise ParameterError(
            [(field, f"{name!r} is not an installed device backend{why}: known are {known}")]
        )
    return backend


def check(pset: ParameterSet) -> tuple[Backend, dict[str, SettingValue]]:
    """Validate the set's ``[device]`` table against its backend: the name, the ARG and the
    settings (all problems at once). Returns the backend and the resolved settings."""
    d = pset.device
    backend = get(d.name)
    errors: list[tuple[str, str]] = []
    if d.arg and not backend.arg:
        errors.append(("device.arg", f"{d.arg!r}: the {d.name!r} backend takes no argument"))
    if backend.arg_required and not d.arg:
        errors.append(("device.arg", f"the {d.name!r} backend needs one: {backend.arg}"))
    values: dict[str, SettingValue] = {}
    try:
        values = resolve(backend.settings, d.settings, "device.settings", f"device {d.name!r}")
    except ParameterError as e:
        errors.extend(e.errors)
    if errors:
        raise ParameterError(errors)
    return backend, values


def create(pset: ParameterSet) -> Device:
    """A new, unopened device for ``pset`` (in the process that will run the loop)."""
    backend, values = check(pset)
    device = backend.factory(DeviceConfig(pset, pset.device.arg, values, 1.0 / pset.loop.rate))
    device.backend = backend.name
    return device


def _make_sim(config: DeviceConfig) -> Device:
    from hapticbox.target.device.sim import SimDevice

    return SimDevice(config.pset.sim, period=config.period)


register_builtin(
    Backend(
        "sim",
        "the simulated Haptic Box: physics model, operator's hand and faults from the set's [sim] table",
        _make_sim,
    )
)


# the other built-in backends register themselves (imported last: they use the names above)
from hapticbox.target.device import serial_device as _serial_device  # noqa: E402, F401
