"""Zenoh configurations: loopback defaults, precedence, clear errors, the shipped deploy/zenoh files."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import zenoh
from hapticbox.common.errors import HapticBoxError, NetConfigError
from hapticbox.common.netconfig import (
    DEFAULT_ENDPOINT,
    DEFAULT_LEASE_MS,
    ENV_VAR,
    config_source,
    endpoints_of,
    host_config,
    is_loopback_endpoint,
    load_config,
    router_config,
    target_config,
)

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy" / "zenoh"
SHIPPED = ("single-machine", "lan-peer", "client-of-router", "router")


def _get(config: zenoh.Config, key: str) -> object:
    return json.loads(config.get_json(key))


@pytest.fixture(autouse=True)
def _no_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)


def test_target_defaults_are_a_loopback_peer() -> None:
    c = target_config()
    assert _get(c, "mode") == "peer"
    assert endpoints_of(c) == ([DEFAULT_ENDPOINT], [])
    assert _get(c, "scouting/multicast/enabled") is False
    assert _get(c, "transport/link/tx/lease") == DEFAULT_LEASE_MS == 2000


def test_host_defaults_are_a_client_of_the_loopback_target() -> None:
    c = host_config()
    assert _get(c, "mode") == "client"
    assert endpoints_of(c) == ([], [DEFAULT_ENDPOINT])
    assert _get(c, "scouting/multicast/enabled") is False
    assert _get(c, "transport/link/tx/lease") == 2000


def test_router_listens_only_where_told() -> None:
    c = router_config(["tcp/127.0.0.1:7999"])
    assert _get(c, "mode") == "router"
    assert endpoints_of(c) == (["tcp/127.0.0.1:7999"], [])
    assert _get(c, "scouting/multicast/enabled") is False


def test_options_override_defaults() -> None:
    c = target_config(listen="tcp/127.0.0.1:9000", connect=["tcp/127.0.0.1:9001"], lease_ms=500)
    assert endpoints_of(c) == (["tcp/127.0.0.1:9000"], ["tcp/127.0.0.1:9001"])
    assert _get(c, "transport/link/tx/lease") == 500
    assert _get(host_config(mode="peer"), "mode") == "peer"


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_file_beats_env_and_env_beats_defaults(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    env_file = _write(tmp_path, "env.json5", '{mode: "client", connect: {endpoints: ["tcp/127.0.0.1:1111"]}}')
    cli_file = _write(tmp_path, "cli.json5", '{mode: "client", connect: {endpoints: ["tcp/127.0.0.1:2222"]}}')
    monkeypatch.setenv(ENV_VAR, str(env_file))
    assert config_source() == env_file
    assert endpoints_of(host_config())[1] == ["tcp/127.0.0.1:1111"]
    assert endpoints_of(host_config(cli_file))[1] == ["tcp/127.0.0.1:2222"]
    assert endpoints_of(host_config(cli_file, connect="tcp/127.0.0.1:3333"))[1] == ["tcp/127.0.0.1:3333"]
    monkeypatch.setenv(ENV_VAR, "")
    assert config_source() is None


def test_a_file_silent_on_multicast_gets_it_off(tmp_path: Path) -> None:
    silent = _write(tmp_path, "silent.json5", '{mode: "peer"}')
    assert _get(load_config(silent), "scouting/multicast/enabled") is False
    loud = _write(tmp_path, "loud.json5", '{mode: "peer", scouting: {multicast: {enabled: true}}}')
    assert _get(load_config(loud), "scouting/multicast/enabled") is True


@pytest.mark.parametrize(
    ("name", "text", "reason"),
    [
        ("syntax.json5", '{mode: "peer",', "expected identifier"),
        ("unknown.json5", '{mode: "peer", bogus: 1}', "unknown field `bogus`"),
        ("variant.json5", '{mode: "pier"}', "unknown variant `pier`"),
        ("ext.txt", '{mode: "peer"}', "Unsupported file type"),
    ],
)
def test_bad_file_names_the_file_and_the_reason(tmp_path: Path, name: str, text: str, reason: str) -> None:
    path = _write(tmp_path, name, text)
    with pytest.raises(NetConfigError, match=re.escape(str(path))) as info:
        target_config(path)
    assert reason in str(info.value)
    assert "/root/.cargo" not in str(info.value)
    assert isinstance(info.value, HapticBoxError)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(NetConfigError, match="no such file"):
        host_config(tmp_path / "nope.json5")
    with pytest.raises(NetConfigError, match="is a directory"):
        host_config(tmp_path)


def test_bad_env_file_says_it_came_from_the_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "gone.json5"))
    with pytest.raises(NetConfigError, match=rf"gone\.json5.*no such file.*\${ENV_VAR}"):
        target_config()


@pytest.mark.parametrize("bad", ["garbage", 7, ["tcp/127.0.0.1:1", None]])
def test_bad_endpoint_option(bad: object) -> None:
    with pytest.raises(NetConfigError, match="invalid endpoint|expected an endpoint"):
        target_config(listen=bad)  # type: ignore[arg-type]


def test_bad_lease_option() -> None:
    with pytest.raises(NetConfigError, match="lease"):
        target_config(lease_ms=0)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_configs_load(name: str) -> None:
    path = DEPLOY / f"{name}.json5"
    zenoh.Config.from_file(str(path))
    c = load_config(path)
    assert _get(c, "transport/link/tx/lease") == 2000
    listen, _ = endpoints_of(c)
    if name == "lan-peer":
        assert listen == ["tcp/0.0.0.0:7447"]
        assert _get(c, "scouting/multicast/enabled") is True
    else:
        assert all(e.startswith("tcp/127.0.0.1:") for e in listen)
        assert _get(c, "scouting/multicast/enabled") is False


def test_single_machine_file_is_the_target_default() -> None:
    f, d = target_config(DEPLOY / "single-machine.json5"), target_config()
    for key in ("mode", "scouting/multicast/enabled", "transport/link/tx/lease"):
        assert _get(f, key) == _get(d, key)
    assert endpoints_of(f) == endpoints_of(d)


def test_client_of_router_listens_on_nothing() -> None:
    c = load_config(DEPLOY / "client-of-router.json5")
    assert _get(c, "mode") == "client"
    assert endpoints_of(c) == ([], [DEFAULT_ENDPOINT])


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.4.5:7447", True),
        ("tcp/[::1]:7447", True),
        ("tcp/localhost:7447", True),
        ("tls/127.0.0.1:7447#iface=lo", True),
        ("unixsock-stream//tmp/zenoh.sock", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:7447", False),
        ("tcp/192.168.1.5:7447", False),
        ("udp/10.0.0.1:7447", False),
        ("tcp/myhost.lab:7447", False),
    ],
)
def test_loopback_endpoints_are_told_apart(endpoint: str, loopback: bool) -> None:
    assert is_loopback_endpoint(endpoint) is loopback
