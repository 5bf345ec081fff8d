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
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from hapticbox.common import settings
from hapticbox.common.errors import EstimatorError, ParameterError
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


_ENTRIES = _entries()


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
        )
        for name, e in _ENTRIES.items()
    ]


def names() -> list[str]:
    return list(_ENTRIES)


def info(name: str) -> EstimatorInfo:
    for i in available():
        if i.name == name:
            return i
    raise _unknown(name)


def _unknown(name: object) -> EstimatorError:
    return EstimatorError(
        [("estimator.name", f"{name!r} is not a known estimator: must be one of {', '.join(_ENTRIES)}")]
    )


def check_setting(s: Setting, value: object) -> SettingValue:
    """Validate one value against its setting; return it normalised (int → float for floats)."""
    try:
        return settings.check(s, value, f"estimator.{s.name}")
    except ParameterError as e:
        raise EstimatorError(e.errors) from None


def resolve(name: str, given: Mapping[str, object] | None = None) -> dict[str, SettingValue]:
    """Every setting of estimator ``name``: ``given`` checked (all problems at once, fields
    ``estimator.<setting>``), defaults filled in."""
    if not isinstance(name, str) or name not in _ENTRIES:
        raise _unknown(name)
    try:
        return settings.resolve(_ENTRIES[name].settings, dict(given or {}), "estimator", repr(name))
    except ParameterError as e:
        raise EstimatorError(e.errors) from None


def gives_acceleration(name: str, given: Mapping[str, object] | None = None) -> bool:
    """Whether estimator ``name`` with settings ``given`` estimates θ̈ (as declared)."""
    return _ENTRIES[name].acceleration(resolve(name, given)) if name in _ENTRIES else False


def make(
    name: str, spec: EncoderSpec | None = None, settings: Mapping[str, SettingValue] | None = None
) -> Estimator:
    """A new estimator ``name`` for ``spec`` (default: the Haptic Box at 1 kHz) with ``settings``."""
    values: dict[str, Any] = resolve(name, settings)
    spec = spec if spec is not None else EncoderSpec()
    _check_spec(spec)
    impl = str(values.pop("impl", "default"))
    cls = _ENTRIES[name].impls[impl]
    return cls(spec, **values)


def _check_spec(spec: EncoderSpec) -> None:
    for name in ("counts_per_rev", "timebase_hz", "period"):
        v = getattr(spec, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise EstimatorError(
                [(f"estimator.{name}", f"{v!r} is not allowed: must be a finite number > 0")]
            )
