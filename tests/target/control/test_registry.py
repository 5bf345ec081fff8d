"""The mode registry: a new mode is one class and one registry line, and every command knows it.

A toy mode (a pure spring with its own gain, ``[controller.settings] k``) is
added twice: with :func:`registry.register` (as a built-in would be) and
through the ``hapticbox.modes`` entry-point group (a real distribution on
sys.path, found by importlib.metadata, also in a spawned loop process).
Validation, the sequential loop, ``hbox zwidth`` / ``hbox stability`` and
their help all take it from the registry; the batch loop has no version of
it, so the batch commands refuse it by name.
"""

from __future__ import annotations

import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError, RegistryError
from hapticbox.common.params import ParameterSet
from hapticbox.common.settings import Setting
from hapticbox.common.telemetry import MODE_CODES
from hapticbox.host.cli.main import main as hbox
from hapticbox.target.control import environment, modes, registry
from hapticbox.target.estimation.base import Estimate
from hapticbox.target.loop.process import LoopProcess
from hapticbox.target.loop.telemetry import INDEX
from hbox_plugins import fixture

from .conftest import make_loop


class Toy(modes.Controller):
    """τ_knob = −k_toy·θ̂: a spring of its own stiffness, ignoring the environment."""

    name = "toy"
    description = "a test mode: a spring of stiffness k, N·m/rad"
    code = 40
    settings: ClassVar[tuple[Setting, ...]] = (
        Setting("k", "float", 1.0, "N·m/rad", "the spring", minimum=0.0, maximum=10.0),
    )

    def __init__(self, env: environment.Environment, period: float, k: float) -> None:
        super().__init__(env, period)
        self.k = k

    def update(self, est: Estimate, tau_meas: float) -> float:
        self.tau_ref = self.k * est.position
        return -self.tau_ref


@pytest.fixture
def toy() -> Iterator[type[Toy]]:
    registry.register(Toy)  # the one registry line
    yield Toy
    registry.unregister("toy")


def test_the_built_ins_declare_their_names_codes_and_capabilities() -> None:
    found = registry.modes_by_name()
    assert list(found)[:3] == ["impedance", "impedance-ff", "admittance"]
    assert {n: found[n].code for n in MODE_CODES} == dict(MODE_CODES)
    assert registry.batch_names()[:3] == ("impedance", "impedance-ff", "admittance")
    assert not modes.Admittance.uses_acceleration
    assert modes.OpenLoopImpedance.uses_acceleration
    with pytest.raises(TypeError, match="abstract"):
        modes.Controller(environment.Environment("disk", 0.0, 0.0, 1.0, 0.0), 1e-3)  # type: ignore[abstract]


def test_register_refuses_an_incomplete_or_clashing_mode(toy: type[Toy]) -> None:
    with pytest.raises(RegistryError, match="name 'toy' is taken"):
        registry.register(type("Again", (Toy,), {}))
    with pytest.raises(RegistryError, match="code 40 is taken by mode 'toy'"):
        registry.register(type("Other", (Toy,), {"name": "other"}))
    with pytest.raises(RegistryError, match="code 1 is taken by mode 'impedance-ff'"):
        registry.register(type("Other", (Toy,), {"name": "other", "code": 1}))
    with pytest.raises(RegistryError, match="does not implement update"):
        registry.register(type("Half", (modes.Controller,), {"name": "half", "description": "x", "code": 41}))
    assert "other" not in registry.names()
    assert "half" not in registry.names()


def test_validation_takes_the_mode_and_its_settings_from_the_registry(toy: type[Toy]) -> None:
    with pytest.raises(
        ParameterError, match=r"controller.mode: 'nope' is not allowed: must be one of 'impedance', "
    ):
        ParameterSet.from_toml('[controller]\nmode = "nope"\n')
    pset = ParameterSet.from_toml('[controller]\nmode = "toy"\n[controller.settings]\nk = 3\n')
    assert pset.controller.mode == "toy"
    assert dict(pset.controller.settings) == {"k": 3}
    assert ParameterSet.from_toml(pset.to_toml()).hash == pset.hash
    with pytest.raises(ParameterError) as e:
        ParameterSet.from_toml('[controller]\nmode = "toy"\n[controller.settings]\nk = 11\nkd = 1\n')
    assert e.value.errors == [
        ("controller.settings.kd", "1 is not a setting of mode 'toy': settings are k"),
        ("controller.settings.k", "11 is out of range: must be a finite number >= 0 and <= 10"),
    ]
    with pytest.raises(ParameterError, match="controller.settings.k: 1 is not a setting of mode 'impedance'"):
        ParameterSet.from_toml("[controller.settings]\nk = 1\n")
    registry.unregister("toy")
    with pytest.raises(ParameterError, match="controller.mode: 'toy' is not allowed: must be one of"):
        ParameterSet.from_toml('[controller]\nmode = "toy"\n')
    registry.register(Toy)


