"""The device registry: built-in backends, ``NAME[:ARG]``, settings, and a third-party backend
installed through the ``hapticbox.devices`` entry-point group (a real distribution on sys.path,
found by importlib.metadata, built in a spawned loop process)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main as hbox
from hapticbox.target.device import conformance, registry
from hapticbox.target.device.sim import SimDevice
from hapticbox.target.loop.loop import Loop
from hapticbox.target.loop.process import LoopProcess
from hbox_plugins import fixture

PLUGIN = textwrap.dedent(
    '''
    """A third-party backend: the simulator with a gearbox of its own (a setting)."""
    from hapticbox.common.settings import Setting
    from hapticbox.target.device.registry import Backend
    from hapticbox.target.device.sim import SimDevice


    class GearedSim(SimDevice):
        """The simulator, with the torque per volt scaled by a setting."""


    def make(config):
        dev = GearedSim(config.pset.sim, period=config.period)
        dev.torque_per_volt *= float(config.settings["scale"])
        dev.port = config.arg
        return dev


    BACKEND = Backend(
        "geared",
        "the simulator behind another gearbox (a test plug-in)",
        make,
        arg="NAME: any label",
        settings=(Setting("scale", "float", 2.0, "1", "torque per volt scale", minimum=0.0,
                          exclusive_minimum=True, maximum=10.0),),
    )
    NOT_A_BACKEND = 42
    '''
)


ENTRY_POINTS = {
    "geared": "hbox_plugin_demo:BACKEND",
    "broken": "hbox_plugin_demo:NOT_A_BACKEND",
    "missing": "hbox_plugin_nowhere:BACKEND",
}
plugin = fixture("hbox-plugin-demo", "hbox_plugin_demo", PLUGIN, registry.PLUGINS, ENTRY_POINTS)


def test_builtin_backends_and_the_error_for_an_unknown_one() -> None:
    assert "sim" in registry.backends()
    assert registry.parse("sim") == ("sim", "")
    with pytest.raises(
        ParameterError, match=r"--device: 'nope' is not an installed device backend: known are sim"
    ):
        registry.parse("nope:/dev/x")
    pset = ParameterSet.default().with_values({"device.name": "nope"})
    with pytest.raises(ParameterError, match="device.name: 'nope' is not an installed"):
        registry.create(pset)


def test_the_sim_backend_takes_no_arg_and_no_settings() -> None:
    pset = ParameterSet.from_toml('[device]\nname = "sim"\narg = "x"\n[device.settings]\nbaud = 9600\n')
    with pytest.raises(ParameterError) as e:
        registry.create(pset)
    fields = [f for f, _ in e.value.errors]
    assert fields == ["device.arg", "device.settings.baud"]  # both at once
    assert "takes no argument" in e.value.errors[0][1]
    assert "settings are none" in e.value.errors[1][1]
    dev = registry.create(ParameterSet.default())
    assert isinstance(dev, SimDevice)
    assert dev.backend == "sim"
    assert dev.info().simulated


def test_a_third_party_backend_from_an_entry_point(plugin: Path, capsys: pytest.CaptureFixture[str]) -> None:
    b = registry.get("geared")
    assert b.source == "hbox-plugin-demo"
    broken = {x.name: x.error for x in registry.broken()}
    assert "not a hapticbox Backend" in broken["broken"]
    assert "ModuleNotFoundError" in broken["missing"]
    with pytest.raises(ParameterError, match=r"'broken' is not an installed device backend \(TypeError"):
        registry.get("broken")

    assert hbox(["devices"]) == 0
    out = capsys.readouterr().out
    assert (
        "geared:NAME: the simulator behind another gearbox (a test plug-in)  [from hbox-plugin-demo]" in out
    )
    assert "scale = 2  (float; a finite number > 0 and <= 10)" in out
    assert "broken: not usable (TypeError" in out

    base = ParameterSet.default().with_values({"device.name": "geared", "device.arg": "left"})
    dev = registry.create(base.with_values({"device.settings.scale": 3.0}))
    assert dev.backend == "geared"
    assert dev.torque_per_volt == pytest.approx(3.0 * SimDevice().torque_per_volt)
    with pytest.raises(
        ParameterError,
        match=r"device.settings.scale: 0 is out of range: must be a finite number > 0 and <= 10",
    ):
        registry.create(base.with_values({"device.settings.scale": 0}))

    def make() -> SimDevice:
        d = registry.create(base)
        d.open()
        assert isinstance(d, SimDevice)
        return d

    assert conformance.check(make, lambda d, line, on: d.inject(line, on)).passed  # type: ignore[attr-defined]


def test_a_third_party_backend_is_built_in_the_loop_process(plugin: Path) -> None:
    pset = ParameterSet.default().with_values(
        {
            "device.name": "geared",
            "device.arg": "left",
            "device.settings.scale": 0.5,
            "safety.torque_limit": 1.0,
        }
    )
    lp = LoopProcess(pset, realtime=False)
    try:
        lp.start()
        assert lp.device_info is not None
        assert lp.device_info.backend == "geared"
        assert lp.device_info.torque_per_volt == pytest.approx(0.5 * SimDevice().torque_per_volt)
    finally:
        lp.close()


def test_a_device_that_cannot_be_built_fails_the_start_with_its_field() -> None:
    pset = ParameterSet.default().with_values({"device.name": "sim", "device.arg": "oops"})
    lp = LoopProcess(pset, realtime=False)
    with pytest.raises(ParameterError, match="device.arg: 'oops': the 'sim' backend takes no argument"):
        lp.start()


def test_the_torque_limit_is_the_devices_not_the_haptic_boxs() -> None:
    dev = SimDevice()
    ok = ParameterSet.default().with_values({"safety.torque_limit": 2.7})
    Loop(dev, ok)
    too_much = ParameterSet.default().with_values({"safety.torque_limit": 2.8})
    with pytest.raises(
        ParameterError,
        match=r"safety.torque_limit: 2.8 N·m is more than the sim device can apply: ≤ 2.73789 N·m",
    ):
        Loop(dev, too_much)
    # a plant with a stronger motor can apply more, and the limit follows it
    strong = too_much.with_values({"sim.plant.torque_constant": 0.12})
    Loop(SimDevice(strong.sim), strong)


def test_a_deploy_may_not_change_the_device() -> None:
    pset = ParameterSet.default()
    loop = Loop(SimDevice(pset.sim), pset)
    with pytest.raises(ParameterError, match="device: the device is fixed for the life of the target"):
        loop.deploy(pset.with_values({"device.arg": "x"}), 2)
    loop.deploy(pset.with_values({"sim.operator.script": "hold"}), 2)  # the simulator's operator may change


def test_hbox_target_refuses_an_unknown_device(capsys: pytest.CaptureFixture[str]) -> None:
    from hapticbox.target.daemon import main as target

    assert target(["--device", "nope"]) == 2
    assert "--device: 'nope' is not an installed device backend: known are sim" in capsys.readouterr().err
    assert target(["--device", "sim:COM3"]) == 2
    assert "device.arg: 'COM3': the 'sim' backend takes no argument" in capsys.readouterr().err
