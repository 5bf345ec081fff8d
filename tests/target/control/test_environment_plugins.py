"""Environment kinds from the ``hapticbox.environments`` entry-point group (a real distribution
on sys.path).

The plug-in is a pure spring (k from ``environment.stiffness`` about ``rest_angle``, no inertia
or damping, whatever the set's other fields say); every consumer sees it: the table, a
parameter set's validation, ``hbox params --describe``, the sequential loop (τ_ref = k·(θ̂ − θ₀)
tick by tick) and a spawned loop process (it validates the set again). A broken entry point (an
import error, an object of the wrong type, a name taken by a built-in) is listed with why and
never used.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ENVIRONMENTS, EnvironmentParams, ParameterSet
from hapticbox.host.cli.main import main as hbox
from hapticbox.target.control import environment
from hapticbox.target.loop.process import LoopProcess
from hapticbox.target.loop.telemetry import INDEX
from hbox_plugins import fixture

from .conftest import make_loop

PLUGIN = textwrap.dedent(
    '''
    """A third-party environment: a spring alone (the set's inertia and damping ignored)."""
    from hapticbox.target.control.environment import Environment, Kind

    SPRING = Kind(
        "spring",
        "a spring k about rest_angle, nothing else",
        lambda p: Environment("spring", 0.0, 0.0, p.stiffness, p.rest_angle),
    )
    TAKEN = Kind("wall", "a second wall", SPRING.build)
    NOT_A_KIND = 42
    '''
)

ENTRY_POINTS = {
    "spring": "hbox_env_demo:SPRING",
    "wall": "hbox_env_demo:TAKEN",
    "wrong-type": "hbox_env_demo:NOT_A_KIND",
    "missing": "hbox_env_nowhere:KIND",
}

#: a spring set: the hand pushes the knob to 0.3 rad and holds it there; inertia and damping
#: given, so a spring that rendered them would differ
SPRING_SET = {
    "environment.kind": "spring",
    "environment.stiffness": 2.0,
    "environment.inertia": 0.002,
    "environment.damping": 0.5,
    "sim.operator.script": "csv",
    "sim.operator.rows": {"t": [0.0, 1000.0], "theta": [0.3, 0.3]},
    "sim.operator.grasp_stiffness": 20.0,
}


plugin = fixture("hbox-env-demo", "hbox_env_demo", PLUGIN, environment.KINDS, ENTRY_POINTS)


def test_without_the_distribution_the_name_is_refused() -> None:
    assert "spring" not in ENVIRONMENTS
    with pytest.raises(ParameterError, match=r"environment.kind: 'spring' is not allowed: must be one of"):
        ParameterSet.from_toml('[environment]\nkind = "spring"\n')


def test_the_plugin_is_in_validation_the_listing_and_the_loop(
    plugin: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert environment.kind_names() == ("disk", "rack", "wall", "spring")
    assert environment.KINDS.source("spring") == "hbox-env-demo"
    assert "spring" in ENVIRONMENTS
    assert hbox(["params", "--describe"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "environment.kind (str)" in x)
    assert "one of 'disk', 'rack', 'wall', 'spring'." in line

    loop = make_loop(SPRING_SET)
    loop.start()
    loop.run(ticks=1500)
    rows = loop.ring.latest(200)
    position = rows[:, INDEX["position"]]
    assert np.all(position > 0.05)  # the hand pushed the knob into the spring
    np.testing.assert_allclose(rows[:, INDEX["tau_ref"]], 2.0 * position)  # k·θ̂: no I, no b


def test_the_plugin_is_found_in_the_loop_process(plugin: Path) -> None:
    pset = ParameterSet.default().with_values(
        {**SPRING_SET, "loop.overrun_storm": 10000, "safety.heartbeat_timeout": 2.0}
    )
    lp = LoopProcess(pset, realtime=False)
    try:
        lp.start()
        # the child validates the set again and builds the environment: it found the entry point too
        lp.deploy(pset.with_values({"environment.stiffness": 3.0}), 2)
    finally:
        lp.close()


def test_broken_entry_points_are_listed_with_why_and_never_used(plugin: Path) -> None:
    why = {b.name: b.error for b in environment.broken()}
    assert why["wall"] == "name 'wall' is taken by hapticbox"
    assert why["wrong-type"] == "42 is not an environment Kind"
    assert why["missing"].startswith("ModuleNotFoundError: No module named 'hbox_env_nowhere'")
    wall = environment.from_params(ParameterSet.from_toml('[environment]\nkind = "wall"\n').environment)
    assert (wall.kind, wall.linear) == ("wall", False)  # the built-in
    for name in ("wrong-type", "missing"):
        assert name not in ENVIRONMENTS
        with pytest.raises(ParameterError, match=rf"environment.kind: '{name}' is not allowed"):
            ParameterSet.from_toml(f'[environment]\nkind = "{name}"\n')
    bad = EnvironmentParams(kind="wrong-type")  # built by hand: not validated
    with pytest.raises(
        ParameterError, match=r"'wrong-type' is not allowed: must be one of .*\(42 is not an env"
    ):
        environment.from_params(bad)
