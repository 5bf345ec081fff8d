"""Named plug-ins from entry points: the one loader of every table other packages extend.

Five name-keyed tables take additions from other installed packages, each through its own
entry-point group (Python packaging's ``[project.entry-points."GROUP"]`` table: the entry
point's name is the plug-in's name, its object the plug-in)::

    group                    table                                   the object
    hapticbox.modes          hapticbox.target.control.registry       a Controller subclass
    hapticbox.devices        hapticbox.target.device.registry        a Backend (or a callable returning one)
    hapticbox.estimators     hapticbox.target.estimation.registry    an Estimator subclass
    hapticbox.operators      hapticbox.target.device.operator        a Script
    hapticbox.environments   hapticbox.target.control.environment    a Kind

A :class:`Plugins` is one table, a read-only mapping by name: the built-ins hapticbox adds
(:meth:`Plugins.add`, in order) and, after them, the group's entry points, loaded once, the
first time the table is read (:meth:`Plugins.reload` forgets them, e.g. after ``sys.path``
changed). Each table says what it takes with its ``accept(name, obj, source, known)``: the
item to list under ``name``, or an exception saying why not (a
:class:`~hapticbox.common.errors.RegistryError`'s text is the reason as it stands; any
other exception is shown with its type, as an import error is).

An entry point that cannot be imported, is not what its table takes, or whose name is
taken (by a built-in, or by an earlier entry point of another distribution) is
**broken**: :meth:`Plugins.broken` lists it with the distribution and why, and it is never
used. The same distribution found twice on ``sys.path`` counts once.

Nothing here is on the real-time path: the tables are read when a set is validated or a
command lists them, never in a tick.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Final, TypeVar

from hapticbox.common.errors import RegistryError

T = TypeVar("T")

#: the distribution name of the built-ins
HAPTICBOX: Final = "hapticbox"

#: ``accept(name, obj, source, known) -> item``: what a table makes of an entry point's object
#: (``source``: its distribution; ``known``: the table so far); raises to refuse it
Accept = Callable[[str, object, str, Mapping[str, T]], T]


def instances(cls: type[T], what: str) -> Accept[T]:
    """The ``accept`` of a table whose items are ``cls`` instances with a ``name`` (the entry
    point's), a ``description`` and a callable ``build`` (an operator Script, an environment
    Kind); ``what`` names them in the reasons ("operator Script")."""

    def accept(name: str, obj: object, source: str, known: Mapping[str, T]) -> T:
        if not isinstance(obj, cls):
            raise RegistryError(f"{obj!r} is not an {what}")
        declared = getattr(obj, "name", None)
        if declared != name:
            raise RegistryError(f"entry point {name!r} names {what} {declared!r}")
        if not callable(getattr(obj, "build", None)) or not getattr(obj, "description", ""):
            raise RegistryError(f"{what} {name!r} declares no description or no build")
        return obj

    return accept


@dataclass(frozen=True)
class Broken:
    """An entry point that could not be used: listed with why, never used."""

    name: str  #: the entry point's name
    source: str  #: the distribution that declares it
    error: str  #: why it is not used


class Plugins(Mapping[str, T]):
    """One name-keyed table: the built-ins, then the entry points of ``group`` (a live,
    read-only mapping: iterating it, ``in`` and ``[name]`` see the plug-ins)."""

    def __init__(self, group: str, accept: Accept[T]) -> None:
        self.group = group
        self._accept = accept
        self._builtin: dict[str, T] = {}
        self._loaded: dict[str, T] | None = None
        self._sources: dict[str, str] = {}
        self._broken: dict[str, Broken] = {}

    @property
    def builtin(self) -> Mapping[str, T]:
        """The built-ins alone, by name (read-only)."""
        return MappingProxyType(self._builtin)

    def add(self, name: str, item: T) -> None:
        """Add a built-in (hapticbox's own, or a test's toy): the table's checks are the caller's."""
        self._builtin[name] = item
        self._loaded = None

    def remove(self, name: str) -> None:
        """Remove a built-in added by :meth:`add`."""
        self._builtin.pop(name, None)
        self._loaded = None

    def reload(self) -> None:
        """Forget the loaded entry points: the next question finds them again."""
        self._loaded = None

    def _load(self) -> dict[str, T]:
        if self._loaded is not None:
            return self._loaded
        out = dict(self._builtin)
        sources = dict.fromkeys(out, HAPTICBOX)
        broken: dict[str, Broken] = {}
        for ep in importlib.metadata.entry_points(group=self.group):
            source = ep.dist.name if ep.dist is not None else "?"
            if ep.name in out:
                if sources[ep.name] != source:
                    broken[ep.name] = Broken(
                        ep.name, source, f"name {ep.name!r} is taken by {sources[ep.name]}"
                    )
                continue  # else the same distribution, seen twice on sys.path
            try:
                item = self._accept(ep.name, ep.load(), source, out)
            except RegistryError as e:
                broken[ep.name] = Broken(ep.name, source, str(e))
            except Exception as e:  # a broken plug-in is listed, never fatal
                broken[ep.name] = Broken(ep.name, source, f"{type(e).__name__}: {e}")
            else:
                out[ep.name] = item
                sources[ep.name] = source
                broken.pop(ep.name, None)
        self._loaded = out
        self._sources = sources
        self._broken = broken
        return out

    def __getitem__(self, name: str) -> T:
        return self._load()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(self._load()))

    def __len__(self) -> int:
        return len(self._load())

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self._load()

    def names(self) -> tuple[str, ...]:
        """The usable names, built-ins first."""
        return tuple(self._load())

    def find(self, name: object) -> T | None:
        """The item ``name``, or None if there is none (a broken one, or not a string)."""
        return self._load().get(name) if isinstance(name, str) else None

    def source(self, name: str) -> str:
        """The distribution that provides ``name`` (:data:`HAPTICBOX` for the built-ins; "?" if none)."""
        self._load()
        return self._sources.get(name, "?")

    def broken(self) -> list[Broken]:
        """The entry points that are not used, with why."""
        self._load()
        return list(self._broken.values())

    def why(self, name: object) -> str:
        """Why entry point ``name`` is not used ("" if it is, or if there is no such entry point)."""
        self._load()
        b = self._broken.get(name) if isinstance(name, str) else None
        return b.error if b is not None else ""

    def unknown_suffix(self, name: object) -> str:
        """``" (why)"`` when ``name`` is a broken entry point: said after "not known" errors."""
        why = self.why(name)
        return f" ({why})" if why else ""
