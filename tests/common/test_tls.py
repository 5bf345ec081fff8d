"""Mutual TLS and access control on real zenoh sessions (loopback, multicast scouting off).

Certificates are made at test time (hapticbox.common.certs); the target is the real
TargetNode with an in-process service; hosts are real HostClients. Waits are on
events and counts, bounded; a denied query returns at once with no reply.
"""

from __future__ import annotations

import datetime as dt
import json
import shutil
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh
from hapticbox.common import certs
from hapticbox.common.errors import NetworkError, RequestRejectedError, TargetNotFoundError
from hapticbox.common.messages import Command, Deploy, LoopStats, ParamsMessage, Reply, Status
from hapticbox.common.netconfig import host_config, load_config
from hapticbox.common.params import ParameterSet
from hapticbox.common.security import access_control, secure_config
from hapticbox.host.client import HostClient
from hapticbox.target.net import TargetNode

TIMEOUT = 5.0  # generous upper bound for anything that should happen; most take ms
REQUEST_TIMEOUT = 2.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


def tls(port: int) -> str:
    return f"tls/127.0.0.1:{port}"


def wait_until(predicate: Callable[[], bool], timeout: float = TIMEOUT) -> bool:
    deadline = time.monotonic() + timeout
    tick = threading.Event()
    while not predicate():
        if time.monotonic() > deadline:
            return predicate()
        tick.wait(0.005)
    return True


@dataclass
class Service:
    """A minimal TargetService that records deploys and commands."""

    device_id: str
    calls: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.current = ParameterSet.from_toml("")
        self.lock = threading.Lock()

    def params(self) -> ParamsMessage | None:
        return ParamsMessage(self.current.to_toml(), 1, self.current.hash)

    def deploy(self, toml_text: str, host_id: str = "", force: bool = False) -> Reply:
        with self.lock:
            self.calls.append("deploy")
        return Reply.success(2, "deployed")

    def command(self, command: Command) -> Reply:
        with self.lock:
            self.calls.append(f"command:{command.kind.value}")
        return Reply.success(1, command.kind.value)

    def status(self) -> Status:
        return Status(self.device_id, "inactive", 1, self.current.hash, (), LoopStats(), time.monotonic())


@pytest.fixture(scope="module")
def certs_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    certs.make_certs(
        d, targets=["box1", "box2"], operators=["alice"], viewers=["bob"], routers=["r1"], days=2
    )
    # an operator whose certificate ran out yesterday (its name is allowed by the ACL)
    certs.issue(d, "operator", "old", days=1, now=dt.datetime.now(dt.UTC) - dt.timedelta(days=3))
    return d


@pytest.fixture(scope="module")
def other_ca(tmp_path_factory: pytest.TempPathFactory, certs_dir: Path) -> Path:
    """Another CA's 'operator alice', trusting the real CA (the CA certificate is public)."""
    d = tmp_path_factory.mktemp("other")
    certs.make_certs(d, operators=["alice"], days=2)
    return d


def open_session(config: zenoh.Config) -> zenoh.Session:
    return zenoh.open(config)


@dataclass
class Target:
    port: int
    service: Service
    node: TargetNode
    session: zenoh.Session


@pytest.fixture
def target(certs_dir: Path) -> Iterator[Target]:
    port = free_port()
    session = open_session(secure_config("target", certs_dir, "box1", listen=tls(port)))
    service = Service("box1")
    node = TargetNode(session, "box1", service, status_period=0.02)
    try:
        yield Target(port, service, node, session)
    finally:
        node.close()
        session.close()  # type: ignore[no-untyped-call]


@pytest.fixture
def clients() -> Iterator[list[HostClient]]:
    made: list[HostClient] = []
    yield made
    for c in made:
        c.close()


def host(clients: list[HostClient], config: zenoh.Config) -> HostClient:
    c = HostClient(config, timeout=REQUEST_TIMEOUT)
    clients.append(c)
    return c


