"""``hbox foxglove``: a real target, the real Foxglove server, a real protocol client, on loopback.

The client is written here from the Foxglove WebSocket protocol (subprotocol
``foxglove.sdk.v1``, the one the installed ``foxglove-sdk`` server speaks): JSON text frames
(``serverInfo``, ``advertise``, ``subscribe``, ``getParameters``, ``setParameters``,
``parameterValues``, ``status``) and binary frames (opcode 1, message data:
``u8 opcode, u32 subscription id, u64 log time ns``, then the message). Every wait is bounded
and on a message; nothing sleeps.
"""

from __future__ import annotations

import asyncio
import json
import signal
import struct
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import CHANNELS, NAMES
from hapticbox.host import foxglove_layout
from hapticbox.host.cli.foxglove import is_loopback
from hapticbox.host.cli.main import main
from hapticbox.host.foxglove import REFUSED_STATUS_ID, FoxgloveBridge, parameter_fields
from hapticbox.host.foxglove_schemas import TELEMETRY_SCHEMA
from hapticbox.host.rig import Rig
from hbox_test_io import read_line_with
from tornado.httpclient import HTTPRequest
from tornado.websocket import WebSocketClientConnection, websocket_connect

REPO = Path(__file__).resolve().parents[2]
SET = REPO / "deploy" / "params" / "thesis-disk-impedance.toml"
SUBPROTOCOL = "foxglove.sdk.v1"
WAIT = 15.0  # s: bound of every wait for a message (CI is loaded)
TOPICS = ("/telemetry", "/status", "/events")
_DATA = struct.Struct("<BIQ")  # opcode 1: subscription id, log time (ns)


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    with Rig(ParameterSet.load(SET), device_id="fox") as r:
        yield r


@pytest.fixture
def bridge(rig: Rig) -> Iterator[FoxgloveBridge]:
    rig.client.deploy(rig.device_id, ParameterSet.load(SET).to_toml())  # each test from the same set
    with FoxgloveBridge(rig.client, rig.device_id, port=0) as b:
        yield b


class Client:
    """A Foxglove WebSocket protocol client: text messages decoded, binary ones unpacked."""

    def __init__(self, ws: WebSocketClientConnection) -> None:
        self.ws = ws
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel

    @classmethod
    async def connect(cls, url: str, topics: tuple[str, ...] = TOPICS) -> Client:
        req = HTTPRequest(url + "/", headers={"Sec-WebSocket-Protocol": SUBPROTOCOL})
        ws = await asyncio.wait_for(websocket_connect(req, subprotocols=[SUBPROTOCOL]), WAIT)
        assert ws.selected_subprotocol == SUBPROTOCOL
        c = cls(ws)
        c.server_info = await c.expect(lambda m: isinstance(m, dict) and m.get("op") == "serverInfo")
        while not set(topics) <= set(c.channels):
            adv = await c.expect(lambda m: isinstance(m, dict) and m.get("op") == "advertise")
            c.channels.update({ch["topic"]: ch for ch in adv["channels"]})
        return c

    async def send(self, **msg: Any) -> None:
        await self.ws.write_message(json.dumps(msg))

    async def receive(self) -> dict[str, Any] | tuple[int, int, bytes]:
        m = await asyncio.wait_for(self.ws.read_message(), WAIT)
        if m is None:
            raise AssertionError("the server closed the connection")
        if isinstance(m, str):
            decoded: dict[str, Any] = json.loads(m)
            return decoded
        opcode, sub_id, log_time = _DATA.unpack_from(m)
        assert opcode == 1, f"unexpected binary opcode {opcode}"
        return sub_id, log_time, bytes(m[_DATA.size :])

    async def expect(self, match: Callable[[Any], bool]) -> Any:
        """The next message that matches (others are passed over), within WAIT s."""

        async def find() -> Any:
            while True:
                m = await self.receive()
                if match(m):
                    return m

        return await asyncio.wait_for(find(), WAIT)

    def close(self) -> None:
        self.ws.close()


