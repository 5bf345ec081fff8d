"""Motion estimators and the transducer filter over G grid points at once.

The Kalman filters run the **same code** as the real-time loop's:
:class:`~hapticbox.target.estimation.kalman_fast.PlainCore`, with its state
vector ``x`` holding numpy arrays of shape ``(G,)`` instead of floats. Its
covariance P and gains depend only on the model and the tick, never on the
data, so one scalar P is exact for every point (all points start on the same
tick and none is reset alone); the x recursions are the same floating-point
expressions, element by element. Given the same counts, the estimates are
bit-identical to :class:`~hapticbox.target.estimation.kalman.KinematicKalman`'s.

* ``kf_ca``, ``kf_cv``: position-only, R = Δ²/12 (principled tuning);
* ``kf_ca_thesis``, ``kf_cv_thesis``: the thesis' z = [θ, Δθ/T, α_d] with
  α_d the second difference n samples back (:class:`~hapticbox.target.estimation.kalman.ThesisMeasurement`);
* ``lpp``: lines per period, (c_k − c_{k−1})·Δ/(t_k − t_{k−1}), no acceleration;
* ``kf_edge``, ``edge_fit``: the edge-timestamp estimators (:data:`EDGE_NAMES`). Their
  state is data-dependent (kf_edge's covariance follows each point's edge intervals,
  edge_fit's window and start fit its own edges), so no shared-P argument holds:
  :class:`BatchPerPoint` runs one instance of the sequential estimator per point, fed a
  :class:`~hapticbox.target.device.base.DeviceReading` per point built from the batch
  plant's count and edge time stamps (``BatchPlant(edges=True)``). Bit-identical to the
  sequential loop given the same readings, and as slow as G sequential estimators
  (a Python call per point and tick).

:class:`BatchTransducerFilter` is :class:`~hapticbox.target.estimation.transducer.TransducerFilter`
(scalar random-walk KF, thesis Q = 0.0005, R = 0.1) itself, on arrays, by the same shared-P argument.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from hapticbox.common import constants as C
from hapticbox.common.errors import ParameterError
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.base import EncoderSpec, SettingValue
from hapticbox.target.estimation.kalman import KinematicKalman, ThesisMeasurement
from hapticbox.target.estimation.kalman_fast import PlainCore
from hapticbox.target.estimation.transducer import TransducerFilter

Array = npt.NDArray[np.float64]

#: the edge-timestamp estimators (one sequential instance per point, :class:`BatchPerPoint`)
EDGE_NAMES = ("kf_edge", "edge_fit")
#: estimators with a batch version
NAMES = ("kf_ca", "kf_cv", "kf_ca_thesis", "kf_cv_thesis", "lpp", *EDGE_NAMES)


class EdgeSource(Protocol):
    """What :class:`BatchPerPoint` reads besides the count: the batch plant's edge time stamps
    (counter-clock ticks, −1 before the first edge) and the count just after each edge."""

    edge_ticks: npt.NDArray[np.int64]
    edge_count: npt.NDArray[np.int64]


def needs_edges(name: str) -> bool:
    """True for the estimators that read the plant's edge time stamps."""
    return name in EDGE_NAMES


class BatchEstimator:
    """``update(count, t)`` with counts of shape (G,); ``position``, ``velocity``, ``acceleration``."""

    name = ""
    gives_acceleration = False

    def __init__(self, spec: EncoderSpec, n: int) -> None:
        self.spec = spec
        self.n = n
        self.position: Array = np.full(n, math.nan)
        self.velocity: Array = np.full(n, math.nan)
        self.acceleration: Array = np.full(n, math.nan)

    def update(self, count: Array, t: float) -> None:
        raise NotImplementedError


class BatchKalman(BatchEstimator):
    """The registry's Kalman filter ``name`` (fast implementation), vectorised (module doc)."""

    def __init__(self, name: str, spec: EncoderSpec, n: int, settings: Mapping[str, SettingValue]) -> None:
        super().__init__(spec, n)
        ref = registry.make(name, spec, dict(settings))  # validates the settings, builds the model
        if not isinstance(ref, KinematicKalman) or not isinstance(ref.core, PlainCore):
            raise ParameterError([("estimator.name", f"{name!r} has no batch version")])
        self.name = name
        model = ref.model
        self.model = model
        self.core = PlainCore(model)
        self.dim = model.dim
        self.gives_acceleration = model.dim == 3
        self._meas = ThesisMeasurement(spec, model.accel_lag) if model.measure == "thesis" else None
        self._r = float(model.R[0, 0])
        self._step = spec.step
        self._n_lag = model.accel_lag
        self._kv = spec.step / spec.period
        self._ka = spec.step / (model.accel_lag * spec.period) ** 2
        self._hist: Array | None = None  # the last 2n + 1 counts, a ring over axis 0
        self._head = 0
        self._started = False

    def update(self, count: Array, t: float) -> None:
        core: Any = self.core  # PlainCore with arrays in place of floats (module doc)
        x: list[Any] = core.x  # arrays in place of floats: the same recursions element-wise
        meas: Any = self._meas  # ThesisMeasurement, with an array of counts in place of an int
        if meas is not None:
            z = meas.update(count)  # the sequential filters' own builder, on arrays
            if not self._started:
                core.start([z[0], np.zeros(self.n), np.zeros(self.n)])
                self._started = True
            else:
                core.predict()
                core.update_all(z)
        else:
            zp = count * self._step
            if not self._started:
                core.start([zp, np.zeros(self.n), np.zeros(self.n)])
                self._started = True
            else:
                core.predict()
                core.update_position(zp, self._r)
        self.position = x[0]
        self.velocity = x[1]
        if self.dim == 3:
            self.acceleration = x[2]


