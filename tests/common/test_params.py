"""Parameter sets: field-level validation, immutability, content hash, TOML round trip."""

from __future__ import annotations

import dataclasses
import math
import pickle
from pathlib import Path

import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet, describe, parse_assignments, parse_value
from hypothesis import given
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parents[2]


def test_defaults_are_valid_and_documented() -> None:
    p = ParameterSet.default()
    assert p.loop.rate == 1000.0
    assert p.controller.kp_force == -0.2
    assert p.safety.torque_limit <= 2.74
    rows = describe()
    assert {r[0] for r in rows} >= {
        "environment.inertia",
        "sim.plant.gear_ratio",
        "sim.operator.grasp_stiffness",
        "sim.faults[].kind",
    }
    # every [assumed] figure is a field with a default
    assumed = [r for r in rows if "[assumed]" in r[4]]
    assert len(assumed) >= 15


@pytest.mark.parametrize(
    ("toml", "field", "reason"),
    [
        ("[environment]\nstifness = 1.0", "environment.stifness", "unknown key.*did you mean 'stiffness'"),
        ("[environment]\ninertia = -0.001", "environment.inertia", "negative inertia: must be ≥ 0"),
        ("[environment]\ndamping = nan", "environment.damping", "nan is not finite"),
        ("[safety]\ntorque_limit = inf", "safety.torque_limit", "inf is not finite"),
        (
            "[safety]\ntorque_limit = 5000.0",
            "safety.torque_limit",
            "5000.0 is out of range: must be > 0 and ≤ 1000",
        ),
        ("[device]\nname = 3", "device.name", "3 is not a string"),
        ("[safety]\nwatchdog = 1", "safety.watchdog", "1 is not a boolean"),
        ("[loop]\noverrun_storm = 2.5", "loop.overrun_storm", "2.5 is not an integer"),
        ("[loop]\nrate = true", "loop.rate", "True is not a number"),
        ('[controller]\nmode = "fast"', "controller.mode", "'fast' is not one of impedance"),
        ("[sim.plant]\nsubsteps = 2", "sim.plant.substeps", "integrates below 10 kHz: must be ≥ 10"),
        ('[sim.operator]\nscript = "csv"', "sim.operator.csv", "needs a file path"),
        ('[[sim.faults]]\nkind = "meteor"', r"sim.faults\[0\].kind", "'meteor' is not one of"),
        ("sim = 3", "sim", "expected a table"),
        ("[estimator.settings]\nq = nan", "estimator.settings.q", "not finite"),
        ("[environment\n", "<toml>", "not valid TOML"),
    ],
)
def test_bad_fields_are_rejected_by_name_value_and_rule(toml: str, field: str, reason: str) -> None:
    with pytest.raises(ParameterError, match=f"{field}: .*{reason}") as info:
        ParameterSet.from_toml(toml)
    assert next(f for f, _ in info.value.errors).replace("\\", "") == field.replace("\\", "")


def test_all_errors_are_reported_at_once() -> None:
    with pytest.raises(ParameterError, match=r"environment\.inertia") as info:
        ParameterSet.from_toml("[environment]\ninertia = -1\nbogus = 2\n[safety]\nvelocity_limit = 0")
    fields = sorted(f for f, _ in info.value.errors)
    assert fields == ["environment.bogus", "environment.inertia", "safety.velocity_limit"]


def test_sets_are_immutable() -> None:
    p = ParameterSet.default()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.environment.stiffness = 3.0  # type: ignore[misc]
    q = ParameterSet.from_toml("[estimator.settings]\nq = 2.0")
    with pytest.raises(TypeError):
        q.estimator.settings["q"] = 3.0  # type: ignore[index]


def test_hash_is_the_content_not_the_spelling() -> None:
    a = ParameterSet.from_toml("[environment]\nstiffness = 2\ndamping = 0.5\n")
    b = ParameterSet.from_toml("# same set\n[environment]\ndamping = 0.5\nstiffness = 2.0\n")
    c = ParameterSet.from_toml("[environment]\nstiffness = 2.5\ndamping = 0.5\n")
    assert a.hash == b.hash
    assert a.hash != c.hash
    assert len(a.hash) == 64


def test_toml_round_trip_keeps_the_hash() -> None:
    p = ParameterSet.from_toml(
        'name = "t"\n[estimator]\nname = "lsf"\n[estimator.settings]\nwindow = 8\n'
        '[sim]\nseed = 4\n[[sim.faults]]\nkind = "estop"\nat = 1.0\n'
        '[[sim.faults]]\nkind = "encoder-glitch"\ncounts = -3\n'
    )
    q = ParameterSet.from_toml(p.to_toml())
    assert q.hash == p.hash
    assert q.sim.faults[1].counts == -3
    assert q.estimator.settings["window"] == 8


@given(
    k=st.floats(0, 10000, allow_nan=False),
    b=st.floats(0, 100, allow_nan=False),
    inertia=st.floats(0, 1, allow_nan=False),
)
def test_any_valid_environment_round_trips(k: float, b: float, inertia: float) -> None:
    p = ParameterSet.from_dict({"environment": {"stiffness": k, "damping": b, "inertia": inertia}})
    q = ParameterSet.from_toml(p.to_toml())
    assert q.environment == p.environment
    assert q.hash == p.hash


def test_with_values_revalidates_and_leaves_the_original_untouched() -> None:
    p = ParameterSet.default()
    q = p.with_values({"environment.stiffness": 3.0, "estimator.settings.window": 5})
    assert q.environment.stiffness == 3.0
    assert q.estimator.settings["window"] == 5
    assert p.environment.stiffness == 0.0
    with pytest.raises(ParameterError, match=r"environment\.stiffness: -1\.0 is out of range"):
        p.with_values({"environment.stiffness": -1.0})
    with pytest.raises(ParameterError, match=r"nosuch\.x: no such section 'nosuch'"):
        p.with_values({"nosuch.x": 1})
    assert p.get("environment.stiffness") == 0.0


def test_cli_values_parse_as_toml_scalars() -> None:
    assert parse_value("2") == 2
    assert parse_value("2.5") == 2.5
    assert parse_value("true") is True
    assert parse_value("fast-sweep") == "fast-sweep"
    assert parse_assignments(["a.b=1", "c = x"]) == {"a.b": 1, "c": "x"}
    with pytest.raises(ParameterError, match="oops: expected KEY=VALUE"):
        parse_assignments(["oops"])


def test_load_names_the_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="<file>: cannot read"):
        ParameterSet.load(tmp_path / "none.toml")


SHIPPED = sorted((REPO / "deploy" / "params").glob("*.toml"))


def test_parameter_sets_ship_with_the_repository() -> None:
    assert len(SHIPPED) >= 3


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_parameter_sets_are_valid(path: Path) -> None:
    p = ParameterSet.load(path)
    assert p.name
    assert math.isfinite(p.safety.torque_limit)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_sets_name_a_registered_estimator(path: Path) -> None:
    from hapticbox.target.estimation import registry

    p = ParameterSet.load(path)
    registry.make(p.estimator.name, settings=p.estimator.settings)


def test_a_parameter_error_crosses_processes_with_its_fields() -> None:
    err = ParameterError([("environment.kind", "'wall' is refused"), ("safety.torque_limit", "must be > 0")])
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is ParameterError
    assert back.errors == err.errors
    assert str(back) == str(err)


def test_a_deeply_nested_toml_is_refused_not_a_traceback() -> None:
    with pytest.raises(ParameterError, match="<toml>: not a parameter set: nested too deeply"):
        ParameterSet.from_toml("name = " + "[" * 2000 + "]" * 2000)