def _check_against(schema: dict[str, Any], msg: dict[str, Any]) -> None:
    """The message has only the schema's fields, each of its type."""
    props = schema["properties"]
    for key in schema.get("required", []):
        assert key in msg, key
    for key, value in msg.items():
        assert key in props, f"{key} is not in the schema"
        kind = props[key]["type"]
        if kind == "integer":
            assert isinstance(value, int), (key, value)
            assert not isinstance(value, bool), (key, value)
        elif kind == "number":
            assert isinstance(value, (int, float)), (key, value)
            assert not isinstance(value, bool), (key, value)
        elif kind == "string":
            assert isinstance(value, str), (key, value)
        elif kind == "array":
            assert isinstance(value, list), (key, value)
        elif kind == "object":
            assert isinstance(value, dict), (key, value)
            _check_against(props[key], value)


def test_topics_are_advertised_with_typed_schemas_and_units(bridge: FoxgloveBridge) -> None:
    async def scenario() -> None:
        c = await Client.connect(bridge.url)
        try:
            assert "parameters" in c.server_info["capabilities"]
            for topic, title in (
                ("/telemetry", "hapticbox.Telemetry"),
                ("/status", "hapticbox.Status"),
                ("/events", "hapticbox.Event"),
            ):
                ch = c.channels[topic]
                assert (ch["encoding"], ch["schemaEncoding"]) == ("json", "jsonschema")
                assert ch["schemaName"] == title
            schema = json.loads(c.channels["/telemetry"]["schema"])
            props = schema["properties"]
            assert list(props) == list(NAMES)
            for chan in CHANNELS:
                assert props[chan.name]["unit"] == chan.unit
                assert props[chan.name]["description"].endswith(f"[{chan.unit}]")
                assert props[chan.name]["type"] == ("integer" if chan.dtype == "int64" else "number")
        finally:
            c.close()

    asyncio.run(scenario())


def test_subscribe_receives_every_tick_decoded_with_the_advertised_schema(bridge: FoxgloveBridge) -> None:
    async def scenario() -> None:
        c = await Client.connect(bridge.url)
        try:
            tel, st = c.channels["/telemetry"], c.channels["/status"]
            schema = json.loads(tel["schema"])
            await c.send(op="subscribe", subscriptions=[{"id": 11, "channelId": tel["id"]}])
            ticks: list[tuple[int, dict[str, Any]]] = []
            while len(ticks) < 200:  # 0.2 s at 1 kHz: several telemetry batches
                _, log_time, data = await c.expect(lambda m: isinstance(m, tuple) and m[0] == 11)
                ticks.append((log_time, json.loads(data)))
            for _, msg in ticks:
                _check_against(schema, msg)
                assert {"seq", "t", "position", "velocity", "tau_out", "body", "lateness"} <= set(msg)
            seqs = [m["seq"] for _, m in ticks]
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # every tick, in order
            # log times keep the device's spacing: T = T0 + t
            (T0, m0), (T1, m1) = ticks[0], ticks[-1]
            dt_ns = round(m1["t"] * 1e9) - round(m0["t"] * 1e9)
            assert dt_ns == T1 - T0
            assert m1["safety_state"] == 0  # idle (SafetyState.IDLE)
            await c.send(op="subscribe", subscriptions=[{"id": 12, "channelId": st["id"]}])
            _, _, data = await c.expect(lambda m: isinstance(m, tuple) and m[0] == 12)
            status = json.loads(data)
            _check_against(json.loads(st["schema"]), status)
            assert (status["device_id"], status["state"]) == ("fox", "idle")
        finally:
            c.close()
        assert bridge.samples_sent >= 200

    asyncio.run(scenario())


def _values(msg: dict[str, Any]) -> dict[str, Any]:
    return {p["name"]: p.get("value") for p in msg["parameters"]}


def _reply(request_id: str) -> Callable[[Any], bool]:
    return lambda m: isinstance(m, dict) and m.get("op") == "parameterValues" and m.get("id") == request_id


def _refusal(m: Any) -> bool:
    return isinstance(m, dict) and m.get("op") == "status" and m.get("id") == REFUSED_STATUS_ID


