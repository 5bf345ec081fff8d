"""``hbox demo``: the whole system on the simulated device, end to end."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main
from hapticbox.host.demo import DEMO_SETS, demo_set, describe_faults, run_demo, thesis_set
from hapticbox.host.recording import load
from hapticbox.target.safety.layer import Fault, SafetyState

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("mode", list(DEMO_SETS))
def test_demo_sets_are_the_shipped_thesis_sets(mode: str) -> None:
    shipped = ParameterSet.load(REPO / "deploy" / "params" / DEMO_SETS[mode])
    assert thesis_set(mode).hash == shipped.hash
    assert demo_set(mode).sim.operator.script == "demo"


def test_demo_runs_records_plots_and_summarises(tmp_path: Path) -> None:
    log = io.StringIO()
    result = run_demo("impedance", 3.0, tmp_path, open_browser=False, log=log)
    assert result.samples > 2500  # 1 kHz for 3 s, every tick recorded
    assert result.lost == 0
    assert result.faults == []
    assert {p.name for p in result.plots} == {
        "demo-motion.png",
        "demo-torque.png",
        "demo-safety.png",
        "demo-timing.png",
    }
    assert all(p.stat().st_size > 10_000 for p in result.plots)
    rec = load(result.recording)
    assert rec.attrs["params_name"] == "thesis-disk-impedance"
    assert (abs(rec.channels["tau_out"]) > 0.05).any()  # the operator moved it: torque rendered
    assert "torque at the knob" in result.summary
    assert "deadline misses" in result.summary
    assert "deployed thesis-disk-impedance" in log.getvalue()


def test_faults_are_described_with_their_reason_and_time() -> None:
    S, F = SafetyState, Fault
    states = [S.IDLE, S.RUNNING, S.RUNNING, S.FAULT, S.FAULT, S.IDLE, S.RUNNING, S.ESTOP, S.FAULT, S.FAULT]
    codes = [F.NONE, F.NONE, F.NONE, F.OVERRUN, F.OVERRUN, F.NONE, F.NONE, F.ESTOP_COMMAND, 99, 99]
    channels = {
        "t": np.arange(len(states)) * 0.25,
        "safety_state": np.array(states, dtype=np.float64),
        "fault": np.array(codes, dtype=np.float64),
    }
    assert describe_faults(channels) == [
        "fault (overrun storm) at 0.75 s",
        "estop (e-stop command) at 1.75 s",
        "fault (fault code 99) at 2.00 s",
    ]
    quiet = {k: v[:3] for k, v in channels.items()}
    assert describe_faults(quiet) == []


def test_demo_refuses_bad_flags(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["demo", "--seconds", "0", "--no-browser", "-o", str(tmp_path)]) == 2
    assert "--seconds 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["demo", "--mode", "teleport"])
