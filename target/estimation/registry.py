"""Estimators by name and settings: ``make(name, spec, settings)`` and ``available()``.

Settings are checked here, once, before construction: an unknown name or
setting, a value of the wrong type (a bool where a number is expected
included), NaN or ±Inf, or a value out of range raises
:class:`~hapticbox.common.errors.EstimatorError` whose message begins with
``estimator.<setting>: `` (or ``estimator.name: ``) and names the value and the
rule.

The Kalman filters come in two implementations selected by the ``impl``
setting: ``"fast"`` (plain floats, for the real-time loop; the default) and
``"filterpy"`` (the reference on ``filterpy.kalman.KalmanFilter``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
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


@dataclass(frozen=True)
class _Entry:
    impls: Mapping[str, type[Estimator]]  # "default" or "fast"/"filterpy"

    @property
    def primary(self) -> type[Estimator]:
        return next(iter(self.impls.values()))

    @property
    def settings(self) -> tuple[Setting, ...]:
        own = self.primary.settings
        return (*own, IMPL) if len(self.impls) > 1 else own


def _entries() -> dict[str, _Entry]:
    single: list[type[Estimator]] = [
        fixed_time.LinesPerPeriod,
        fixed_time.BackwardDifference,
        fixed_time.TaylorSeries,
        fixed_time.LeastSquares,
        fixed_position.FixedPosition,
        cet.ConstantElapsedTime,
        cet.VariableElapsedTime,
        adaptive.AdaptiveWindow,
        adaptive.FirstOrderAdaptiveWindow,
        edge_fit.EdgeFit,
    ]
    dual: list[tuple[type[Estimator], type[Estimator]]] = [
        (kalman_fast.FastKalmanCV, kalman.KalmanCV),
        (kalman_fast.FastKalmanCA, kalman.KalmanCA),
        (kalman_fast.FastKalmanCVThesis, kalman.KalmanCVThesis),
        (kalman_fast.FastKalmanCAThesis, kalman.KalmanCAThesis),
        (kalman_fast.FastEdgeKalman, kalman.EdgeKalman),
    ]
    out: dict[str, _Entry] = {cls.name: _Entry({"default": cls}) for cls in single}
    for fast, ref in dual:
        out[fast.name] = _Entry({"fast": fast, "filterpy": ref})
    for cls in (kalman_fast.SteadyStateCV, kalman_fast.SteadyStateCA):
        out[cls.name] = _Entry({"default": cls})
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
        f"estimator.name: {name!r} is not a known estimator: must be one of {', '.join(_ENTRIES)}"
    )


def check_setting(s: Setting, value: object) -> SettingValue:
    """Validate one value against its setting; return it normalised (int → float for floats)."""
    try:
        return settings.check(s, value, f"estimator.{s.name}")
    except ParameterError as e:
        field, msg = e.errors[0]
        raise EstimatorError(f"{field}: {msg}") from None


def make(
    name: str, spec: EncoderSpec | None = None, settings: Mapping[str, SettingValue] | None = None
) -> Estimator:
    """A new estimator ``name`` for ``spec`` (default: the Haptic Box at 1 kHz) with ``settings``."""
    if not isinstance(name, str) or name not in _ENTRIES:
        raise _unknown(name)
    entry = _ENTRIES[name]
    spec = spec if spec is not None else EncoderSpec()
    _check_spec(spec)
    given = dict(settings or {})
    known = {s.name: s for s in entry.settings}
    for key in given:
        if key not in known:
            allowed = ", ".join(known) if known else "none"
            raise EstimatorError(
                f"estimator.{key}: {given[key]!r} is not a setting of {name!r}: settings are {allowed}"
            )
    values: dict[str, Any] = {}
    for key, s in known.items():
        values[key] = check_setting(s, given[key]) if key in given else s.default
    impl = str(values.pop("impl", "default"))
    cls = entry.impls[impl]
    return cls(spec, **values)


def _check_spec(spec: EncoderSpec) -> None:
    for field in ("counts_per_rev", "timebase_hz", "period"):
        v = getattr(spec, field)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise EstimatorError(f"estimator.{field}: {v!r} is not allowed: must be a finite number > 0")