def test_parameters_show_the_active_set_and_edits_go_through_hbox_set_validation(
    rig: Rig, bridge: FoxgloveBridge
) -> None:
    target = rig.device_id
    before = ParameterSet.from_toml(rig.client.get_params(target).toml)

    async def scenario() -> None:
        c = await Client.connect(bridge.url)
        try:
            await c.send(op="getParameters", parameterNames=[], id="all")
            got = _values(await c.expect(_reply("all")))
            assert got == parameter_fields(before)  # every scalar field of the active set
            assert got["environment.stiffness"] == before.environment.stiffness

            # a valid edit: deployed, the target's set changes
            new_k = before.environment.stiffness + 1.25
            await c.send(
                op="setParameters", parameters=[{"name": "environment.stiffness", "value": new_k}], id="ok"
            )
            assert _values(await c.expect(_reply("ok"))) == {"environment.stiffness": new_k}
            after = ParameterSet.from_toml(rig.client.get_params(target).toml)
            assert after.environment.stiffness == new_k
            assert bridge.sets_applied == 1

            # refused edits: the field and the reason said, the target's set unchanged
            for name, value, reason in (
                ("environment.stiffness", -2.0, "-2.0 is out of range"),
                ("environment.nosuch", 1.0, "unknown key"),
                ("estimator.name", "nosuch", "'nosuch' is not a known estimator"),
                ("environment.damping", "soft", "'soft' is not a number"),
            ):
                await c.send(op="setParameters", parameters=[{"name": name, "value": value}], id="bad")
                status = await c.expect(_refusal)
                assert status["level"] == 2  # error
                assert f"{name}: " in status["message"], status
                assert reason in status["message"], status
                reply = _values(await c.expect(_reply("bad")))
                fields = parameter_fields(after)
                assert reply == ({name: fields[name]} if name in fields else {})  # the value in force
                assert rig.client.get_params(target).hash == after.hash
            assert bridge.sets_refused == 4
            assert bridge.last_refusal[0][0] == "environment.damping"
        finally:
            c.close()

    asyncio.run(scenario())


@pytest.mark.parametrize(
    ("name", "value", "cli"),
    [
        ("environment.stiffness", -2.0, "environment.stiffness=-2.0"),
        ("safety.torque_limit", 99.0, "safety.torque_limit=99.0"),
        ("controller.mode", "nosuch", "controller.mode=nosuch"),
    ],
)
def test_a_refusal_says_what_hbox_set_says(
    rig: Rig, bridge: FoxgloveBridge, capsys: pytest.CaptureFixture[str], name: str, value: Any, cli: str
) -> None:
    code = main(["set", cli, "--target", rig.device_id, "--connect", rig.endpoint])
    said = capsys.readouterr().err.strip()
    assert code == 2
    assert said.startswith("hbox set: error: ")

    async def scenario() -> str:
        c = await Client.connect(bridge.url)
        try:
            await c.send(op="setParameters", parameters=[{"name": name, "value": value}], id="x")
            message: str = (await c.expect(_refusal))["message"]
            return message
        finally:
            c.close()

    assert asyncio.run(scenario()) == "hbox set refused: " + said.removeprefix("hbox set: error: ")