def refused(config: zenoh.Config) -> bool:
    """True if a client session with ``config`` cannot be opened (it fails at once, not on a timeout)."""
    started = time.monotonic()
    try:
        s = zenoh.open(config)
    except zenoh.ZError:
        return time.monotonic() - started < TIMEOUT
    s.close()  # type: ignore[no-untyped-call]
    return False


def statuses(client: HostClient, target_id: str) -> tuple[list[Status], threading.Event]:
    got: list[Status] = []
    first = threading.Event()

    def on_status(st: Status) -> None:
        got.append(st)
        first.set()

    client.subscribe_status(target_id, on_status)
    return got, first


# --- direct: hosts connect to the target, the target enforces ------------------------------


def test_operator_reads_deploys_and_commands(
    target: Target, certs_dir: Path, clients: list[HostClient]
) -> None:
    op = host(clients, secure_config("operator", certs_dir, "alice", connect=tls(target.port)))
    assert op.list_targets(timeout=1.0) == ["box1"]
    assert op.get_params("box1").revision == 1
    got, first = statuses(op, "box1")
    assert first.wait(TIMEOUT)
    assert got[0].device_id == "box1"
    assert op.deploy("box1", "").ok
    assert op.command("box1", "start").ok
    assert target.service.calls == ["deploy", "command:start"]


def test_viewer_reads_but_its_deploy_and_command_get_no_reply(
    target: Target, certs_dir: Path, clients: list[HostClient]
) -> None:
    viewer = host(clients, secure_config("viewer", certs_dir, "bob", connect=tls(target.port)))
    assert viewer.list_targets(timeout=1.0) == ["box1"]
    assert viewer.get_params("box1").revision == 1
    _, first = statuses(viewer, "box1")
    assert first.wait(TIMEOUT)
    for attempt in (lambda: viewer.deploy("box1", ""), lambda: viewer.command("box1", "start")):
        started = time.monotonic()
        with pytest.raises(RequestRejectedError, match="access control refused"):
            attempt()  # the query is dropped on the way in: no reply at all
        assert time.monotonic() - started < REQUEST_TIMEOUT + 1.5
    assert target.service.calls == []


def test_plain_tcp_client_cannot_connect(target: Target) -> None:
    # the target listens on TLS only: a plain TCP client to that port cannot open a session
    assert refused(host_config(connect=f"tcp/127.0.0.1:{target.port}"))


def _without_client_cert(certs_dir: Path, port: int) -> zenoh.Config:
    config = zenoh.Config()
    for key, value in {
        "mode": "client",
        "connect/endpoints": [tls(port)],
        "listen/endpoints": [],
        "scouting/multicast/enabled": False,
        "transport/link/tls/root_ca_certificate": str(certs_dir / certs.CA_CERT),
    }.items():
        config.insert_json5(key, json.dumps(value))
    return config


def test_tls_client_without_a_certificate_is_refused(target: Target, certs_dir: Path) -> None:
    assert refused(_without_client_cert(certs_dir, target.port))


def test_certificate_from_another_ca_is_refused(target: Target, certs_dir: Path, other_ca: Path) -> None:
    config = secure_config("operator", other_ca, "alice", connect=tls(target.port))
    # it trusts the real CA (public), but its own certificate is signed by another one
    config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs_dir / certs.CA_CERT)))
    assert refused(config)
    # control: the same config with the real CA's alice connects
    good = secure_config("operator", certs_dir, "alice", connect=tls(target.port))
    assert not refused(good)


def test_expired_certificate_is_refused(target: Target, certs_dir: Path) -> None:
    with pytest.raises(certs.CertificateError, match="expired"):
        secure_config("operator", certs_dir, "old", connect=tls(target.port))
    assert refused(secure_config("operator", certs_dir, "old", connect=tls(target.port), verify=False))


