"""Estimators from the ``hapticbox.estimators`` entry-point group (a real distribution on sys.path).

The plug-in is lines-per-period scaled by a setting; every consumer sees it: the registry,
a parameter set's validation, ``hbox estimators``, ``hbox params --describe``, ``hbox
estimate`` over a trace (its velocity is ``gain`` × the built-in lpp's, row by row) and the
loop's acceleration check. A broken entry point (an import error, an object of the wrong
type, a name taken by a built-in, a malformed declaration) is listed with why and never used.
"""

from __future__ import annotations

import csv
import textwrap
from pathlib import Path

import numpy as np
import pytest
from estimation_synth import constant_velocity, make_trace
from hapticbox.common import trace as trace_format
from hapticbox.common.errors import EstimatorError, ParameterError
from hapticbox.common.params import ESTIMATORS, ParameterSet
from hapticbox.host.cli.main import main as hbox
from hapticbox.target.estimation import registry
from hbox_plugins import fixture

PLUGIN = textwrap.dedent(
    '''
    """A third-party estimator: lines per period, scaled."""
    from hapticbox.target.estimation.base import Estimate, Estimator, Setting


    class Scaled(Estimator):
        name = "scaled_lpp"
        description = "a plug-in: lines per period times a gain"
        settings = (Setting("gain", "float", 1.0, "1", "the scale", minimum=0.0, maximum=10.0),)

        def __init__(self, spec, gain):
            super().__init__(spec)
            self.gain = gain
            self.reset()

        def reset(self):
            self._c = None
            self._t = 0.0
            self.estimate = Estimate()

        def update(self, sample):
            e = self.estimate
            step = self.spec.step
            if self._c is None or sample.t <= self._t:
                e.velocity = 0.0
            else:
                e.velocity = self.gain * (sample.count - self._c) * step / (sample.t - self._t)
            self._c, self._t = sample.count, sample.t
            e.position = sample.count * step
            return e


    class Taken(Scaled):
        name = "kf_ca"


    class Unsure(Scaled):
        name = "unsure"
        gives_acceleration = "maybe"


    NOT_AN_ESTIMATOR = 42
    '''
)

ENTRY_POINTS = {
    "scaled_lpp": "hbox_est_demo:Scaled",
    "kf_ca": "hbox_est_demo:Taken",
    "unsure": "hbox_est_demo:Unsure",
    "wrong_type": "hbox_est_demo:NOT_AN_ESTIMATOR",
    "missing": "hbox_est_nowhere:Estimator",
}


plugin = fixture("hbox-est-demo", "hbox_est_demo", PLUGIN, registry.PLUGINS, ENTRY_POINTS)


def test_without_the_distribution_the_name_is_unknown() -> None:
    assert "scaled_lpp" not in registry.names()
    with pytest.raises(ParameterError, match=r"estimator.name: 'scaled_lpp' is not a known estimator: must"):
        ParameterSet.from_toml('[estimator]\nname = "scaled_lpp"\n')


def test_the_plugin_is_in_the_registry_validation_and_listings(
    plugin: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert registry.names()[-1] == "scaled_lpp"  # after the built-ins
    assert "scaled_lpp" in ESTIMATORS
    assert registry.info("scaled_lpp").source == "hbox-est-demo"
    assert not registry.gives_acceleration("scaled_lpp")
    pset = ParameterSet.from_toml('[estimator]\nname = "scaled_lpp"\n[estimator.settings]\ngain = 2.0\n')
    assert pset.estimator.name == "scaled_lpp"
    with pytest.raises(EstimatorError, match=r"estimator.gain: 11.0 is out of range"):
        registry.make("scaled_lpp", settings={"gain": 11.0})

    assert hbox(["estimators"]) == 0
    out = capsys.readouterr().out
    assert (
        "scaled_lpp: a plug-in: lines per period times a gain  [gives acceleration: no]  [from hbox-est-demo]"
        in out
    )
    assert "    gain = 1  (float; a finite number >= 0 and <= 10)  the scale" in out
    assert hbox(["params", "--describe"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "estimator.name (str)" in x)
    assert "'kf_ca_ss', 'scaled_lpp'." in line


def test_hbox_estimate_runs_the_plugin(plugin: Path, tmp_path: Path) -> None:
    src = tmp_path / "in.csv"
    trace_format.write(make_trace(constant_velocity(1.0), 0.2, edges=False), src)

    def velocity(name: str, *settings: str) -> np.ndarray:
        out = tmp_path / f"{name}.csv"
        sets = [a for s in settings for a in ("--set", s)]
        assert hbox(["estimate", str(src), "--estimator", name, *sets, "-o", str(out)]) == 0
        with open(out, newline="") as f:
            return np.array([float(r["velocity"]) for r in csv.DictReader(f)])

    lpp = velocity("lpp")
    scaled = velocity("scaled_lpp", "gain=2.5")
    assert np.count_nonzero(lpp) > 100  # the knob moved
    np.testing.assert_allclose(scaled, 2.5 * lpp)


def test_broken_entry_points_are_listed_with_why_and_never_used(
    plugin: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    why = {b.name: b.error for b in registry.broken()}
    assert why["kf_ca"] == "name 'kf_ca' is taken by hapticbox"
    assert why["unsure"] == "estimator 'unsure': gives_acceleration must be True or False, got 'maybe'"
    assert why["wrong_type"] == "42 is not an Estimator subclass"
    assert why["missing"].startswith("ModuleNotFoundError: No module named 'hbox_est_nowhere'")
    assert {b.source for b in registry.broken()} == {"hbox-est-demo"}
    assert registry.info("kf_ca").module == "hapticbox.target.estimation.kalman_fast"  # the built-in
    for name in ("unsure", "wrong_type", "missing"):
        assert name not in registry.names()
        with pytest.raises(EstimatorError, match=rf"'{name}' is not a known estimator \({why[name][:20]}"):
            registry.make(name)
    with pytest.raises(
        ParameterError, match=r"estimator.name: 'wrong_type' is not a known estimator \(42 is"
    ):
        ParameterSet.from_toml('[estimator]\nname = "wrong_type"\n')
    assert hbox(["estimators"]) == 0
    out = capsys.readouterr().out
    assert "wrong_type: not usable (42 is not an Estimator subclass)  [from hbox-est-demo]" in out
    assert "kf_ca: not usable (name 'kf_ca' is taken by hapticbox)  [from hbox-est-demo]" in out
