"""``hbox identify``: the --sim path end to end, and a plain refusal for the path not built yet."""

from __future__ import annotations

import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main


def test_without_sim_it_says_what_is_missing(tmp_path, capsys) -> None:
    rc = main(["identify", "box1", "-o", str(tmp_path / "p.toml")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "needs a target-side excitation mode, which is not built yet" in err
    assert not (tmp_path / "p.toml").exists()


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
