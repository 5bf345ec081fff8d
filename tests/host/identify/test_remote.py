"""``hbox identify`` against a running target: the target's excitation mode plays the signal, the
telemetry is the record. Real parts only: a simulated target (:class:`~hapticbox.host.rig.Rig`,
its loop in its own process, Zenoh on loopback), the serial software-in-the-loop device
(``hbox emulate --link`` in a child process: the firmware's C core on a pty), and an
``hbox identify`` child process interrupted with SIGINT.

Plants are drawn at random within plausible ranges (``conftest.random_plant``, seeded).
The plays are shorter than the command's defaults to keep the tests' runtime modest
(:data:`SHORT`: 4 multisine periods instead of 6, 6 kicks instead of 12, ramps to 0.15 N·m:
about 37 s of plays per identification). What that costs: the frequency response averages 3
steady periods instead of 5 (the lag and the mode are noisier; with 2 the spread across
periods, which weights the lines, is too poorly known and a rigid plant was once given a
spurious mode) and the coast-downs that fix friction are half as many; the rigid-body
figures keep the issue's tolerances (J, b, f_c within 5 %, K_τ within 2 %) on these plants,
as the assertions show.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.messages import CommandKind, Status
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import SafetyState
from hapticbox.host.identify import fit, remote, session
from hapticbox.host.rig import Rig
from hbox_test_io import read_line_with

SHORT = {"periods": 4, "kicks": 6, "ramp_peak": 0.15}
TOL = {"J": 0.05, "b": 0.05, "f_c": 0.05, "K": 0.02}
#: a table spoiled by the shared machine (an overrun storm, a device watchdog trip, lost
#: telemetry) is played again: the tests check the identification, not the machine's timing
RETRIES = 2

pytestmark = pytest.mark.slow
Plants = Callable[[int, bool], ParameterSet]


def _on_a_shared_machine(pset: ParameterSet) -> ParameterSet:
    """The set with room for a loaded CI machine (2 shared cores): a stall of up to 0.5 s is
    not an overrun fault and heartbeats may be 2 s apart. On the simulator the device's time
    advances one period per tick whenever the tick runs, so a late tick leaves the record as
    it is; what the tests check is the identification, not the machine's timing."""
    return pset.with_values(
        {
            "loop.overrun_storm": 500,
            "safety.heartbeat_timeout": 2.0,
            "safety.torque_limit": 2.0,  # within ±10 V of the weakest random amplifier (×0.85)
        }
    )


def _reset_if_faulted(rig: Rig) -> None:
    """A device watchdog of 50 ms can trip on a loaded machine while the target idles: RESET it
    (the first thing an operator would do) before the identification starts."""
    for _ in range(5):
        if rig.state() != "fault":
            return
        rig.client.command(rig.device_id, CommandKind.RESET, check=False)
    assert rig.state() == "idle"


def _errors(i: fit.Identified, truth: dict[str, float]) -> dict[str, float]:
    got = {"J": i.inertia, "b": i.viscous, "f_c": i.coulomb, "K": i.torque_per_volt}
    out = {}
    for k, e in got.items():
        assert e is not None, f"{k} not identified"
        out[k] = e.value / truth[k] - 1.0
    return out


def _assert_within(i: fit.Identified, truth: dict[str, float]) -> dict[str, float]:
    err = _errors(i, truth)
    bad = {k: f"{v:+.2%}" for k, v in err.items() if abs(v) > TOL[k]}
    assert not bad, f"outside the tolerances {TOL}: {bad} (all: {err})"
    return err


