"""Under mutual TLS the sender's name is its certificate's: alice cannot act as bob.

Real certificates made at test time, a real target (TargetDaemon with its loop on a
thread) on a real TargetNode over a TLS session on loopback, real HostClients and raw
zenoh sessions. A deploy or command names its sender in its key
(``hbox/<id>/command/<name>``); the target's access control lets ``operator:alice``
query only ``.../alice`` keys, and the target refuses a payload that names another host.
Waits are bounded and on events or counts.
"""

from __future__ import annotations

import queue
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from hapticbox.common import certs
from hapticbox.common.errors import ParameterError, RequestRejectedError
from hapticbox.common.keys import DeviceKeys
from hapticbox.common.messages import ENCODING, Command, CommandKind, Deploy, Event, Reply
from hapticbox.common.params import ParameterSet
from hapticbox.common.security import secure_config
from hapticbox.host.client import HostClient
from hapticbox.target.net import TargetNode
from hapticbox.target.service import TargetDaemon

BOUND = 10.0  # s, upper bound of every wait
KEYS = DeviceKeys("box1")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


@pytest.fixture(scope="module")
def certs_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    certs.make_certs(d, targets=["box1"], operators=["alice", "bob"], viewers=["vic"], days=2)
    return d


class Box:
    def __init__(self, certs_dir: Path) -> None:
        self.port = _free_port()
        self.endpoint = f"tls/127.0.0.1:{self.port}"
        self.daemon = TargetDaemon("box1", ParameterSet.default(), realtime=False, in_process=True)
        self.events: queue.SimpleQueue[Event] = queue.SimpleQueue()
        self.seen: list[Event] = []
        self.session = zenoh.open(secure_config("target", certs_dir, "box1", listen=self.endpoint))
        # the node is handed a session, so it is told that names in keys are certificates'
        # (from a config it reads that itself: test_the_node_reads_from_its_config_...)
        self.node = TargetNode(self.session, "box1", self.daemon, identified=True)
        self.daemon.publish_event = self._event
        self.daemon.start()

    def _event(self, e: Event) -> None:
        self.seen.append(e)
        self.events.put(e)

    def wait_event(self, kind: str, text: str) -> Event:
        deadline = time.monotonic() + BOUND
        while (left := deadline - time.monotonic()) > 0:
            try:
                e = self.events.get(timeout=min(left, 0.05))
            except queue.Empty:
                continue
            if e.kind == kind and text in e.detail:
                return e
        raise AssertionError(f"no {kind} event with {text!r}: {self.seen}")

    def close(self) -> None:
        self.node.close()
        self.session.close()  # type: ignore[no-untyped-call]
        self.daemon.close()


@pytest.fixture
def box(certs_dir: Path) -> Iterator[Box]:
    b = Box(certs_dir)
    yield b
    b.close()


def _raw(certs_dir: Path, role: str, name: str, box: Box) -> zenoh.Session:
    return zenoh.open(secure_config(role, certs_dir, name, connect=box.endpoint))


def _get(session: zenoh.Session, key: str, payload: bytes) -> list[zenoh.Reply]:
    return list(session.get(key, payload=payload, encoding=zenoh.Encoding(ENCODING), timeout=1.0))


def _unchanged(box: Box, revision: int, digest: str) -> None:
    status = box.daemon.status()
    assert (status.revision, status.param_hash, status.state, status.owner) == (revision, digest, "idle", "")


def test_alice_cannot_command_or_deploy_as_bob(box: Box, certs_dir: Path) -> None:
    before = box.daemon.status()
    stiff = ParameterSet.default().with_values({"environment.stiffness": 3.0}).to_toml()
    alice = _raw(certs_dir, "operator", "alice", box)
    try:
        # control: the same session reaches the target (params), so silence below is the ACL
        assert [r.ok is not None for r in alice.get(KEYS.params, timeout=2.0)] == [True]
        # bob's keys: the access control drops the query on the way in, no reply at all
        assert _get(alice, KEYS.command_as("bob"), Command(CommandKind.START, "bob", 1).encode()) == []
        assert _get(alice, KEYS.deploy_as("bob"), Deploy(stiff, "bob", True).encode()) == []
        # the bare key (the payload names the host) is open to nobody under TLS
        assert _get(alice, KEYS.command, Command(CommandKind.START, "bob", 2).encode()) == []
        # alice's own key with bob's name in the payload: refused by the target
        (r,) = _get(alice, KEYS.command_as("alice"), Command(CommandKind.START, "bob", 3).encode())
        assert r.err is not None
        msg = Reply.decode(r.err.payload.to_bytes()).message
        assert "as 'alice', but its host_id says 'bob'" in msg
        (r,) = _get(alice, KEYS.deploy_as("alice"), Deploy(stiff, "bob", True).encode())
        assert r.err is not None
        # a wildcard in the name chunk names nobody: dropped or refused, never taken
        for reply in _get(alice, "hbox/box1/command/*", Command(CommandKind.START, "bob", 4).encode()):
            assert reply.ok is None
    finally:
        alice.close()  # type: ignore[no-untyped-call]
    _unchanged(box, before.revision, before.param_hash)
    assert not [e for e in box.seen if e.kind in ("start", "deploy", "lease")]


