"""``hbox view``: Ctrl-C (SIGINT to the real process) ends it with 130 after its clean-up, through
the signal handler's event (not KeyboardInterrupt), for ``--local`` and for a live view of two
real targets (``hbox view LEADER FOLLOWER``: both knobs and the follower's wall), whose scene
is driven by both targets' telemetry. No browser: the scene's meshcat server gets the commands.

The two targets are ``hbox-target`` processes behind a zenoh router on loopback (multicast
scouting off), booted with the shared-machine settings (overrun storm 10000 ticks, 2 s
heartbeat timeout); they are not started (the scene follows their idle telemetry)."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from hapticbox.common.netconfig import router_config
from hbox_test_io import boot_target, read_line_with

LEAD, FOLL = "view-lead", "view-foll"
SHARED = ("--set", "loop.overrun_storm=10000", "--set", "safety.heartbeat_timeout=2.0")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _view(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "hapticbox.host.cli.main", "view", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )


def _gone(pid: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.05)
    return False


def _kill(proc: subprocess.Popen[str]) -> None:
    """A view the test left running (it failed before its Ctrl-C) is killed, so the test ends
    (its meshcat server child may outlive a SIGKILL: the view's clean-up cannot run then)."""
    if proc.poll() is None:
        proc.kill()
        proc.communicate(timeout=30.0)


def _interrupt(proc: subprocess.Popen[str]) -> tuple[str, str]:
    proc.send_signal(signal.SIGINT)
    try:
        return proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=30.0)


def test_ctrl_c_ends_a_local_view_with_130_after_its_clean_up() -> None:
    proc = _view("--local", "--port", str(_free_port()))
    try:
        assert proc.stdout is not None
        assert proc.stderr is not None
        read_line_with(proc.stdout, "meshcat:", 90.0)
        started = read_line_with(proc.stderr, "server pid", 30.0)
        server = int(re.findall(r"server pid (\d+)", started)[0])
        _, err = _interrupt(proc)
    finally:
        _kill(proc)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert re.search(r"hbox view: \d+ ticks", err), err  # the loop's summary: the clean-up ran
    assert _gone(server, 30.0), "the meshcat server outlived the command"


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
    wall = ("--set", "sim.wall.enabled=true", "--set", "sim.wall.angle=0.3")
    procs: list[subprocess.Popen[str]] = []
    try:
        for device_id, extra in ((LEAD, ()), (FOLL, wall)):  # one after the other (a loaded machine)
            procs.append(boot_target([str(exe), "--id", device_id, "--zenoh", str(conf), *SHARED, *extra]))
        yield endpoint
    finally:
        try:
            for proc in procs:
                proc.send_signal(signal.SIGTERM)
            for proc in procs:
                try:
                    proc.communicate(timeout=30)
                except subprocess.TimeoutExpired:
                    _kill(proc)
        finally:
            session.close()  # type: ignore[no-untyped-call]


def test_a_two_target_view_draws_both_and_ends_on_ctrl_c(router: str) -> None:
    proc = _view(LEAD, FOLL, "--connect", router, "--port", str(_free_port()))
    try:
        assert proc.stdout is not None
        assert proc.stderr is not None
        read_line_with(proc.stdout, "meshcat:", 90.0)
        line = read_line_with(proc.stderr, "Ctrl-C to stop", 60.0)
        assert f"leader {LEAD} (set" in line, line
        assert f"follower {FOLL} (set" in line, line
        assert "the follower's wall at 0.3 rad" in line, line
        # a live change of the follower's wall reaches the scene (its deploy event, then its set)
        from hapticbox.host.cli.main import main

        assert main(["set", "--target", FOLL, "sim.wall.angle=0.5", "--connect", router]) == 0
        read_line_with(proc.stderr, "applied to the scene", 60.0)
        _, err = _interrupt(proc)
    finally:
        _kill(proc)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    frames = re.findall(r"hbox view: (\d+) scene frames", err)
    assert frames, err
    # the targets' idle telemetry drove the scene while it ran (each sample's t is new; the
    # telemetry came before and after the deploy event the rebuild waited for)
    assert int(frames[0]) > 0, err
    assert "1 rebuilds after deploys" in err, err


def test_a_second_target_is_refused_with_local_or_replay(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from hapticbox.host.cli.main import main

    for argv in (["--local", LEAD, FOLL], ["--replay", str(tmp_path / "x.h5"), LEAD, FOLL]):
        with pytest.raises(SystemExit) as e:
            main(["view", *argv])
        assert e.value.code == 2
        assert "argument ID: not allowed with argument" in capsys.readouterr().err
