"""``hbox params --describe``: every field of a parameter set, offline, as text or JSON."""

from __future__ import annotations

import json

import pytest
import zenoh
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet, fields_info
from hapticbox.host.cli.main import main


@pytest.fixture(autouse=True)
def _no_network(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object, **kwargs: object) -> None:
        pytest.fail("--describe must not open a zenoh session")

    monkeypatch.setattr(zenoh, "open", refuse)


def _leaves(d: dict[str, object], path: str = "") -> set[str]:
    out: set[str] = set()
    for k, v in d.items():
        if isinstance(v, dict) and not k.endswith("settings"):
            out |= _leaves(v, f"{path}{k}.")
        else:
            out.add(f"{path}{k}")
    return out


def test_every_field_of_the_default_set_is_described(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["params", "--describe", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    described = {r["path"] for r in rows}
    import tomllib

    default = tomllib.loads(ParameterSet.default().to_toml())
    # every key a set writes is described (arrays of tables as NAME[].FIELD)
    missing = {p for p in _leaves(default) if p not in described and not p.startswith("sim.faults")}
    assert missing == set()
    by = {r["path"]: r for r in rows}
    assert by["loop.rate"] == {
        "path": "loop.rate",
        "kind": "float",
        "default": "1000.0",
        "unit": "Hz",
        "rule": by["loop.rate"]["rule"],
        "source": by["loop.rate"]["source"],
        "meaning": by["loop.rate"]["meaning"],
    }
    assert ">= 50" in by["loop.rate"]["rule"]
    assert by["safety.watchdog"]["kind"] == "bool"
    assert by["sim.operator.rows.t"]["kind"] == "array of float"
    assert by["estimator.settings"]["kind"] == "table"
    assert "sim.faults[].kind" in by


def test_the_text_lists_type_default_unit_and_rule(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["params", "--describe"]) == 0
    out = capsys.readouterr().out
    assert "[environment]" in out
    assert "  environment.stiffness (float) = 0.0 N·m/rad: a finite number >= 0 and <= 10000" in out
    assert len([line for line in out.splitlines() if line.startswith("  ")]) == len(fields_info())


def test_the_rules_described_are_the_rules_enforced() -> None:
    """Spot check: a value just outside the described range is refused, just inside accepted."""
    by = {f.path: f for f in fields_info()}
    assert by["environment.stiffness"].rule.endswith("<= 10000")
    ParameterSet.default().with_values({"environment.stiffness": 10000.0})
    with pytest.raises(ParameterError, match="environment.stiffness"):
        ParameterSet.default().with_values({"environment.stiffness": 10000.5})