@pytest.mark.parametrize(("seed", "chain"), [(41, False), (42, True)])
def test_a_running_simulated_target_is_identified(seed: int, chain: bool, plants: Plants) -> None:
    pset = _on_a_shared_machine(plants(seed, chain))
    with Rig(pset) as rig:
        before = rig.params().hash
        with remote.TargetPlayer(rig.client, rig.device_id, retries=RETRIES) as player:
            out = session.identify_played(player, player.base, design=SHORT)
        assert player.counts_source == "the set's"
        assert player.timebase_source == "the set's"
        assert player.deployed == 5  # multisine, ramp +, ramp −, kicks; held multisine
        assert rig.params().hash == before  # the previous set is back
        assert rig.state() == "idle"
    truth = session.truth(pset)
    _assert_within(out.identified, truth)
    if chain and out.identified.mode is not None:
        assert out.identified.mode.frequency.value == pytest.approx(truth["f_n"], rel=0.10)
    # within the set's torque limit (the design's 0.9 of it), and the record is the played torque
    assert np.max(np.abs(out.free.tau_cmd)) <= 0.9 * pset.safety.torque_limit + 1e-9
    assert out.identified.torque_per_volt is not None
    assert out.free.torque_per_volt_declared == pytest.approx(truth["K"], rel=1e-6)
    ms = out.free.excitation.multisine
    sel = (out.free.t >= ms.start) & (out.free.t < ms.end)
    np.testing.assert_allclose(out.free.tau_cmd[sel], out.free.excitation.torque(out.free.t[sel]), atol=1e-6)
    assert out.error < 0.05


# --------------------------------------------------------------------------- serial SIL
# Not tested here: over the serial software-in-the-loop device the identification did not
# complete once on this 2-core VM (the emulator's device thread woke late under load; the loop
# skipped 14-38 ms of samples or the device watchdog tripped, and every play was spoiled). A test
# that skips whenever that happens could not fail in practice, so there is none; issue 12 says so.
# Tried again (helper T, 2026-12-16, load average 17-27 from other work; /tmp script running
# remote.TargetPlayer + session.identify_played with SHORT on random_plant(45, False) behind
# `hbox emulate`, device watchdog 1000 ms, 4 retries): every attempt of the multisine table was
# spoiled: the velocity limit faulted 0.85-2.0 s into it (with the default kf_ca, whose predict
# assumes one period per tick while a lagging device-paced loop serves the newest of several
# samples, and also with kf_edge), a 1000 ms device watchdog tripped while the target idled (a
# loop process stalled over 1 s), and the device clock stepped 7 ms (fill_skips' 3-period bound).
# Suspected beyond the load: the multisine is designed to 0.8 of the velocity limit on a plant
# whose commands arrive every period; over a lagging link the device holds a command for up to
# several periods, which the design's margin does not cover.


# --------------------------------------------------------------------------- Ctrl-C
def test_ctrl_c_stops_at_zero_torque_and_puts_the_set_back(tmp_path: Path, plants: Plants) -> None:
    """SIGINT to an ``hbox identify`` child while the target plays a table: exit 130, the target
    idle at zero torque, its previous set in force again."""
    pset = _on_a_shared_machine(plants(44, False))
    with Rig(pset) as rig:
        before = rig.params().hash
        running = threading.Event()

        def on_status(s: Status) -> None:
            if s.state == "running":
                running.set()

        sub = rig.client.subscribe_status(rig.device_id, on_status)
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hapticbox.host.cli.main",
                "identify",
                rig.device_id,
                "--connect",
                rig.endpoint,
                "--periods",
                "3",
                "-o",
                str(tmp_path / "p.toml"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
        try:
            assert proc.stderr is not None
            read_line_with(proc.stderr, "table 1 of", 60.0)
            assert running.wait(30.0), "the target never ran the first table"
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=60)
        finally:
            sub.close()
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
        assert proc.returncode == 130, err
        assert "interrupted: stopped at zero torque" in err
        assert rig.state() == "idle"
        assert rig.params().hash == before
        rec = rig.record(0.2)
        assert np.all(rec.channels["tau_out"] == 0.0)
        assert np.all(rec.channels["safety_state"] == SafetyState.IDLE)
    assert not (tmp_path / "p.toml").exists()
