"""Estimators by name and settings: ``make(name, spec, settings)`` and ``available()``.

Settings are checked here, once, before construction: an unknown name or
setting, a value of the wrong type (a bool where a number is expected
included), NaN or ±Inf, or a value out of range raises
:class:`~hapticbox.common.errors.EstimatorError` whose message begins with
``estimator.<setting>: `` (or ``estimator.name: ``) and names the value and the
rule.

Whether an estimator gives an acceleration estimate (θ̈, which open-loop and
force-feedback impedance need when the environment has inertia) is declared
here, per entry, as a function of its settings (:func:`gives_acceleration`);
``tests/target/estimation/test_registry_acceleration.py`` runs every estimator to
check that the declaration tells the truth.

The Kalman filters come in two implementations selected by the ``impl``
setting: ``"fast"`` (plain floats, for the real-time loop; the default) and
``"filterpy"`` (the reference on ``filterpy.kalman.KalmanFilter``).

A third-party package adds an estimator without touching hapticbox, through the
entry-point group ``hapticbox.estimators``: the entry point's name is the
estimator's ``name`` and its object an
:class:`~hapticbox.target.estimation.base.Estimator` subclass (its ``name``,
``description``, ``needs_edges``, ``settings``; constructed as
``cls(spec, **settings)``), which declares whether it gives θ̈ with a class
attribute ``gives_acceleration = True`` (default: it does not)::

    [project.entry-points."hapticbox.estimators"]
    myfilter = "mypackage.estimation:MyFilter"

``estimator.name`` of a parameter set is validated against this table
(:data:`hapticbox.common.params.ESTIMATORS`, read lazily: ``common`` does not
import ``hapticbox.target`` at import), and ``hbox estimators`` lists it. An
entry point that cannot be imported, is not a complete Estimator subclass, or
whose name is taken is listed by :func:`broken` with why and never used (the
loading is :class:`hapticbox.common.plugins.Plugins`, shared by every
extensible table). A plug-in has no batch version: ``hbox zwidth`` and ``hbox
stability`` run the batch estimators (:mod:`hapticbox.target.batch.estimators`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Final

from hapticbox.common import settings
from hapticbox.common.errors import EstimatorError, ParameterError, RegistryError
from hapticbox.common.plugins import HAPTICBOX, Broken, Plugins
from hapticbox.target.estimation import (
    adaptive,
    cet,
    edge_fit,
    fixed_position,
    fixed_time,
    kalman,
    kalman_fast,
)
from hapticbox.target.estimation.base import EncoderSpec, Estimator, Setting, SettingValue

IMPL = Setting(
    "impl",
    "str",
    "fast",
    "",
    "fast: plain floats (real-time); filterpy: the filterpy.kalman reference",
    choices=("fast", "filterpy"),
)


@dataclass(frozen=True)
class EstimatorInfo:
    """What ``available()`` lists for one estimator."""

    name: str
    description: str
    needs_edges: bool
    settings: tuple[Setting, ...]
    module: str
    acceleration: str = "no"  # "yes", "no", or when, e.g. "when order >= 2"
    source: str = HAPTICBOX  # the distribution that provides it


#: declares, from an estimator's resolved settings, whether it gives θ̈
Acceleration = Callable[[Mapping[str, SettingValue]], bool]


@dataclass(frozen=True)
class _Rule:
    """``gives θ̈`` as a declaration: always, never, or when one setting has certain values."""

    text: str
    when: Acceleration

    def __call__(self, values: Mapping[str, SettingValue]) -> bool:
        return self.when(values)


ALWAYS = _Rule("yes", lambda _v: True)
NEVER = _Rule("no", lambda _v: False)


def _at_least(setting: str, low: int) -> _Rule:
    return _Rule(f"when {setting} >= {low}", lambda v: int(v[setting]) >= low)


def _equals(setting: str, value: str) -> _Rule:
    return _Rule(f"when {setting} = {value!r}", lambda v: v[setting] == value)


@dataclass(frozen=True)
class _Entry:
    impls: Mapping[str, type[Estimator]]  # "default" or "fast"/"filterpy"
    acceleration: _Rule = field(default=NEVER)

    @property
    def primary(self) -> type[Estimator]:
        return next(iter(self.impls.values()))

    @property
    def settings(self) -> tuple[Setting, ...]:
        own = self.primary.settings
        return (*own, IMPL) if len(self.impls) > 1 else own


def _entries() -> dict[str, _Entry]:
    """The table: each estimator, its implementations, and whether it gives θ̈."""
    single: list[tuple[type[Estimator], _Rule]] = [
        (fixed_time.LinesPerPeriod, NEVER),
        (fixed_time.BackwardDifference, _at_least("order", 2)),
        (fixed_time.TaylorSeries, _at_least("order", 1)),
        (fixed_time.LeastSquares, _at_least("order", 2)),
        (fixed_position.FixedPosition, NEVER),
        (cet.ConstantElapsedTime, NEVER),
        (cet.VariableElapsedTime, NEVER),
        (adaptive.AdaptiveWindow, NEVER),
        (adaptive.FirstOrderAdaptiveWindow, NEVER),
        (edge_fit.EdgeFit, ALWAYS),
    ]
    dual: list[tuple[type[Estimator], type[Estimator], _Rule]] = [
        (kalman_fast.FastKalmanCV, kalman.KalmanCV, NEVER),
        (kalman_fast.FastKalmanCA, kalman.KalmanCA, ALWAYS),
        (kalman_fast.FastKalmanCVThesis, kalman.KalmanCVThesis, NEVER),
        (kalman_fast.FastKalmanCAThesis, kalman.KalmanCAThesis, ALWAYS),
        (kalman_fast.FastEdgeKalman, kalman.EdgeKalman, _equals("model", "ca")),
    ]
    out: dict[str, _Entry] = {cls.name: _Entry({"default": cls}, acc) for cls, acc in single}
    for fast, ref, acc in dual:
        out[fast.name] = _Entry({"fast": fast, "filterpy": ref}, acc)
    out[kalman_fast.SteadyStateCV.name] = _Entry({"default": kalman_fast.SteadyStateCV}, NEVER)
    out[kalman_fast.SteadyStateCA.name] = _Entry({"default": kalman_fast.SteadyStateCA}, ALWAYS)
    return out


#: the entry-point group third-party estimators register under
ENTRY_POINT_GROUP: Final = "hapticbox.estimators"


def _accept(name: str, obj: object, source: str, known: Mapping[str, _Entry]) -> _Entry:
    """An entry point's object as an estimator (RegistryError saying why not)."""
    if not isinstance(obj, type) or not issubclass(obj, Estimator):
        raise RegistryError(f"{obj!r} is not an Estimator subclass")
    if getattr(obj, "__abstractmethods__", None):
        raise RegistryError(f"{obj.__name__} does not implement {', '.join(sorted(obj.__abstractmethods__))}")
    declared = getattr(obj, "name", None)
    if declared != name:
        raise RegistryError(f"entry point {name!r} names estimator {declared!r}")
    if not isinstance(obj.description, str) or not obj.description:
        raise RegistryError(f"estimator {name!r} declares no description")
    own = obj.settings
    if not isinstance(own, tuple) or not all(isinstance(x, Setting) for x in own):
        raise RegistryError(f"estimator {name!r}: settings must be a tuple of Setting")
    if len({x.name for x in own}) != len(own):
        raise RegistryError(f"estimator {name!r}: a setting is declared twice")
    acc = getattr(obj, "gives_acceleration", False)
    if not isinstance(acc, bool):
        raise RegistryError(f"estimator {name!r}: gives_acceleration must be True or False, got {acc!r}")
    return _Entry({"default": obj}, ALWAYS if acc else NEVER)