def test_a_valid_certificate_whose_name_is_not_allowed_sees_nothing(
    tmp_path: Path, certs_dir: Path, clients: list[HostClient]
) -> None:
    # the target's access control lists the names it found when it started; mallory came later
    d = tmp_path / "certs"
    shutil.copytree(certs_dir, d)
    port = free_port()
    session = open_session(secure_config("target", d, "box1", listen=tls(port)))
    node = TargetNode(session, "box1", Service("box1"), status_period=0.02)
    try:
        certs.issue(d, "operator", "mallory", days=2)
        mallory = host(clients, secure_config("operator", d, "mallory", connect=tls(port)))
        assert mallory.list_targets(timeout=0.5) == []
        with pytest.raises(TargetNotFoundError):
            mallory.command("box1", "start")
    finally:
        node.close()
        session.close()  # type: ignore[no-untyped-call]


def test_viewer_cannot_pose_as_the_target_it_is_connected_to(
    target: Target, certs_dir: Path, clients: list[HostClient]
) -> None:
    op = host(clients, secure_config("operator", certs_dir, "alice", connect=tls(target.port)))
    got, first = statuses(op, "box1")
    assert first.wait(TIMEOUT)
    fake = zenoh.open(secure_config("viewer", certs_dir, "bob", connect=tls(target.port)))
    try:
        fake_hits: list[str] = []
        fake.declare_queryable(
            "hbox/box2/params", lambda q: (fake_hits.append("params"), q.reply(q.key_expr, b"x"))
        )
        fake.liveliness().declare_token("hbox/box2/alive")
        fake_status = Status("box1", "fault", 99, "f" * 64, (), LoopStats(), 0.0)
        fake.put("hbox/box1/status", fake_status.encode())
        n = len(got)
        assert wait_until(lambda: len(got) >= n + 3)  # later real statuses came through
        assert all(st.revision == 1 for st in got)
        assert op.list_targets(timeout=0.5) == ["box1"]
        with pytest.raises(TargetNotFoundError):
            op.get_params("box2")
        assert fake_hits == []
    finally:
        fake.close()  # type: ignore[no-untyped-call]


# --- through a router: the router enforces between all of them ------------------------------


@dataclass
class Routed:
    port: int
    router: zenoh.Session
    node: TargetNode
    service: Service
    target: zenoh.Session


@pytest.fixture
def routed(certs_dir: Path) -> Iterator[Routed]:
    port = free_port()
    router = open_session(secure_config("router", certs_dir, "r1", listen=tls(port)))
    target = open_session(
        secure_config("target", certs_dir, "box1", connect=tls(port), listen=[], mode="client")
    )
    service = Service("box1")
    node = TargetNode(target, "box1", service, status_period=0.02)
    try:
        yield Routed(port, router, node, service, target)
    finally:
        node.close()
        target.close()  # type: ignore[no-untyped-call]
        router.close()  # type: ignore[no-untyped-call]


def test_through_a_router_operator_succeeds_viewer_is_read_only(
    routed: Routed, certs_dir: Path, clients: list[HostClient]
) -> None:
    op = host(clients, secure_config("operator", certs_dir, "alice", connect=tls(routed.port)))
    viewer = host(clients, secure_config("viewer", certs_dir, "bob", connect=tls(routed.port)))
    assert wait_until(lambda: op.list_targets(timeout=0.5) == ["box1"])
    for c in (op, viewer):
        assert c.get_params("box1").revision == 1
        _, first = statuses(c, "box1")
        assert first.wait(TIMEOUT)
    with pytest.raises(RequestRejectedError, match="access control refused"):
        viewer.deploy("box1", "")
    with pytest.raises(RequestRejectedError, match="access control refused"):
        viewer.command("box1", "stop")
    assert routed.service.calls == []
    assert viewer.command("box1", "estop").ok  # an e-stop is taken from every authenticated host
    assert op.deploy("box1", "").ok
    assert op.command("box1", "stop").ok
    assert routed.service.calls == ["command:estop", "deploy", "command:stop"]
    assert refused(host_config(connect=f"tcp/127.0.0.1:{routed.port}"))
    assert refused(_without_client_cert(certs_dir, routed.port))