class BatchLinesPerPeriod(BatchEstimator):
    """:class:`~hapticbox.target.estimation.fixed_time.LinesPerPeriod`, vectorised."""

    name = "lpp"

    def __init__(self, spec: EncoderSpec, n: int) -> None:
        super().__init__(spec, n)
        self._c = np.zeros(n)
        self._t = math.nan
        self._step = spec.step

    def update(self, count: Array, t: float) -> None:
        if self._t != self._t:
            self.velocity = np.zeros(self.n)
        else:
            dt = t - self._t
            self.velocity = (count - self._c) * self._step / dt if dt > 0 else np.zeros(self.n)
        self._c = count
        self._t = t
        self.position = count * self._step


class BatchPerPoint(BatchEstimator):
    """One sequential instance of the registry's estimator ``name`` per point (module doc).

    Each :meth:`update` fills point p's :class:`~hapticbox.target.device.base.DeviceReading`
    with t, its count, edge time stamp and edge count (``source``, the batch plant) and
    calls that point's estimator on it, as :class:`~hapticbox.target.loop.loop.Loop` does."""

    def __init__(
        self, name: str, spec: EncoderSpec, n: int, settings: Mapping[str, SettingValue], source: EdgeSource
    ) -> None:
        super().__init__(spec, n)
        self.name = name
        self.gives_acceleration = registry.gives_acceleration(name, dict(settings))
        self.instances = [registry.make(name, spec, dict(settings)) for _ in range(n)]
        self.readings = [DeviceReading() for _ in range(n)]
        self.source = source

    def update(self, count: Array, t: float) -> None:
        src = self.source
        counts = count.astype(np.int64).tolist()
        ticks = src.edge_ticks.tolist()
        ecount = src.edge_count.tolist()
        pos: list[float] = []
        vel: list[float] = []
        acc: list[float] = []
        for p, (est, r) in enumerate(zip(self.instances, self.readings, strict=True)):
            r.t = t
            r.count = counts[p]
            r.edge_ticks = ticks[p]
            r.edge_count = ecount[p]
            e = est.update(r)
            pos.append(e.position)
            vel.append(e.velocity)
            acc.append(e.acceleration)
        self.position = np.array(pos)
        self.velocity = np.array(vel)
        self.acceleration = np.array(acc)


def make(
    name: str,
    spec: EncoderSpec,
    n: int,
    settings: Mapping[str, SettingValue] | None = None,
    source: EdgeSource | None = None,
) -> BatchEstimator:
    """The batch version of the registry's estimator ``name`` (one of :data:`NAMES`); an edge
    estimator reads ``source``'s edge time stamps (a :class:`BatchPlant` made with ``edges=True``)."""
    if name in EDGE_NAMES:
        if source is None:
            raise ParameterError(
                [("estimator.name", f"{name!r} needs edge time stamps: the batch plant must make them")]
            )
        return BatchPerPoint(name, spec, n, dict(settings or {}), source)
    if name == "lpp":
        registry.make(name, spec, dict(settings or {}))  # the same checks
        return BatchLinesPerPeriod(spec, n)
    if name in NAMES:
        s = dict(settings or {})
        if s.get("impl", "fast") != "fast":
            raise ParameterError(
                [("estimator.settings.impl", "must be 'fast': the batch runs the fast implementation")]
            )
        return BatchKalman(name, spec, n, s)
    raise ParameterError(
        [("estimator.name", f"{name!r} has no batch version: batch estimators are {', '.join(NAMES)}")]
    )


class BatchTransducerFilter(TransducerFilter):
    """The transducer's scalar Kalman filter (thesis Q = 0.0005, R = 0.1, H = 1) for ``n`` points:
    :class:`~hapticbox.target.estimation.transducer.TransducerFilter` itself, fed (G,) arrays
    (one scalar P serves every point: see its module doc)."""

    __slots__ = ("n",)

    def __init__(
        self, n: int, q: float = C.TRANSDUCER_KF_Q, r: float = C.TRANSDUCER_KF_R, h: float = 1.0
    ) -> None:
        super().__init__(q, r, h)
        self.n = n
