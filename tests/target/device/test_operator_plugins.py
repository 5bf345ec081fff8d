"""Operator scripts from the ``hapticbox.operators`` entry-point group (a real distribution on
sys.path).

The plug-in holds the knob at a fixed angle set by its script; every consumer sees it: the
table, a parameter set's validation, ``hbox params --describe``, ``hbox trace --help`` and
``hbox trace --profile`` (the knob ends where the script holds it). A broken entry point (an
import error, an object of the wrong type, a name taken by a built-in) is listed with why and
never used.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
from hapticbox.common import trace as trace_format
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import OPERATOR_SCRIPTS, ParameterSet
from hapticbox.host.cli.main import main as hbox
from hapticbox.target.device import operator
from hbox_plugins import fixture

#: where the plug-in's hand holds the knob, rad
HELD = 0.4

PLUGIN = textwrap.dedent(
    f'''
    """A third-party operator script: turn the knob to {HELD} rad over 0.2 s, then hold it."""
    from hapticbox.target.device.operator import Script


    def _at(t):
        if t < 0.2:
            return {HELD} * t / 0.2, {HELD} / 0.2, True
        return {HELD}, 0.0, True


    TURN_AND_HOLD = Script("turn-and-hold", "turn to {HELD} rad in 0.2 s and hold", lambda rows: _at)
    TAKEN = Script("hold", "a second hold", lambda rows: _at)
    NOT_A_SCRIPT = 42
    '''
)

ENTRY_POINTS = {
    "turn-and-hold": "hbox_op_demo:TURN_AND_HOLD",
    "hold": "hbox_op_demo:TAKEN",
    "wrong-type": "hbox_op_demo:NOT_A_SCRIPT",
    "missing": "hbox_op_nowhere:SCRIPT",
}


plugin = fixture("hbox-op-demo", "hbox_op_demo", PLUGIN, operator.SCRIPTS, ENTRY_POINTS)


def test_without_the_distribution_the_name_is_refused() -> None:
    assert "turn-and-hold" not in OPERATOR_SCRIPTS
    with pytest.raises(
        ParameterError, match=r"sim.operator.script: 'turn-and-hold' is not allowed: must be one"
    ):
        ParameterSet.from_toml('[sim.operator]\nscript = "turn-and-hold"\n')


def test_the_plugin_is_in_validation_the_listings_and_hbox_trace(
    plugin: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert operator.script_names()[-1] == "turn-and-hold"  # after the built-ins
    assert operator.SCRIPTS.source("turn-and-hold") == "hbox-op-demo"
    assert "turn-and-hold" in OPERATOR_SCRIPTS
    pset = ParameterSet.from_toml('[sim.operator]\nscript = "turn-and-hold"\n')
    assert pset.sim.operator.script == "turn-and-hold"
    assert operator.OperatorScript("turn-and-hold", scale=0.5)(1.0) == (0.5 * HELD, 0.0, True)

    assert hbox(["params", "--describe"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "sim.operator.script (str)" in x)
    assert "'csv', 'turn-and-hold'." in line
    with pytest.raises(SystemExit):
        hbox(["trace", "--help"])
    assert "turn-and-hold" in capsys.readouterr().out

    out = tmp_path / "trace.csv"
    assert hbox(["trace", "--profile", "turn-and-hold", "--seconds", "1.5", "-o", str(out)]) == 0
    theta = trace_format.read(out).theta_true
    assert theta is not None
    assert abs(theta[0]) < 0.01
    assert theta[-1] == pytest.approx(HELD, abs=0.05)  # the plug-in's hand turned the knob and holds it


def test_broken_entry_points_are_listed_with_why_and_never_used(plugin: Path) -> None:
    why = {b.name: b.error for b in operator.broken()}
    assert why["hold"] == "name 'hold' is taken by hapticbox"
    assert why["wrong-type"] == "42 is not an operator Script"
    assert why["missing"].startswith("ModuleNotFoundError: No module named 'hbox_op_nowhere'")
    assert operator.OperatorScript("hold")(1.0) == (0.0, 0.0, True)  # the built-in
    for name in ("wrong-type", "missing"):
        assert name not in OPERATOR_SCRIPTS
        with pytest.raises(
            ParameterError, match=rf"'{name}' is not allowed: must be one of .*\({why[name][:20]}"
        ):
            operator.OperatorScript(name)
    with pytest.raises(ParameterError, match=r"sim.operator.script: 'wrong-type' is not allowed"):
        ParameterSet.from_toml('[sim.operator]\nscript = "wrong-type"\n')
