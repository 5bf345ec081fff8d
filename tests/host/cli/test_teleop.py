"""``hbox teleop``: two ``hbox-target`` processes behind a zenoh router on loopback (multicast
scouting off), coupled and supervised by the command; and the pair's checks on their own."""

from __future__ import annotations

import queue
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from hapticbox.common.errors import ParameterError
from hapticbox.common.messages import CommandKind, Status
from hapticbox.common.netconfig import host_config, router_config
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main
from hapticbox.host.cli.teleop import coupled_sets
from hapticbox.host.client import HostClient
from hbox_test_io import read_line_with

LEAD, FOLL = "cli-lead", "cli-foll"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --- the pair's checks (no network) ------------------------------------------------------
def test_the_pair_is_refused_by_name_when_the_rates_differ() -> None:
    fast = ParameterSet.default()
    slow = ParameterSet.from_dict({"loop": {"rate": 500.0}, "sim": {"plant": {"substeps": 20}}})
    with pytest.raises(ParameterError) as e:
        coupled_sets("a", "b", fast, slow, "position-position", {}, {}, {})
    (field, message), *_ = e.value.errors
    assert field == "loop.rate"
    assert "a runs at 1000 Hz and b at 500 Hz" in message


def test_the_sets_name_each_other_with_their_roles_and_fields() -> None:
    base = ParameterSet.default()
    a, b = coupled_sets(
        "a",
        "b",
        base,
        base,
        "position-force",
        {"teleop.passivity": True},
        {"sim.operator.script": "demo"},
        {"sim.wall.enabled": True},
    )
    assert (a.controller.mode, a.teleop.peer, a.teleop.role) == ("teleop-position-force", "b", "leader")
    assert (b.controller.mode, b.teleop.peer, b.teleop.role) == ("teleop-position-force", "a", "follower")
    assert a.teleop.passivity
    assert b.teleop.passivity
    assert a.sim.operator.script == "demo"
    assert not a.sim.wall.enabled
    assert b.sim.wall.enabled
    assert b.sim.operator.script == "hold"


def test_a_bad_field_names_its_target() -> None:
    base = ParameterSet.default()
    with pytest.raises(ParameterError) as e:
        coupled_sets("a", "b", base, base, "position-position", {}, {}, {"teleop.loss": 2.0})
    assert e.value.errors[0][0] == "b: teleop.loss"


# --- two targets -----------------------------------------------------------------------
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
    procs = []
    for device_id in (LEAD, FOLL):
        proc = subprocess.Popen(
            [str(exe), "--id", device_id, "--zenoh", str(conf)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        procs.append(proc)
    try:
        for proc in procs:
            assert proc.stdout is not None
            read_line_with(proc.stdout, "ready", 60.0)
        yield endpoint
    finally:
        for proc in procs:
            proc.send_signal(signal.SIGTERM)
        for proc in procs:
            proc.communicate(timeout=20)
        session.close()  # type: ignore[no-untyped-call]


def _states(endpoint: str) -> tuple[HostClient, queue.SimpleQueue[tuple[str, str]]]:
    c = HostClient(host_config(connect=[endpoint]), host_id="watcher")
    q: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()
    for t in (LEAD, FOLL):
        c.subscribe_status(t, lambda s, t=t: q.put((t, s.state)) if isinstance(s, Status) else None)
    return c, q


def _wait_states(q: queue.SimpleQueue[tuple[str, str]], want: dict[str, str], timeout: float = 10.0) -> None:
    seen: dict[str, str] = {}
    deadline = threading.Event()
    timer = threading.Timer(timeout, deadline.set)
    timer.start()
    try:
        while any(seen.get(t) != s for t, s in want.items()):
            assert not deadline.is_set(), f"states {seen}, wanted {want}"
            try:
                t, s = q.get(timeout=0.2)
            except queue.Empty:
                continue
            seen[t] = s
    finally:
        timer.cancel()


def test_teleop_runs_both_for_seconds_then_stops_both(
    router: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "teleop",
            LEAD,
            FOLL,
            "--seconds",
            "1.5",
            "--leader-set",
            "sim.operator.script=demo",
            "--connect",
            router,
        ]
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    assert f"{LEAD} → {FOLL}: position-position deployed" in out.out
    assert f"{LEAD}: running" in out.out
    assert f"{FOLL}: running" in out.out
    assert f"{LEAD}: stopped" in out.out
    assert f"{FOLL}: stopped" in out.out
    c = HostClient(host_config(connect=[router]))
    try:
        for me, peer, role in ((LEAD, FOLL, "leader"), (FOLL, LEAD, "follower")):
            pset = ParameterSet.from_toml(c.get_params(me).toml)
            assert (pset.controller.mode, pset.teleop.peer, pset.teleop.role) == (
                "teleop-position-position",
                peer,
                role,
            )
    finally:
        c.close()


def test_a_leader_estop_stops_both_and_the_command_exits_1(
    router: str, capsys: pytest.CaptureFixture[str]
) -> None:
    watcher, states = _states(router)
    result: list[int] = []
    run = threading.Thread(
        target=lambda: result.append(main(["teleop", LEAD, FOLL, "--connect", router])), daemon=True
    )
    try:
        run.start()
        _wait_states(states, {LEAD: "running", FOLL: "running"})
        watcher.command(LEAD, CommandKind.ESTOP)
        _wait_states(states, {LEAD: "estop", FOLL: "estop"})
        run.join(10.0)
        assert result == [1]
        err = capsys.readouterr().err
        assert "in estop" in err
        for t in (LEAD, FOLL):
            watcher.command(t, CommandKind.RESET, force=True)
        _wait_states(states, {LEAD: "idle", FOLL: "idle"})
        watcher.command(LEAD, CommandKind.RELEASE, check=False)
        watcher.command(FOLL, CommandKind.RELEASE, check=False)
    finally:
        watcher.close()


def test_ctrl_c_stops_both_and_exits_130(router: str) -> None:
    exe = Path(sys.executable).parent / "hbox"
    proc = subprocess.Popen(
        [str(exe), "teleop", LEAD, FOLL, "--architecture", "position-force", "--connect", router],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    read_line_with(proc.stdout, "started", 30.0)
    read_line_with(proc.stdout, f"{LEAD}: running", 10.0)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 130, out
    assert f"{LEAD}: stopped" in out
    assert f"{FOLL}: stopped" in out