def test_a_client_may_not_claim_another_name_than_its_certificate(box: Box, certs_dir: Path) -> None:
    config = secure_config("operator", certs_dir, "alice", connect=box.endpoint)
    with pytest.raises(ParameterError, match="host_id: 'bob' is not the name in this TLS config's"):
        HostClient(config, host_id="bob")
    with HostClient(config) as client:
        assert client.host_id == "alice"  # taken from the certificate


def test_alice_as_alice_works_and_events_name_the_certificate(box: Box, certs_dir: Path) -> None:
    stiff = ParameterSet.default().with_values({"environment.stiffness": 3.0}).to_toml()
    with HostClient(secure_config("operator", certs_dir, "alice", connect=box.endpoint)) as alice:
        assert alice.deploy("box1", stiff).revision == 2
        assert box.wait_event("lease", "alice took the control lease")
        assert box.wait_event("deploy", "from alice").detail.startswith("revision 2")
        assert alice.command("box1", CommandKind.HEARTBEAT).ok
        assert box.daemon.status().owner == "alice"
        # bob, another operator, is refused by the lease (not by the ACL: his own key)
        with HostClient(secure_config("operator", certs_dir, "bob", connect=box.endpoint)) as bob:
            refused = bob.command("box1", CommandKind.STOP, check=False)
            assert not refused.ok
            assert "alice holds the control lease" in refused.message
            assert bob.command("box1", CommandKind.ESTOP).ok  # anyone e-stops
        # the token went through the target's access control: alice's session is known
        assert box.node._host_sessions.get("alice") == {str(alice._session.zid())}
        # bob's session closed: its token goes (its liveliness DELETE arrives asynchronously)
        deadline = time.monotonic() + 20.0
        while "bob" in box.node._host_sessions:
            assert time.monotonic() < deadline, "bob's token did not go within 20 s"
            time.sleep(0.01)
    # alice's session closed: the lease goes at once, with an event
    box.wait_event("lease", "alice lost the control lease: its session is gone")
    assert box.daemon.owner() == ""


def test_an_operator_cannot_hold_another_operators_token(box: Box, certs_dir: Path) -> None:
    bob = _raw(certs_dir, "operator", "bob", box)
    try:
        fake = bob.liveliness().declare_token(KEYS.host_token("alice", "ab12"))
        own = bob.liveliness().declare_token(KEYS.host_token("bob", "cd34"))
        # one session, one link: bob's own token arrives after the fake one was dropped
        deadline = time.monotonic() + BOUND
        while "bob" not in box.node._host_sessions and time.monotonic() < deadline:
            threading.Event().wait(0.01)
        assert box.node._host_sessions.get("bob") == {"cd34"}
        assert "alice" not in box.node._host_sessions
        fake.undeclare()  # type: ignore[no-untyped-call]
        own.undeclare()  # type: ignore[no-untyped-call]
    finally:
        bob.close()  # type: ignore[no-untyped-call]


def test_a_viewer_neither_commands_nor_holds_a_token(box: Box, certs_dir: Path) -> None:
    with HostClient(secure_config("viewer", certs_dir, "vic", connect=box.endpoint)) as vic:
        with pytest.raises(RequestRejectedError, match="access control refused"):
            vic.command("box1", CommandKind.START)
        assert vic.command("box1", CommandKind.ESTOP).ok
        box.wait_event("estop", "from vic")
        assert box.node._host_sessions == {}


def _estop_event(box: Box, words: str) -> Event:
    return box.wait_event("estop", words)


def test_alices_estop_shows_alice_whatever_the_payload_says(box: Box, certs_dir: Path) -> None:
    alice = _raw(certs_dir, "operator", "alice", box)
    try:
        # on her own key with bob's name in the payload: taken (an e-stop always acts), as alice's
        (r,) = _get(alice, KEYS.estop_as("alice"), Command(CommandKind.ESTOP, "bob", 1).encode())
        assert r.ok is not None
        assert Reply.decode(r.ok.payload.to_bytes()).ok
        e = _estop_event(box, "from alice")
        assert e.detail == "from alice (its payload says 'bob')"
        # bob's key is not alice's to use: the access control drops it, no reply at all
        assert _get(alice, KEYS.estop_as("bob"), Command(CommandKind.ESTOP, "bob", 2).encode()) == []
        # the bare key is open to every role (an e-stop is never refused), its name a claim
        (r,) = _get(alice, KEYS.estop, Command(CommandKind.ESTOP, "bob", 3).encode())
        assert r.ok is not None
        assert _estop_event(box, "from bob").detail == "from bob (a claim: sent on the bare key)"
    finally:
        alice.close()  # type: ignore[no-untyped-call]
    assert not [e for e in box.seen if e.kind == "estop" and e.detail.startswith("from bob (its")]


def test_hosts_estop_on_their_own_key_and_the_event_names_the_certificate(box: Box, certs_dir: Path) -> None:
    for role, name in (("operator", "bob"), ("viewer", "vic")):
        with HostClient(secure_config(role, certs_dir, name, connect=box.endpoint)) as host:
            assert host.command("box1", CommandKind.ESTOP).ok
        assert _estop_event(box, f"from {name}").detail == f"from {name}"


def test_the_node_reads_from_its_config_whether_names_are_certificates(certs_dir: Path) -> None:
    from hapticbox.common.netconfig import target_config
    from hapticbox.common.security import acl_facts

    port = _free_port()
    assert acl_facts(secure_config("target", certs_dir, "box1", listen=f"tls/127.0.0.1:{port}")).enabled
    assert not acl_facts(target_config(listen=[f"tcp/127.0.0.1:{port}"])).enabled
