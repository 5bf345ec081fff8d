"""``hbox demo``: the whole system on the simulated device, end to end."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main
from hapticbox.host.demo import (
    DEMO_SETS,
    demo_set,
    describe_faults,
    fmt_number,
    run_demo,
    script_time,
    stability_lines,
    stability_reports,
    summary,
    thesis_set,
)
from hapticbox.host.plots import FIGURES, deadline_misses, lay_out, time_axis
from hapticbox.host.recording import Recorder, RunInfo, load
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
    assert "safety: no fault" in result.summary
    assert result.stable  # open-loop impedance of the thesis disk: no chatter grasped or released
    assert [r.name for r in result.stability] == ["grasped", "released"]
    assert "stability, released: stable" in result.summary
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


def _virtual_demo(mode: str, seconds: float = 5.0) -> dict[str, np.ndarray]:
    """The demo's set for ``mode`` on the real-time Loop over SimDevice, virtual clock: the telemetry
    the demo records (no daemon, no wall clock; the watchdog off, as no host sends heartbeats; the
    safety layer's limit-cycle trip off, so that the summary's own chatter detector is what judges)."""
    from hapticbox.target.device.sim import SimDevice
    from hapticbox.target.loop.loop import Loop
    from hapticbox.target.loop.telemetry import CHANNELS, INDEX, TelemetryRing

    pset = demo_set(mode).with_values({"safety.watchdog": False, "safety.limit_cycle": False})
    period = 1.0 / pset.loop.rate
    ticks = round(seconds / period)
    loop = Loop(SimDevice(pset.sim, period=period), pset, ring=TelemetryRing(capacity=ticks + 1))
    loop.start()
    loop.run(ticks=ticks)
    rows = loop.ring.latest(ticks)
    return {c: rows[:, INDEX[c]] for c in CHANNELS}


def test_summary_says_the_admittance_demo_chatters_when_the_hand_lets_go() -> None:
    """One 5 s demo cycle of the admittance set: no safety fault, but ±2.5 N·m chatter after the
    release at 2.4 s; the summary says unstable for the released phase, stable for the grasped one."""
    ch = _virtual_demo("admittance")
    assert describe_faults(ch) == []  # the safety layer saw nothing
    pset = demo_set("admittance")
    grasped, released = stability_reports(ch, pset)
    assert (grasped.name, released.name) == ("grasped", "released")
    assert grasped.duration == pytest.approx(2.4, abs=0.01)
    assert grasped.stable
    assert not released.stable
    assert released.chatter > 1.5  # of the 2.6 s free
    lines = stability_lines([grasped, released])
    assert lines[0].startswith("  stability, grasped: stable")
    assert "stability, released: unstable: chattered at the torque limit for" in lines[1]
    assert f"of {released.duration:.2f} s" in lines[1]


def test_with_the_limit_cycle_check_on_the_admittance_demo_faults_and_is_not_called_stable() -> None:
    """The default set (limit-cycle check on): the safety layer stops the chatter with a fault,
    and the demo's verdict is unstable, not "stable" over the few ticks before the fault."""
    from hapticbox.host.demo import DemoResult, instability_faults
    from hapticbox.target.device.sim import SimDevice
    from hapticbox.target.loop.loop import Loop
    from hapticbox.target.loop.telemetry import CHANNELS, INDEX, TelemetryRing

    pset = demo_set("admittance").with_values({"safety.watchdog": False})
    assert pset.safety.limit_cycle  # on by default
    period = 1.0 / pset.loop.rate
    ticks = round(5.0 / period)
    loop = Loop(SimDevice(pset.sim, period=period), pset, ring=TelemetryRing(capacity=ticks + 1))
    loop.start()
    loop.run(ticks=ticks)
    rows = loop.ring.latest(ticks)
    ch = {c: rows[:, INDEX[c]] for c in CHANNELS}
    faults = describe_faults(ch)
    assert any("limit cycle at the torque limit" in f for f in faults), faults
    assert instability_faults(faults) == [f for f in faults if "limit cycle" in f]
    result = DemoResult(Path("x.h5"), [], "", ticks, 0, 0, faults, stability_reports(ch, pset))
    assert not result.stable


def test_summary_says_the_impedance_demo_is_stable() -> None:
    ch = _virtual_demo("impedance")
    reports = stability_reports(ch, demo_set("impedance"))
    assert [r.name for r in reports] == ["grasped", "released"]
    assert all(r.stable for r in reports)
    assert np.abs(ch["tau_out"]).max() > 0.2  # torque was rendered


# --- the summary and the plots: one time base, one miss count, no "nan" ---------------------


def _late_start_recording(tmp_path: Path, mode: str = "impedance") -> tuple[Path, dict[str, np.ndarray]]:
    """The demo set on the real-time Loop (virtual clock): 3 s idle after boot (not recorded from
    its start: the file begins at 2 s), START, 5 s running, an amplifier fault at 6.5 s of device
    time; a few ticks marked late by more than T/2."""
    from hapticbox.target.device.sim import SimDevice
    from hapticbox.target.loop.loop import Loop
    from hapticbox.target.loop.telemetry import CHANNELS, INDEX, TelemetryRing

    pset = ParameterSet.from_dict(
        {
            **demo_set(mode).with_values({"safety.watchdog": False}).to_dict(),
            "sim": {
                **demo_set(mode).to_dict()["sim"],
                "faults": [{"kind": "amp-fault", "at": 6.5}],
            },
        }
    )
    loop = Loop(SimDevice(pset.sim, period=1e-3), pset, ring=TelemetryRing(capacity=9000))
    loop.run(ticks=3000)
    loop.start()
    loop.run(ticks=5000)
    rows = loop.ring.latest(6000)  # from 2 s of device time
    rows[::500, INDEX["lateness"]] = 0.8e-3  # 12 late ticks
    path = tmp_path / "late.h5"
    with Recorder(path, CHANNELS, RunInfo.from_params(pset, device_id="sim")) as r:
        r.append_rows(int(rows[0, INDEX["seq"]]), rows, CHANNELS)
    return path, {c: rows[:, INDEX[c]] for c in CHANNELS}


