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
* ``lpp``: lines per period, (c_k − c_{k−1})·Δ/(t_k − t_{k−1}), no acceleration.

:class:`BatchTransducerFilter` is :class:`~hapticbox.target.estimation.transducer.TransducerFilter`
(scalar random-walk KF, thesis Q = 0.0005, R = 0.1) itself, on arrays, by the same shared-P argument.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
from hapticbox.common import constants as C
from hapticbox.common.errors import ParameterError
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.base import EncoderSpec, SettingValue
from hapticbox.target.estimation.kalman import KinematicKalman, ThesisMeasurement
from hapticbox.target.estimation.kalman_fast import PlainCore
from hapticbox.target.estimation.transducer import TransducerFilter

Array = npt.NDArray[np.float64]

#: estimators with a batch version
NAMES = ("kf_ca", "kf_cv", "kf_ca_thesis", "kf_cv_thesis", "lpp")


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


def make(
    name: str, spec: EncoderSpec, n: int, settings: Mapping[str, SettingValue] | None = None
) -> BatchEstimator:
    """The batch version of the registry's estimator ``name`` (one of :data:`NAMES`)."""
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
