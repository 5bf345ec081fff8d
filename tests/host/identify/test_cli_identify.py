"""``hbox identify``: the --sim path end to end, and what the target path refuses before it
connects (the target path itself: test_remote.py)."""

from __future__ import annotations

import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main


def test_params_belong_to_sim_and_an_id_does_not(tmp_path, capsys) -> None:
    out = tmp_path / "p.toml"
    rc = main(["identify", "box1", "--params", "x.toml", "-o", str(out)])
    assert rc == 2
    assert "--params is for --sim: a target's plays start from its active set" in capsys.readouterr().err
    rc = main(["identify", "box1", "--sim", "-o", str(out)])
    assert rc == 2
    assert "--sim identifies the set's simulated plant: give no ID with it" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_sim_writes_fragment_report_and_png(tmp_path, capsys) -> None:
    out = tmp_path / "plant.toml"
    rep = tmp_path / "report.md"
    rc = main(
        [
            "identify",
            "--sim",
            "--set",
            "sim.plant.viscous_friction=0.0025",
            "--set",
            "sim.seed=5",
            "-o",
            str(out),
            "--report",
            str(rep),
        ]
    )
    assert rc == 0
    captured = capsys.readouterr()
    assert "identify: free play" in captured.err
    assert "identify: held play" in captured.err
    assert "J = " in captured.out
    pset = ParameterSet.from_toml(out.read_text())
    assert pset.sim.plant.viscous_friction == pytest.approx(0.0025, rel=0.05)
    text = rep.read_text()
    assert "simulator's truth" in text
    assert "report.png" in text
    assert (tmp_path / "report.png").read_bytes()[:4] == b"\x89PNG"
