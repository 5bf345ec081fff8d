"""Registry: names, settings, and the rejections (message ``estimator.<setting>: ...``)."""

from __future__ import annotations

import math

import pytest
from hapticbox.common.errors import EstimatorError, HapticBoxError
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.base import EncoderSpec, Estimator
from hapticbox.target.estimation.kalman import KalmanCA
from hapticbox.target.estimation.kalman_fast import FastKalmanCA
from hypothesis import given
from hypothesis import strategies as st


def test_every_estimator_is_listed_with_described_settings() -> None:
    infos = registry.available()
    assert len(infos) == 17
    for info in infos:
        assert info.description
        for s in info.settings:
            assert s.description
            assert s.kind in ("int", "float", "str", "bool")
            registry.check_setting(s, s.default)  # defaults obey their own rules
        est = registry.make(info.name, EncoderSpec())
        assert isinstance(est, Estimator)
        assert est.name == info.name
        assert est.needs_edges == info.needs_edges
        assert all(isinstance(v, float) for v in est.internals().values())


def test_impl_selects_the_implementation() -> None:
    assert isinstance(registry.make("kf_ca"), FastKalmanCA)
    assert isinstance(registry.make("kf_ca", settings={"impl": "filterpy"}), KalmanCA)
    # the fast path really computes in plain floats, the reference with filterpy
    for name in ("kf_cv", "kf_ca", "kf_cv_thesis", "kf_ca_thesis"):
        assert type(registry.make(name).core).__name__ == "PlainCore"  # type: ignore[attr-defined]
        ref = registry.make(name, settings={"impl": "filterpy"})
        assert type(ref.core).__name__ == "FilterpyCore"  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("name", "settings", "match"),
    [
        ("nope", {}, r"^estimator\.name: 'nope' is not a known estimator: must be one of lpp, "),
        ("lsf", {"windw": 5}, r"^estimator\.windw: 5 is not a setting of 'lsf': settings are window, order"),
        ("lpp", {"x": 1}, r"^estimator\.x: 1 is not a setting of 'lpp': settings are none"),
        ("lsf", {"window": True}, r"^estimator\.window: True is not a number: must be an integer >= 2"),
        ("lsf", {"window": 2.5}, r"^estimator\.window: 2\.5 is not an integer"),
        ("lsf", {"window": "10"}, r"^estimator\.window: '10' is not a number"),
        ("lsf", {"window": 1}, r"^estimator\.window: 1 is out of range: must be an integer >= 2 and <= 1000"),
        ("lsf", {"window": 2, "order": 2}, r"^estimator\.window: 2 is too short for order 2"),
        ("adaptive", {"r": math.nan}, r"^estimator\.r: nan is not finite: must be a finite number > 0"),
        ("adaptive", {"r": math.inf}, r"^estimator\.r: inf is not finite"),
        (
            "adaptive",
            {"r": 0.0},
            r"^estimator\.r: 0\.0 is out of range: must be a finite number > 0 and <= 2",
        ),
        ("adaptive", {"m": 1e-5}, r"^estimator\.m: 1e-05 s is shorter than one period"),
        (
            "foaw",
            {"fit": "middle"},
            r"^estimator\.fit: 'middle' is not allowed: must be one of 'end', 'best'",
        ),
        ("kf_ca", {"impl": "c"}, r"^estimator\.impl: 'c' is not allowed: must be one of 'fast', 'filterpy'"),
        ("kf_cv_thesis", {"square_q": 1}, r"^estimator\.square_q: 1 is not allowed: must be true or false"),
        ("kf_ca", {"q": -1.0}, r"^estimator\.q: -1\.0 is out of range"),
        ("cet_variable", {"t_el_min": 0.1}, r"^estimator\.t_el_min: 0\.1 exceeds t_el_max"),
    ],
)
def test_bad_input_is_rejected(name: str, settings: dict[str, object], match: str) -> None:
    with pytest.raises(EstimatorError, match=match):
        registry.make(name, EncoderSpec(), settings)  # type: ignore[arg-type]


def test_bad_spec_is_rejected() -> None:
    with pytest.raises(EstimatorError, match=r"^estimator\.period: 0\.0 is not allowed"):
        registry.make("lpp", EncoderSpec(period=0.0))


def test_estimator_error_is_a_hapticbox_error() -> None:
    assert issubclass(EstimatorError, HapticBoxError)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_float_settings_accept_exactly_finite_in_range(x: float) -> None:
    s = next(s for s in registry.info("adaptive").settings if s.name == "r")
    ok = math.isfinite(x) and 0.0 < x <= 2.0
    if ok:
        assert registry.check_setting(s, x) == x
    else:
        with pytest.raises(EstimatorError, match=r"^estimator\.r: "):
            registry.check_setting(s, x)


@pytest.mark.parametrize("name", [i.name for i in registry.available() if i.needs_edges])
def test_edge_estimators_refuse_readings_without_edges(name: str) -> None:
    est = registry.make(name)
    r = DeviceReading()
    est.update(r)  # at rest, no edge yet: fine
    r.t, r.count = 0.001, 2  # moved, but still no edge time stamp: no edge data at all
    with pytest.raises(EstimatorError, match=r"^estimator\.name: this estimator needs edge time stamps"):
        est.update(r)


@pytest.mark.parametrize("name", registry.names())
def test_reset_restarts_identically(name: str) -> None:
    from estimation_synth import HIGH_SPEED, make_trace
    from hapticbox.target.estimation.replay import replay, spec_of

    tr = make_trace(HIGH_SPEED, 0.3)
    est = registry.make(name, spec_of(tr))
    a = replay(est, tr)
    b = replay(est, tr)  # replay resets first
    assert (a.velocity == b.velocity).all()