@pytest.mark.parametrize("who", [("viewer", "bob"), ("target", "box2")])
def test_through_a_router_nobody_poses_as_another_target(
    routed: Routed, certs_dir: Path, clients: list[HostClient], who: tuple[str, str]
) -> None:
    role, name = who
    op = host(clients, secure_config("operator", certs_dir, "alice", connect=tls(routed.port)))
    got, first = statuses(op, "box1")
    assert first.wait(TIMEOUT)
    mode = "client"
    fake = zenoh.open(secure_config(role, certs_dir, name, connect=tls(routed.port), listen=[], mode=mode))
    try:
        hits: list[str] = []

        def answer(q: zenoh.Query) -> None:
            hits.append(str(q.key_expr))
            q.reply(q.key_expr, Reply.success(99, "fake").encode())

        for topic in ("params", "deploy/**", "command/**"):
            fake.declare_queryable(f"hbox/box1/{topic}", answer)
            fake.declare_queryable(f"hbox/box3/{topic}", answer)
        fake.liveliness().declare_token("hbox/box3/alive")
        fake.put("hbox/box1/status", Status("box1", "fault", 99, "f" * 64, (), LoopStats(), 0.0).encode())
        n = len(got)
        assert wait_until(lambda: len(got) >= n + 3)
        assert all(st.revision == 1 for st in got)  # only the real target's statuses
        assert op.list_targets(timeout=0.5) == ["box1"]
        with pytest.raises(TargetNotFoundError):
            op.command("box3", "start")
        # every reply to box1's deploy comes from the real target (a fake reply would say revision 99)
        replies = list(
            op._session.get("hbox/box1/deploy/alice", payload=Deploy("", "alice").encode(), timeout=1.0)
        )
        assert [Reply.decode(r.ok.payload.to_bytes()).revision for r in replies if r.ok is not None] == [2]
        assert hits == []
    finally:
        fake.close()  # type: ignore[no-untyped-call]
    if role == "target":
        # control: box2 may serve its own keys through the same router
        own = zenoh.open(secure_config(role, certs_dir, name, connect=tls(routed.port), listen=[], mode=mode))
        try:
            own.declare_queryable("hbox/box2/params", lambda q: q.reply(q.key_expr, b"box2"))
            assert wait_until(
                lambda: (
                    [
                        r.ok.payload.to_bytes()
                        for r in op._session.get("hbox/box2/params", timeout=1.0)
                        if r.ok
                    ]
                    == [b"box2"]
                )
            )
        finally:
            own.close()  # type: ignore[no-untyped-call]


