"""Control modes by name: the built-in ones and any installed package's.

A mode is one :class:`~hapticbox.target.control.modes.Controller` subclass
that declares its ``name``, ``description``, telemetry ``code``, ``settings``
(the ``[controller.settings]`` table of a set), ``gains`` (the ``[controller]``
fields it reads), ``batch`` (the batch loop has it) and ``uses_acceleration``.
Adding a built-in mode is that class plus one :func:`register` line below;
every command (the sequential loop, the parameter-set validation, ``hbox
zwidth`` and ``hbox stability``, their help) takes the modes from here.

A third-party package adds a mode without touching hapticbox, through the
entry-point group ``hapticbox.modes``: the entry point's name is the mode's
name and its object the Controller subclass::

    [project.entry-points."hapticbox.modes"]
    mymode = "mypackage.control:MyMode"

A mode's ``code`` (the value of the telemetry ``mode`` channel) must be unique:
0 to 5 are the built-ins' (:data:`hapticbox.common.telemetry.MODE_CODES`: the
three rendering modes 0 to 2, excitation 3, the teleoperation modes 4 and 5),
:data:`MIN_PLUGIN_CODE` and above are for other packages. An entry point that
cannot be loaded, or declares a taken name or code, is listed by
:func:`broken` with why, and never used (the loading is
:class:`hapticbox.common.plugins.Plugins`, shared by every extensible table).

Where the names live (issue 10): :mod:`hapticbox.common.params` must not
import ``hapticbox.target`` when it is imported (the host and the wire codec
import it alone), yet ``controller.mode`` and ``[controller.settings]`` are
validated from this table. It consults :data:`CATALOGUE` lazily, through
:func:`hapticbox.common.params.mode_catalogue`, the first time a set is
validated; the declarations stay on the classes (one class per mode), never in
a second list in ``common``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Final, cast

from hapticbox.common.errors import ParameterError, RegistryError
from hapticbox.common.params import ControllerParams
from hapticbox.common.plugins import Broken, Plugins
from hapticbox.common.settings import Rule, resolve
from hapticbox.common.telemetry import MODE_CODES
from hapticbox.target.control import excitation, modes
from hapticbox.target.control.environment import Environment
from hapticbox.target.control.modes import Controller
from hapticbox.target.teleop import coupling

#: the entry-point group third-party modes register under
ENTRY_POINT_GROUP: Final = "hapticbox.modes"
#: the smallest telemetry code a mode from another package may declare (below: hapticbox's own)
MIN_PLUGIN_CODE: Final = 16
#: the largest code the ``mode`` channel (int64, through float64 rows) carries exactly
MAX_CODE: Final = 2**31 - 1

#: an entry point that could not be loaded (listed, never used)
BrokenMode = Broken


def _declaration_errors(cls: object, known: Mapping[str, type[Controller]], plugin: bool) -> str:
    """Why ``cls`` cannot be a mode next to ``known`` ("" if it can)."""
    if not isinstance(cls, type) or not issubclass(cls, Controller):
        return f"{cls!r} is not a Controller subclass"
    if getattr(cls, "__abstractmethods__", None):
        return f"{cls.__name__} does not implement {', '.join(sorted(cls.__abstractmethods__))}"
    if not isinstance(cls.name, str) or not cls.name or cls.name.strip() != cls.name:
        return f"{cls.__name__} declares no name"
    if not cls.description:
        return f"mode {cls.name!r} declares no description"
    if cls.name in known:
        return f"name {cls.name!r} is taken by {known[cls.name].__module__}.{known[cls.name].__name__}"
    code = cls.code
    if isinstance(code, bool) or not isinstance(code, int) or not 0 <= code <= MAX_CODE:
        return f"mode {cls.name!r}: code {code!r} is not an integer from 0 to {MAX_CODE}"
    if plugin and code < MIN_PLUGIN_CODE:
        return f"mode {cls.name!r}: code {code} is reserved for hapticbox: use {MIN_PLUGIN_CODE} or more"
    taken = [other.name for other in known.values() if other.code == code]
    if taken:
        return f"mode {cls.name!r}: code {code} is taken by mode {taken[0]!r}"
    return ""


def _accept(name: str, obj: object, source: str, known: Mapping[str, type[Controller]]) -> type[Controller]:
    """An entry point's object as a mode (RegistryError saying why not)."""
    why = _declaration_errors(obj, known, plugin=True)
    cls = cast(type[Controller], obj)
    if not why and cls.name != name:
        why = f"entry point {name!r} names mode {cls.name!r}"
    if why:
        raise RegistryError(why)
    return cls


