"""hbox-target's parameter options: ``--params FILE`` and ``--set KEY=VALUE``, as in hbox."""

from __future__ import annotations

from pathlib import Path

import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.target.daemon import _initial_set, build_parser

REPO = Path(__file__).resolve().parents[2]
SET = REPO / "deploy" / "params" / "thesis-disk-impedance.toml"


def _set(*argv: str) -> ParameterSet:
    return _initial_set(build_parser().parse_args(list(argv)))


def test_params_file_then_field_overrides() -> None:
    assert _set().hash == ParameterSet.default().hash
    assert _set("--params", str(SET)).hash == ParameterSet.load(SET).hash
    pset = _set("--params", str(SET), "--set", "environment.stiffness=3", "--set", "loop.rate=2000")
    assert (pset.environment.stiffness, pset.loop.rate) == (3.0, 2000.0)
    assert pset.name == ParameterSet.load(SET).name


def test_a_bad_override_names_the_field() -> None:
    with pytest.raises(ParameterError, match="environment.stiffness"):
        _set("--set", "environment.stiffness=-2")


def test_the_old_set_file_spelling_still_loads_with_a_note(capsys: pytest.CaptureFixture[str]) -> None:
    pset = _set("--set", str(SET), "--set", "environment.damping=0.5")
    assert pset.name == ParameterSet.load(SET).name
    assert pset.environment.damping == 0.5
    assert f"--set FILE is deprecated: use --params {SET}" in capsys.readouterr().err


def test_a_file_under_both_spellings_is_refused() -> None:
    with pytest.raises(ParameterError, match=r"--set: .* is not KEY=VALUE \(the set file is --params FILE\)"):
        _set("--params", str(SET), "--set", str(SET))
