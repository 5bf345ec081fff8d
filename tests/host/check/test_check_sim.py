"""``hbox check`` on the simulated Haptic Box: a good device passes, and every wiring fault the
simulator can inject (sign flips through ``[sim.plant]``, a stuck encoder, a disconnected
transducer) is named, with the setting to flip where there is one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np
import pytest
from hapticbox.common.messages import Event, TelemetryBatch
from hapticbox.common.params import ParameterSet
from hapticbox.host.check.session import Check, Prompter
from hapticbox.host.rig import Rig

from .conftest import MAX_MISSES, check_sim, rows, shared_set


def test_the_default_simulator_passes_every_step_it_can_check() -> None:
    report, pset, after = check_sim()
    got = rows(report)
    assert not report.failed, got
    assert got["direction"][0] == "PASS"
    assert got["counts/rev"][0] == "PASS"
    assert got["transducer"][0] == "PASS"
    assert got["loop timing"][0] == "PASS"
    assert got["e-stop line"][0] == got["amp-fault line"][0] == "SKIP"
    assert got["device watchdog"] == ("SKIP", "—", "not applicable (no device watchdog)")
    assert "14222.2 counts/rev" in got["counts/rev"][1]
    assert after.hash == pset.hash  # the set in force before the check is deployed back


@pytest.mark.parametrize(
    ("data", "row", "named"),
    [
        ({"sim": {"plant": {"amplifier_sign": -1}}}, "direction", "amplifier sign is swapped"),
        ({"sim": {"plant": {"encoder_sign": -1}}}, "direction", "encoder direction is swapped"),
        ({"sim": {"faults": [{"kind": "stuck-encoder", "at": 0.0}]}}, "direction", "stuck encoder"),
        ({"sim": {"faults": [{"kind": "transducer-disconnect", "at": 0.0}]}}, "transducer", "disconnected"),
    ],
    ids=["amplifier_sign", "encoder_sign", "stuck-encoder", "transducer-disconnect"],
)
def test_each_wiring_fault_is_named(data: dict[str, Any], row: str, named: str) -> None:
    report, pset, after = check_sim(data)
    got = rows(report)
    assert report.failed
    assert got[row][0] == "FAIL"
    assert named in got[row][2]
    if "plant" in data["sim"]:  # a sign flip names the setting to flip, and only that one
        (setting,) = data["sim"]["plant"]
        assert f"flip sim.plant.{setting}" in got["direction"][2]
        other = "encoder_sign" if setting == "amplifier_sign" else "amplifier_sign"
        assert other not in got["direction"][2]
        assert "Δcount -" in got["direction"][1]
    failed = {step for step, (result, _, _) in got.items() if result == "FAIL"}
    if named == "disconnected":
        assert failed == {"transducer"}
    if named == "encoder direction is swapped":
        assert failed == {"direction"}  # the held transducer is fine: that is how it is told apart
    assert after.hash == pset.hash


def test_without_a_transducer_a_sign_flip_names_both_settings() -> None:
    report, _, _ = check_sim({"sim": {"plant": {"amplifier_sign": -1}}}, transducer=False)
    got = rows(report)
    assert got["direction"][0] == "FAIL"
    assert "flip sim.plant.amplifier_sign, or flip sim.plant.encoder_sign" in got["direction"][2]
    assert got["transducer"][0] == "SKIP"


def test_ctrl_c_stops_first_and_deploys_the_previous_set_back() -> None:
    """SIGINT while the excitation runs: STOP first (the torque written goes to zero), then the
    set in force before the check is deployed again."""
    pset = shared_set({"environment": {"stiffness": 2.0}})
    with Rig(pset) as rig:
        running = threading.Event()
        events: list[Event] = []

        def on_batch(b: TelemetryBatch) -> None:
            playing = b.n and np.any((b.channels["mode"] == 3) & (b.channels["safety_state"] == 1))
            if playing and not running.is_set():
                running.set()
                os.kill(os.getpid(), signal.SIGINT)

        sub = rig.client.subscribe_telemetry(rig.device_id, on_batch)
        rig.client.subscribe_events(rig.device_id, events.append)
        with pytest.raises(KeyboardInterrupt):
            Check(rig.client, rig.device_id, interactive=False, max_miss_fraction=MAX_MISSES).run()
        sub.close()
        assert running.is_set()
        msg = rig.client.get_params(rig.device_id)
        assert ParameterSet.from_toml(msg.toml).hash == pset.hash
        settled: list[TelemetryBatch] = []
        idle = threading.Event()

        def on_settled(b: TelemetryBatch) -> None:
            if (
                b.n
                and np.all(b.channels["revision"] == msg.revision)
                and np.all(b.channels["safety_state"] == 0)
            ):
                settled.append(b)
                idle.set()

        rig.client.subscribe_telemetry(rig.device_id, on_settled)
        assert idle.wait(20.0)
        assert np.all(settled[0].channels["tau_out"] == 0.0)
        assert np.all(settled[0].channels["mode"] == 0)  # the impedance set is in force again
        deadline = time.monotonic() + 10.0
        while not any(e.kind == "deploy" and f"revision {msg.revision} " in e.detail for e in events):
            assert time.monotonic() < deadline, "no deploy event for the set put back"
            idle.wait(0.05)
        kinds = [e.kind for e in events if e.kind in ("start", "stop", "deploy")]
        assert kinds[-3:] == ["start", "stop", "deploy"]  # STOP, then the set back


def test_the_command_prints_json_and_exits_1_on_a_failure() -> None:
    pset = shared_set({"sim": {"plant": {"encoder_sign": -1}}})
    with Rig(pset, device_id="box9") as rig:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "hapticbox.host.cli.main",
                "check",
                "box9",
                "--connect",
                rig.endpoint,
                "--no-interactive",
                "--json",
                "--max-misses",
                str(100 * MAX_MISSES),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert proc.returncode == 1, proc.stderr
    out = json.loads(proc.stdout)
    assert out["target"] == "box9"
    assert out["passed"] is False
    steps = {s["step"]: s for s in out["steps"]}
    assert steps["direction"]["result"] == "FAIL"
    assert "flip sim.plant.encoder_sign" in steps["direction"]["expected"]
    assert "check: direction" in proc.stderr  # progress on stderr


class _Hand(Prompter):
    """The operator of the interactive steps, played by the simulator: asked to press a line, it
    deploys the set in force with that line's fault scheduled 0.5 s ahead for 2 s (device
    time), as a finger on the button would."""

    def __init__(self, rig: Rig, press: bool = True, skip: bool = False) -> None:
        self.rig, self.press, self.skip = rig, press, skip
        self.said: list[str] = []
        self.t = 0.0

    def say(self, text: str) -> None:
        self.said.append(text)
        kind = "estop" if "press the e-stop" in text else "amp-fault" if "fault line" in text else ""
        if kind and self.press:
            now = self.rig.record(0.01).t[-1]
            # 0.5 s ahead for 2 s of device time: a deploy that lands late on a loaded machine
            # still meets the press (a CI run under load saw a 0.2 s/0.5 s press missed)
            self.rig.set({"sim.faults": [{"kind": kind, "at": now + 0.5, "duration": 2.0}]})

    def enter(self, timeout: float, done: threading.Event) -> bool:
        if self.skip:
            return True
        done.wait(timeout)
        return False


@pytest.mark.parametrize(
    ("press", "skip", "result"), [(True, False, "PASS"), (False, False, "FAIL"), (False, True, "SKIP")]
)
def test_the_interactive_lines_reach_the_loop(press: bool, skip: bool, result: str) -> None:
    with Rig(shared_set()) as rig:
        hand = _Hand(rig, press, skip)
        check = Check(
            rig.client, rig.device_id, prompter=hand, press_timeout=10.0, max_miss_fraction=MAX_MISSES
        )
        got = rows(check.run())
        state = rig.state()
    assert got["e-stop line"][0] == got["amp-fault line"][0] == result
    if press:
        assert "seen at t =" in got["e-stop line"][1]
        assert state == "idle"  # reset once the line was released
    assert any("press the e-stop within 10 s" in s for s in hand.said)