#: the modes: the built-ins (:func:`register`), then the group's entry points
PLUGINS: Final = Plugins[type[Controller]](ENTRY_POINT_GROUP, _accept)


def register(cls: type[Controller]) -> type[Controller]:
    """Add a mode that ships with hapticbox (or, in a test, a toy one); usable as a decorator.

    Raises :class:`~hapticbox.common.errors.RegistryError` if the class is not a complete
    mode or its name or code is taken."""
    why = _declaration_errors(cls, PLUGINS.builtin, plugin=False)
    if why:
        raise RegistryError(why)
    PLUGINS.add(cls.name, cls)
    return cls


def unregister(name: str) -> None:
    """Remove a mode added by :func:`register` (a test's toy mode)."""
    PLUGINS.remove(name)


def _load() -> Mapping[str, type[Controller]]:
    return PLUGINS


def modes_by_name() -> dict[str, type[Controller]]:
    """Every usable mode by name (built-in first, then entry points)."""
    return dict(_load())


def names() -> tuple[str, ...]:
    """The usable modes' names, built-in first."""
    return PLUGINS.names()


def batch_names() -> tuple[str, ...]:
    """The modes the batch loop can run (``hbox zwidth --mode``, ``hbox stability``)."""
    return tuple(n for n, cls in _load().items() if cls.batch)


def source(name: str) -> str:
    """The distribution that provides mode ``name`` (``"hapticbox"`` for the built-ins)."""
    return PLUGINS.source(name)


def broken() -> list[Broken]:
    """Entry points that failed to load, with why."""
    return PLUGINS.broken()


def unknown_message(name: object) -> str:
    """The one wording of an unknown mode (a string rule's): the known ones listed, and why a
    broken plug-in is not among them."""
    known = _load()
    return Rule("str", choices=tuple(known)).message(name, "is not allowed") + PLUGINS.unknown_suffix(name)


def get(name: str, field: str = "controller.mode") -> type[Controller]:
    """The mode ``name``, or ParameterError naming ``field`` and listing the known ones."""
    known = _load()
    if name not in known:
        raise ParameterError([(field, unknown_message(name))])
    return known[name]


def check(p: ControllerParams) -> list[tuple[str, str]]:
    """What is wrong with a set's ``[controller]`` for its mode: the name, the settings
    (every problem, as ``(field, message)`` pairs; empty when it is fine)."""
    known = _load()
    cls = known.get(p.mode)
    if cls is None:
        return [("controller.mode", unknown_message(p.mode))]
    try:
        resolve(cls.settings, p.settings, "controller.settings", f"mode {p.mode!r}")
    except ParameterError as e:
        return list(e.errors)
    return []


def make(p: ControllerParams, env: Environment, period: float) -> Controller:
    """The controller a parameter set's ``[controller]`` describes (its settings checked)."""
    cls = get(p.mode)
    values = resolve(cls.settings, p.settings, "controller.settings", f"mode {p.mode!r}")
    return cls.from_params(p, values, env, period)


class _Catalogue:
    """What :mod:`hapticbox.common.params` asks of the modes (see
    :class:`hapticbox.common.params.ModeCatalogue`)."""

    def names(self) -> tuple[str, ...]:
        return names()

    def check(self, p: ControllerParams) -> list[tuple[str, str]]:
        return check(p)


#: the object :func:`hapticbox.common.params.mode_catalogue` returns
CATALOGUE: Final = _Catalogue()


# --------------------------------------------------------------------------- the built-ins
register(modes.OpenLoopImpedance)
register(modes.ForceFeedbackImpedance)
register(modes.Admittance)
register(excitation.Excitation)
register(coupling.PositionPosition)
register(coupling.PositionForce)

if {n: c.code for n, c in PLUGINS.builtin.items()} != dict(MODE_CODES):  # pragma: no cover - a dev's slip
    raise RegistryError(f"the built-in modes' codes differ from common.telemetry.MODE_CODES {MODE_CODES}")