def test_a_deploy_from_elsewhere_reaches_subscribed_clients(rig: Rig, bridge: FoxgloveBridge) -> None:
    async def scenario() -> None:
        c = await Client.connect(bridge.url)
        try:
            await c.send(op="subscribeParameterUpdates", parameterNames=["environment.damping"])
            # the server answers a subscription with no message: ask once, so we know it is in place
            await c.send(op="getParameters", parameterNames=["environment.damping"], id="now")
            old = _values(await c.expect(_reply("now")))["environment.damping"]
            pset = ParameterSet.from_toml(rig.client.get_params(rig.device_id).toml)
            rig.client.deploy(rig.device_id, pset.with_values({"environment.damping": old + 0.05}).to_toml())
            update = await c.expect(
                lambda m: isinstance(m, dict) and m.get("op") == "parameterValues" and "id" not in m
            )
            assert _values(update) == {"environment.damping": old + 0.05}
        finally:
            c.close()

    asyncio.run(scenario())


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("127.8.9.10", True),
        ("::1", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("192.168.1.5", False),
        ("::", False),
        ("box1.lab", False),
    ],
)
def test_loopback_addresses(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback


def test_a_bind_beyond_loopback_is_refused_with_the_reason(
    rig: Rig, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["foxglove", "--host", "0.0.0.0", "--connect", rig.endpoint])
    err = capsys.readouterr().err
    assert code == 2
    assert "--host: '0.0.0.0' is not a loopback address" in err
    assert "no authentication" in err
    assert "--listen-any" in err


def _serve(endpoint: str, target: str = "fox") -> tuple[subprocess.Popen[str], str]:
    """``hbox foxglove`` as its own process; and the URL it says it serves."""
    exe = Path(sys.executable).parent / "hbox"
    proc = subprocess.Popen(
        [str(exe), "foxglove", target, "--connect", endpoint, "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    try:
        line = read_line_with(proc.stdout, "Foxglove WebSocket on", 60.0)
    except BaseException:
        proc.kill()
        proc.communicate()
        raise
    return proc, line.split(" on ", 1)[1].split()[0]


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 0)])
def test_hbox_foxglove_serves_until_a_signal(rig: Rig, sig: signal.Signals, code: int) -> None:
    proc, url = _serve(rig.endpoint)
    try:
        assert url.startswith("ws://127.0.0.1:")

        async def scenario() -> None:
            c = await Client.connect(url)
            try:
                await c.send(op="getParameters", parameterNames=["safety.torque_limit"], id="q")
                got = _values(await c.expect(_reply("q")))
                assert got == {"safety.torque_limit": ParameterSet.load(SET).safety.torque_limit}
            finally:
                c.close()

        asyncio.run(scenario())
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == code, out
    assert "Foxglove server stopped" in out


def test_hbox_foxglove_ends_1_when_the_target_goes() -> None:
    with Rig(ParameterSet.load(SET), device_id="brief", loop_in_process=True) as short:
        proc, _ = _serve(short.endpoint, "brief")
    try:
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1, out
    assert "brief: error: the target is gone" in out


def _leaves(node: Any) -> list[str]:
    return [node] if isinstance(node, str) else _leaves(node["first"]) + _leaves(node["second"])


def test_the_layout_file_is_current_and_shows_what_the_bridge_serves() -> None:
    path = REPO / "deploy" / "foxglove" / "hapticbox-layout.json"
    assert path.read_text(encoding="utf-8") == foxglove_layout.text(), (
        "regenerate: python -m hapticbox.host.foxglove_layout deploy/foxglove/hapticbox-layout.json"
    )
    data = json.loads(path.read_text(encoding="utf-8"))
    config = data["configById"]
    assert sorted(_leaves(data["layout"])) == sorted(config)  # every panel placed, none missing
    plotted = set()
    for pid, panel in config.items():
        if pid.startswith("Plot!"):
            # seen in Foxglove Studio: a floating legend sits on the curves' first seconds
            assert panel["legendDisplay"] in ("top", "left"), pid
            for series in panel["paths"]:
                topic, _, field = series["value"].partition(".")
                assert topic == "/telemetry"
                assert field in TELEMETRY_SCHEMA["properties"], series["value"]
                plotted.add(field)
        elif pid.startswith("RawMessages!"):
            assert panel["topicPath"] in TOPICS
    assert {"position", "velocity", "tau_out", "body", "lateness"} <= plotted  # body: the TET
    assert any(pid.startswith("Parameters!") for pid in config)


def test_the_foxglove_and_mcap_modules_need_none_of_the_target() -> None:
    code = (
        "import sys\n"
        "import hapticbox.host.foxglove, hapticbox.host.mcap_export, hapticbox.host.foxglove_layout\n"
        "import hapticbox.host.cli.foxglove\n"
        "print(sorted(m for m in sys.modules if m.startswith('hapticbox.target')))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "[]"