@pytest.mark.parametrize("reply_allowed", [False, True])
def test_acl_drops_a_reply_even_from_an_allowed_queryable(certs_dir: Path, reply_allowed: bool) -> None:
    """ACL 'reply' is enforced on its own: a queryable allowed in, its replies not (control: allowed)."""
    port = free_port()
    acl = access_control(operators=["alice"])
    acl["rules"].append(
        {
            "id": "decl-only",
            "messages": ["declare_queryable", *(["reply"] if reply_allowed else [])],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": ["hbox/box9/**"],
        }
    )
    acl["rules"].append(
        {
            "id": "queries-out",
            "messages": ["query"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": ["hbox/box9/**"],
        }
    )
    acl["subjects"].append({"id": "bob", "cert_common_names": ["viewer:bob"]})
    acl["policies"].append({"rules": ["decl-only", "queries-out"], "subjects": ["bob"]})
    rconf = secure_config("router", certs_dir, "r1", listen=tls(port))
    rconf.insert_json5("access_control", json.dumps(acl))
    router = zenoh.open(rconf)
    opened: list[zenoh.Session] = [router]
    try:
        server = zenoh.open(secure_config("viewer", certs_dir, "bob", connect=tls(port)))
        opened.append(server)
        asked = threading.Event()

        def answer(q: zenoh.Query) -> None:
            asked.set()
            q.reply(q.key_expr, b"from bob")

        server.declare_queryable("hbox/box9/params", answer)
        alice = zenoh.open(secure_config("operator", certs_dir, "alice", connect=tls(port)))
        opened.append(alice)
        replies: list[zenoh.Reply] = []
        assert wait_until(
            lambda: asked.is_set() or bool(replies.extend(alice.get("hbox/box9/params", timeout=0.5)))
        )
        assert asked.wait(TIMEOUT)
        replies.extend(alice.get("hbox/box9/params", timeout=0.5))
        if not reply_allowed:
            assert [r.ok for r in replies if r.ok is not None] == []
        else:
            assert wait_until(
                lambda: (
                    [r.ok.payload.to_bytes() for r in alice.get("hbox/box9/params", timeout=0.5) if r.ok]
                    == [b"from bob"]
                )
            )
    finally:
        for s in reversed(opened):
            s.close()  # type: ignore[no-untyped-call]


def test_secure_config_refuses_plain_endpoints_and_missing_files(certs_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(NetworkError, match="not TLS"):
        secure_config("operator", certs_dir, "alice", connect="tcp/127.0.0.1:7447")
    with pytest.raises(certs.CertificateError, match="no such file"):
        secure_config("operator", certs_dir, "nobody")
    with pytest.raises(certs.CertificateError, match="unknown role"):
        secure_config("admin", certs_dir, "alice")


PROFILES = Path(__file__).resolve().parents[2] / "deploy" / "zenoh" / "tls"
PLACEHOLDER = "/etc/hapticbox/certs"


def _profile(name: str, certs_dir: Path, port: int, tmp_path: Path) -> zenoh.Config:
    text = (PROFILES / f"{name}.json5").read_text()
    assert PLACEHOLDER in text
    out = tmp_path / f"{name}.json5"
    out.write_text(text.replace(PLACEHOLDER, str(certs_dir)).replace("127.0.0.1:7447", f"127.0.0.1:{port}"))
    return load_config(out)


def test_the_shipped_profiles_work(certs_dir: Path, tmp_path: Path, clients: list[HostClient]) -> None:
    port = free_port()
    session = open_session(_profile("target", certs_dir, port, tmp_path))
    service = Service("box1")
    node = TargetNode(session, "box1", service, status_period=0.02)
    try:
        op = host(clients, _profile("operator", certs_dir, port, tmp_path))
        viewer = host(clients, _profile("viewer", certs_dir, port, tmp_path))
        assert op.command("box1", "start").ok
        assert viewer.get_params("box1").revision == 1
        with pytest.raises(RequestRejectedError, match="access control refused"):
            viewer.command("box1", "stop")
        assert service.calls == ["command:start"]
        assert viewer.command("box1", "estop").ok  # the shipped profiles let every role e-stop
        assert op.command("box1", "estop").ok
        assert service.calls == ["command:start", "command:estop", "command:estop"]
    finally:
        node.close()
        session.close()  # type: ignore[no-untyped-call]
    rport = free_port()
    router = open_session(_profile("router", certs_dir, rport, tmp_path))
    router.close()  # type: ignore[no-untyped-call]


@pytest.mark.parametrize(("name", "targets"), [("target", ["box1"]), ("router", ["box1", "box2"])])
def test_the_shipped_access_rules_are_the_generated_ones(
    certs_dir: Path, tmp_path: Path, name: str, targets: list[str]
) -> None:
    """deploy/zenoh/tls/*.json5 cannot drift from common/security.py: the same rules, names aside."""
    config = _profile(name, certs_dir, free_port(), tmp_path)
    shipped = json.loads(config.get_json("access_control"))
    made = access_control(targets=targets, operators=["alice"], viewers=["bob"], routers=["r1"])
    for block in ("rules", "subjects", "policies"):
        # zenoh spells out the fields left unset as null
        given = [{k: v for k, v in entry.items() if v is not None} for entry in shipped[block]]
        assert given == made[block], block
    assert (shipped["enabled"], shipped["default_permission"]) == (True, "deny")