#: the estimators: the built-ins (the table above), then the group's entry points
PLUGINS: Final = Plugins[_Entry](ENTRY_POINT_GROUP, _accept)
for _name, _entry in _entries().items():
    PLUGINS.add(_name, _entry)


def available() -> list[EstimatorInfo]:
    """Every estimator with its settings (name, kind, default, unit, description, rule)."""
    return [
        EstimatorInfo(
            name=name,
            description=e.primary.description,
            needs_edges=e.primary.needs_edges,
            settings=e.settings,
            module=e.primary.__module__,
            acceleration=e.acceleration.text,
            source=PLUGINS.source(name),
        )
        for name, e in PLUGINS.items()
    ]


def names() -> list[str]:
    """The usable estimators' names, built-in first."""
    return list(PLUGINS.names())


def estimator_names() -> tuple[str, ...]:
    """The same, as a tuple (what :class:`hapticbox.common.params.RegistryNames` reads)."""
    return PLUGINS.names()


def broken() -> list[Broken]:
    """Entry points that failed to load, with why (``hbox estimators`` lists them)."""
    return PLUGINS.broken()


def info(name: str) -> EstimatorInfo:
    for i in available():
        if i.name == name:
            return i
    raise _unknown(name)


def _unknown(name: object) -> EstimatorError:
    known = ", ".join(PLUGINS.names())
    why = PLUGINS.unknown_suffix(name)
    return EstimatorError(
        [("estimator.name", f"{name!r} is not a known estimator{why}: must be one of {known}")]
    )


def check_name(name: object) -> list[tuple[str, str]]:
    """``estimator.name`` of a set checked against the table: ``[]``, or the one pair saying why."""
    return [] if PLUGINS.find(name) is not None else list(_unknown(name).errors)


def check_setting(s: Setting, value: object) -> SettingValue:
    """Validate one value against its setting; return it normalised (int → float for floats)."""
    try:
        return settings.check(s, value, f"estimator.{s.name}")
    except ParameterError as e:
        raise EstimatorError(e.errors) from None


def resolve(name: str, given: Mapping[str, object] | None = None) -> dict[str, SettingValue]:
    """Every setting of estimator ``name``: ``given`` checked (all problems at once, fields
    ``estimator.<setting>``), defaults filled in."""
    entry = PLUGINS.find(name)
    if entry is None:
        raise _unknown(name)
    try:
        return settings.resolve(entry.settings, dict(given or {}), "estimator", repr(name))
    except ParameterError as e:
        raise EstimatorError(e.errors) from None


def gives_acceleration(name: str, given: Mapping[str, object] | None = None) -> bool:
    """Whether estimator ``name`` with settings ``given`` estimates θ̈ (as declared)."""
    entry = PLUGINS.find(name)
    return entry.acceleration(resolve(name, given)) if entry is not None else False


def make(
    name: str, spec: EncoderSpec | None = None, settings: Mapping[str, SettingValue] | None = None
) -> Estimator:
    """A new estimator ``name`` for ``spec`` (default: the Haptic Box at 1 kHz) with ``settings``."""
    values: dict[str, Any] = resolve(name, settings)
    spec = spec if spec is not None else EncoderSpec()
    _check_spec(spec)
    impl = str(values.pop("impl", "default"))
    cls = PLUGINS[name].impls[impl]
    return cls(spec, **values)


def _check_spec(spec: EncoderSpec) -> None:
    for name in ("counts_per_rev", "timebase_hz", "period"):
        v = getattr(spec, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise EstimatorError(
                [(f"estimator.{name}", f"{v!r} is not allowed: must be a finite number > 0")]
            )