def test_the_summary_and_the_plots_share_one_time_base_and_one_miss_count(tmp_path: Path) -> None:
    path, ch = _late_start_recording(tmp_path)
    rec = load(path)
    assert rec.channels["t"][0] == pytest.approx(2.001)  # the file does not start at boot
    pset = demo_set("impedance")
    text, faults, _ = summary(rec, "impedance", pset)
    t, _ = time_axis(rec)
    k = int(np.flatnonzero(ch["safety_state"] == SafetyState.FAULT)[0])
    assert ch["t"][k] == pytest.approx(6.501, abs=2e-3)  # the fault, at 6.5 s of device time
    assert faults == [f"fault (device fault) at {t[k]:.2f} s"]  # = 4.50 s from the first sample
    assert f"at {t[k]:.2f} s" in text
    assert f"{t[-1]:.1f} s recorded" in text
    assert deadline_misses(rec) == 12
    assert "loop: 12 deadline misses" in text
    fig = lay_out(*dict(FIGURES)["timing"](rec))
    try:
        assert "deadline misses: 12 " in fig.axes[0].get_title()  # the timing plot says the same
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
    assert "nan" not in text.lower()


def test_the_summary_never_prints_nan(tmp_path: Path) -> None:
    """Nothing ran (no RUNNING sample: no rest velocity) and the lateness is missing."""
    path = tmp_path / "idle.h5"
    n = 300
    cols = {name: np.zeros(n) for name in ("t", "tau_out", "velocity", "safety_state", "fault", "revision")}
    cols["t"] = np.arange(n) * 1e-3 + 5.0
    cols["velocity"][:] = np.nan
    pset = demo_set("impedance")
    with Recorder(path, list(cols), RunInfo.from_params(pset)) as r:
        r.append(0, cols)
    text, _, _ = summary(load(path), "impedance", pset)
    assert "nan" not in text.lower()
    assert "n/a" in text
    assert fmt_number(float("nan")) == "n/a"
    assert fmt_number(float("inf"), ".1f") == "n/a"
    assert fmt_number(1.25, ".1f") == "1.2"


def test_the_phases_follow_the_script_restarted_at_start(tmp_path: Path) -> None:
    """The admittance demo set started 3 s after boot: the script restarts at START, so the grasped
    phase of the first 5 s cycle is 2.4 s (on the device clock it would be 1.4 + 2.4 s)."""
    from hapticbox.target.device.sim import SimDevice
    from hapticbox.target.loop.loop import Loop
    from hapticbox.target.loop.telemetry import CHANNELS, INDEX, TelemetryRing

    # the limit-cycle trip off: the released phase chatters, and the phases are what is tested
    pset = demo_set("admittance").with_values({"safety.watchdog": False, "safety.limit_cycle": False})
    loop = Loop(SimDevice(pset.sim, period=1e-3), pset, ring=TelemetryRing(capacity=9000))
    loop.run(ticks=3000)
    loop.start()
    loop.run(ticks=5000)
    rows = loop.ring.latest(8000)
    ch = {c: rows[:, INDEX[c]] for c in CHANNELS}
    running = ch["safety_state"] == SafetyState.RUNNING
    tau = script_time(ch["t"], running, 1e-3)
    first = int(np.flatnonzero(running)[0])
    assert tau[first] == pytest.approx(1e-3)  # one tick into the restarted script
    grasped, released = stability_reports(ch, pset)
    assert grasped.duration == pytest.approx(2.4, abs=0.01)
    assert released.duration == pytest.approx(2.6, abs=0.01)


def test_demo_plots_in_another_format(tmp_path: Path) -> None:
    result = run_demo("impedance", 1.0, tmp_path, open_browser=False, log=io.StringIO(), fmt="svg")
    assert [p.suffix for p in result.plots] == [".svg"] * 4
    assert all(b"<svg" in p.read_bytes()[:400] for p in result.plots)
    assert result.misses == deadline_misses(load(result.recording))
    assert f"loop: {result.misses} deadline misses" in result.summary


def test_ctrl_c_ends_the_demo_with_130_after_its_summary_and_plots(tmp_path: Path) -> None:
    """SIGINT to the real ``hbox demo`` while it records: exit 130, and the summary and the plots
    of what was recorded are still written (the run used to end in KeyboardInterrupt: no summary,
    no plots)."""
    import signal
    import subprocess
    import sys

    from hbox_test_io import read_line_with

    out = tmp_path / "out"
    argv = [sys.executable, "-m", "hapticbox.host.cli.main", "demo", "--no-browser", "--seconds", "600"]
    argv += ["-o", str(out), "--set", "loop.overrun_storm=10000", "--set", "safety.heartbeat_timeout=2.0"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    try:
        read_line_with(proc.stdout, " deadline misses", 240.0)  # the recording loop is running
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, rest
    assert "interrupted: Ctrl-C ended the run after " in rest
    assert "plots: " in rest
    assert "s recorded" in rest  # the summary of what was recorded
    figures = sorted(p.name for p in out.iterdir() if p.suffix == ".png")
    assert figures == sorted(f"demo-{name}.png" for name, _ in FIGURES), figures
    assert load(out / "demo.h5").n > 0
