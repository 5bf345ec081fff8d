"""``hbox record LEADER FOLLOWER``: both sides of a teleoperation in one file (a group each), and
``hbox plot`` draws leader vs follower on shared axes.

Two ``hbox-target`` processes behind a zenoh router on loopback (multicast scouting off), with
the shared-machine settings (overrun storm 10000 ticks, 2 s heartbeat timeout: ``hbox teleop``
keeps the targets' own sets under the coupling), coupled by ``hbox teleop`` (position-position,
the leader's simulated hand on the ``demo`` script, the follower's knob free).
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from hapticbox.common.errors import RecordingError
from hapticbox.common.netconfig import router_config
from hapticbox.host.cli.main import main
from hapticbox.host.plots import draw_teleop, group_time_axes
from hapticbox.host.recording import HOST_TIME_OFFSET, load, load_groups, recording_groups
from hbox_test_io import boot_target, read_line_with

LEAD, FOLL = "rec-lead", "rec-foll"
SHARED = ("--set", "loop.overrun_storm=10000", "--set", "safety.heartbeat_timeout=2.0")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    session = zenoh.open(router_config([endpoint]))
    conf = tmp_path_factory.mktemp("zenoh") / "client.json5"
    conf.write_text(
        f'{{mode: "client", connect: {{endpoints: ["{endpoint}"]}}, listen: {{endpoints: []}},'
        " scouting: {multicast: {enabled: false}}}"
    )
    exe = Path(sys.executable).parent / "hbox-target"
    procs: list[subprocess.Popen[str]] = []
    try:
        for device_id in (LEAD, FOLL):  # one after the other: two loop processes starting at once
            # on a loaded 2-core machine may miss the daemon's start bound
            procs.append(boot_target([str(exe), "--id", device_id, "--zenoh", str(conf), *SHARED]))
        yield endpoint
    finally:
        for proc in procs:
            proc.send_signal(signal.SIGTERM)
        for proc in procs:
            proc.communicate(timeout=30)
        session.close()  # type: ignore[no-untyped-call]


def test_both_sides_are_recorded_in_one_file_and_plotted_together(
    router: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    exe = Path(sys.executable).parent / "hbox"
    teleop = subprocess.Popen(
        [str(exe), "teleop", LEAD, FOLL, "--leader-set", "sim.operator.script=demo", "--connect", router],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    run = tmp_path / "run.h5"
    try:
        assert teleop.stdout is not None
        read_line_with(teleop.stdout, f"{LEAD}: running", 60.0)
        code = main(["record", LEAD, FOLL, "--seconds", "3", "-o", str(run), "--connect", router])
        cap = capsys.readouterr()
        assert code == 0, cap.err
    finally:
        teleop.send_signal(signal.SIGINT)  # Ctrl-C stops both sides
        out, _ = teleop.communicate(timeout=60)
    # Ctrl-C ends it (130); on a starved machine its own supervision may have stopped both sides
    # first ("no status for 2 s", exit 1): not what this test is about, the recording is checked
    assert teleop.returncode == 130 or (teleop.returncode == 1 and "no status for" in out), out
    assert f"{run}: {LEAD}: " in cap.out
    assert f"{run}: {FOLL}: " in cap.out

    assert recording_groups(run) == [LEAD, FOLL]
    with pytest.raises(RecordingError, match="holds the recordings of 2 targets"):
        load(run)  # a one-target reader is told, not given one side
    recs = load_groups(run)
    assert list(recs) == [LEAD, FOLL]
    for g, rec in recs.items():
        assert rec.complete
        assert rec.attrs["device_id"] == g
        assert rec.n > 2000, (g, rec.n)  # 3 s at 1 kHz, every tick
        assert np.isfinite(rec.attrs[HOST_TIME_OFFSET])
        running = rec.channels["safety_state"] == 1
        assert running.sum() > 1000, (g, running.sum())
    lead, foll = recs[LEAD], recs[FOLL]
    assert lead.params is not None
    assert foll.params is not None
    assert (lead.params.teleop.role, foll.params.teleop.role) == ("leader", "follower")
    assert np.ptp(lead.channels["position"]) > 0.3  # the hand turns the leader's knob
    # one time base from the host clock offsets (their arithmetic: tests/host/test_plots_groups.py)
    times, label = group_time_axes(recs)
    assert label.startswith("time on the host's clock")
    overlap = min(times[LEAD][-1], times[FOLL][-1]) - max(times[LEAD][0], times[FOLL][0])
    assert overlap > 2.0, overlap  # both recorded over the same 3 s
    # Not asserted: how well the follower's angle follows the leader's on that time base (one
    # run here gave a correlation of 0.58, the cause, alignment or tracking, not yet established)

    figs = tmp_path / "fig"
    assert main(["plot", str(run), "-o", str(figs)]) == 0
    cap = capsys.readouterr()
    assert (figs / "run-teleop.png").stat().st_size > 0
    for g in (LEAD, FOLL):
        assert (figs / f"run-{g}-motion.png").exists()
        assert f"{run}: {g}: " in cap.err
    fig, _, _ = draw_teleop(recs)
    labels = [line.get_label() for line in fig.axes[0].get_lines()]
    assert labels == [f"{LEAD} (leader): θ estimated", f"{FOLL} (follower): θ estimated"]  # shared axes