def test_the_sequential_loop_runs_the_new_mode(toy: type[Toy]) -> None:
    loop = make_loop(
        {
            "controller.mode": "toy",
            "controller.settings.k": 2.0,
            "sim.operator.script": "csv",
            "sim.operator.rows": {"t": [0.0, 1000.0], "theta": [0.3, 0.3]},
            "sim.operator.grasp_stiffness": 20.0,
        }
    )
    loop.start()
    loop.run(ticks=1500)
    rows = loop.ring.latest(200)
    assert set(rows[:, INDEX["mode"]]) == {40.0}
    position = rows[:, INDEX["position"]]
    assert np.all(position > 0.05)  # the hand pushed the knob into the spring
    np.testing.assert_allclose(rows[:, INDEX["tau_cmd"]], -2.0 * position)


def test_the_batch_commands_refuse_it_by_name_and_their_help_says_so(
    toy: type[Toy], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert hbox(["zwidth", "--mode", "toy", "--grid", "b=0:1:2", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--mode: 'toy' has no batch-loop version (the batch loop runs impedance, " in err
    assert not list(tmp_path.iterdir())  # refused before anything ran
    for command in ("zwidth", "stability"):
        with pytest.raises(SystemExit):
            hbox([command, "--help"])
        out = " ".join(capsys.readouterr().out.split()).replace("- ", "-")  # argparse wraps at a hyphen
        assert (
            "impedance, impedance-ff, admittance (no batch-loop version, so not here: excitation, "
            "teleop-position-position, teleop-position-force, toy)" in out
        )


# --------------------------------------------------------------------------- entry points
PLUGIN = textwrap.dedent(
    '''
    """A third-party mode: a damper of its own gain."""
    from hapticbox.common.settings import Setting
    from hapticbox.target.control.modes import Controller


    class Damper(Controller):
        name = "damper"
        description = "a plug-in mode: tau_knob = -b*omega"
        code = 41
        settings = (Setting("b", "float", 0.1, "N·m·s/rad", "the damper", minimum=0.0, maximum=5.0),)

        def __init__(self, env, period, b):
            super().__init__(env, period)
            self.b = b

        def update(self, est, tau_meas):
            self.tau_ref = self.b * est.velocity
            return -self.tau_ref


    class Reserved(Damper):
        name = "reserved"
        code = 3


    NOT_A_MODE = 42
    '''
)


ENTRY_POINTS = {
    "damper": "hbox_mode_demo:Damper",
    "reserved": "hbox_mode_demo:Reserved",
    "broken": "hbox_mode_demo:NOT_A_MODE",
    "missing": "hbox_mode_nowhere:Mode",
}
plugin = fixture("hbox-mode-demo", "hbox_mode_demo", PLUGIN, registry.PLUGINS, ENTRY_POINTS)


def test_a_mode_from_an_entry_point(plugin: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "damper" in registry.names()
    assert registry.source("damper") == "hbox-mode-demo"
    why = {b.name: b.error for b in registry.broken()}
    assert "code 3 is reserved for hapticbox: use 16 or more" in why["reserved"]
    assert "is not a Controller subclass" in why["broken"]
    assert "ModuleNotFoundError" in why["missing"]
    with pytest.raises(
        ParameterError, match=r"'broken' is not allowed: must be one of 'impedance', .*'damper' \(42 is not"
    ):
        registry.get("broken")
    pset = ParameterSet.from_toml('[controller]\nmode = "damper"\n[controller.settings]\nb = 0.5\n')
    loop = make_loop(
        {"controller.mode": "damper", "controller.settings.b": 0.5, "sim.operator.script": "fast-sweep"}
    )
    loop.start()
    loop.run(ticks=500)
    rows = loop.ring.latest(100)
    assert set(rows[:, INDEX["mode"]]) == {41.0}
    np.testing.assert_allclose(rows[:, INDEX["tau_cmd"]], -0.5 * rows[:, INDEX["velocity"]])
    assert pset.controller.settings["b"] == 0.5
    with pytest.raises(SystemExit):
        hbox(["zwidth", "--help"])
    help_text = " ".join(capsys.readouterr().out.split()).replace("- ", "-")  # argparse wraps at a hyphen
    assert "so not here: excitation, teleop-position-position, teleop-position-force, damper" in help_text


def test_a_mode_from_an_entry_point_runs_in_the_loop_process(plugin: Path) -> None:
    pset = ParameterSet.from_toml('[controller]\nmode = "damper"\n[controller.settings]\nb = 0.5\n')
    lp = LoopProcess(pset, realtime=False)
    try:
        lp.start()
        # the child validates the set again and builds the mode: it found the entry point too
        lp.deploy(ParameterSet.from_toml(pset.to_toml().replace("b = 0.5", "b = 1.5")), 2)
    finally:
        lp.close()
