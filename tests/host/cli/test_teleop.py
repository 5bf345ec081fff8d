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
from dataclasses import replace
from pathlib import Path

import pytest
import zenoh
from hapticbox.common.errors import ParameterError
from hapticbox.common.messages import CommandKind, DeviceMessage, Status
from hapticbox.common.netconfig import host_config, router_config
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main
from hapticbox.host.cli.teleop import check_devices, coupled_sets
from hapticbox.host.client import HostClient
from hbox_test_io import read_line_with

LEAD, FOLL = "cli-lead", "cli-foll"
#: every target here boots with room for a loaded 2-core machine (the tests are not about timing:
#: an overrun storm or a late heartbeat mid-test is a flake, not a finding)
ROOMY = ("--set", "loop.overrun_storm=10000", "--set", "safety.heartbeat_timeout=2.0")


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


#: the simulated Haptic Box's figures, as its target answers on ``hbox/<id>/device``
SIM = DeviceMessage("sim", "simulated Haptic Box", 14222.0, 80e6, -0.274, 0.1, 10.0, simulated=True)


def _pair(architecture: str, **both: object) -> tuple[ParameterSet, ParameterSet]:
    base = ParameterSet.default()
    return coupled_sets("a", "b", base, base, architecture, both, {}, {})


def _refusal(a: ParameterSet, b: ParameterSet, da: DeviceMessage, db: DeviceMessage) -> tuple[str, str]:
    with pytest.raises(ParameterError) as e:
        check_devices("a", "b", a, b, da, db)
    (field, message), *_ = e.value.errors
    return field, message


def test_devices_with_other_counts_time_bases_and_volts_are_fine() -> None:
    other = replace(SIM, counts_per_rev=4000.0, timebase_hz=1e6, torque_per_volt=0.137, transducer_gain=0.2)
    for architecture in ("position-position", "position-force"):
        a, b = _pair(architecture)
        # 0.137 N·m/V × 20 V = 2.74 N·m: the same range as the Haptic Box's
        check_devices("a", "b", a, b, SIM, replace(other, reference_limit=20.0))
        check_devices("a", "b", a, b, replace(other, reference_limit=20.0), SIM)


def test_a_missing_figure_is_refused_naming_the_target_and_the_figure() -> None:
    a, b = _pair("position-position")
    for figure, value in (("counts_per_rev", 0.0), ("torque_per_volt", 0.0), ("reference_limit", 0.0)):
        field, message = _refusal(a, b, SIM, replace(SIM, **{figure: value}))
        assert field == f"device.{figure}"
        assert message.startswith("b's device")
        assert "coupling a and b" in message


def test_position_position_needs_the_same_torque_range_on_both() -> None:
    a, b = _pair("position-position")
    small = replace(SIM, reference_limit=5.0)  # ±1.37 N·m, under the sets' 2.5 N·m limit
    field, message = _refusal(a, b, SIM, small)
    assert field == "device.torque_range"
    assert "a can apply ±2.5 N·m and b ±1.37 N·m" in message
    assert "safety.torque_limit=1.37 on both" in message
    a, b = _pair("position-position", **{"safety.torque_limit": 1.3})
    check_devices("a", "b", a, b, SIM, small)  # both clip at 1.3 N·m: the same spring


def test_position_force_needs_a_leader_that_renders_the_followers_contact() -> None:
    a, b = _pair("position-force")
    check_devices("a", "b", a, b, SIM, replace(SIM, reference_limit=5.0))  # a smaller follower: fine
    field, message = _refusal(a, b, replace(SIM, reference_limit=5.0), SIM)
    assert field == "device.torque_range"
    assert "a can apply ±1.37 N·m and b ±2.5 N·m" in message
    assert "b's safety.torque_limit=1.37 (--follower-set)" in message
    field, message = _refusal(a, b, SIM, replace(SIM, transducer_gain=0.0))
    assert field == "device.transducer_gain"
    assert "b's device has no transducer" in message
    a, b = _pair("position-force", **{"teleop.force_source": "coupling"})
    check_devices("a", "b", a, b, SIM, replace(SIM, transducer_gain=0.0))  # it needs none then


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
            [str(exe), "--id", device_id, "--zenoh", str(conf), *ROOMY],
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


# --- a third target with other device figures -----------------------------------------------
ODD = "cli-odd"


@pytest.fixture(scope="module")
def odd(router: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A simulated target whose device has a ±5 V reference (±1.37 N·m, its set's limit 1.3 N·m)
    and a 1000-count encoder, beside the router's two default ones."""
    conf = tmp_path_factory.mktemp("zenoh-odd") / "client.json5"
    conf.write_text(
        f'{{mode: "client", connect: {{endpoints: ["{router}"]}}, listen: {{endpoints: []}},'
        " scouting: {multicast: {enabled: false}}}"
    )
    exe = Path(sys.executable).parent / "hbox-target"
    sets = ("sim.plant.reference_limit=5", "safety.torque_limit=1.3", "sim.plant.encoder_counts=1000")
    proc = subprocess.Popen(
        [str(exe), "--id", ODD, "--zenoh", str(conf), *(a for s in sets for a in ("--set", s)), *ROOMY],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        read_line_with(proc.stdout, "ready", 60.0)
        yield ODD
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=20)


def test_a_pair_whose_torque_ranges_differ_is_refused_before_anything_is_deployed(
    router: str, odd: str, capsys: pytest.CaptureFixture[str]
) -> None:
    c = HostClient(host_config(connect=[router]))
    try:
        devices = {t: c.get_device(t) for t in (LEAD, odd)}
        assert devices[LEAD].counts_per_rev != devices[odd].counts_per_rev
        before = {t: c.get_params(t).revision for t in (LEAD, odd)}
        code = main(["teleop", LEAD, odd, "--seconds", "1", "--connect", router])
        err = capsys.readouterr().err
        assert code == 2, err
        assert f"hbox teleop: error: device.torque_range: {LEAD} can apply ±2.5 N·m and {odd} ±1.3 N·m" in err
        assert "counts_per_rev" not in err  # other encoders are fine: positions cross in rad
        assert {t: c.get_params(t).revision for t in (LEAD, odd)} == before  # nothing deployed
    finally:
        c.close()


def test_the_same_pair_with_the_same_torque_limit_runs(router: str, odd: str) -> None:
    c = HostClient(host_config(connect=[router]))
    lead_set = c.get_params(LEAD).toml
    try:
        code = main(
            [
                "teleop",
                LEAD,
                odd,
                "--seconds",
                "1.5",
                "--set",
                "safety.torque_limit=1.3",
                "--connect",
                router,
            ]
        )
        assert code == 0
    finally:
        c.deploy(LEAD, lead_set, force=True)  # the leader's own set back, for any test after this
        c.command(LEAD, CommandKind.RELEASE, check=False)
        c.close()
