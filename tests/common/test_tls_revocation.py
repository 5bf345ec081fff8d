"""Revocation: ``hbox certs DIR --revoke NAME`` locks a lost laptop's certificate out.

Real certificates made at test time (each test its own directory), real zenoh TLS sessions on
loopback, a real TargetDaemon (its loop on a thread) behind a real TargetNode, real
HostClients. The revoked operator connects with its still valid certificate (an attacker's
laptop does not ask ``verify_certificate``). Waits are bounded and on events or counts.
"""

from __future__ import annotations

import json
import queue
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh
from hapticbox.common import certs
from hapticbox.common.errors import RequestRejectedError, TargetNotFoundError
from hapticbox.common.keys import DeviceKeys
from hapticbox.common.messages import Command, CommandKind, Event, LoopStats, ParamsMessage, Reply, Status
from hapticbox.common.netconfig import host_config, target_config
from hapticbox.common.params import ParameterSet
from hapticbox.common.security import access_control, acl_facts, secure_config
from hapticbox.host.cli.main import main
from hapticbox.host.client import HostClient
from hapticbox.target.net import TargetNode
from hapticbox.target.service import TargetDaemon
from hapticbox.target.teleop.link import TeleopLink
from hapticbox.target.teleop.message import encode
from hapticbox.target.teleop.slot import N_FIELDS, T, TeleopPort

BOUND = 10.0  # s, upper bound of every wait


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


def wait_until(predicate: Callable[[], bool], timeout: float = BOUND) -> bool:
    deadline = time.monotonic() + timeout
    tick = threading.Event()
    while not predicate():
        if time.monotonic() > deadline:
            return predicate()
        tick.wait(0.005)
    return True


@pytest.fixture
def certs_dir(tmp_path: Path) -> Path:
    d = tmp_path / "certs"
    certs.make_certs(d, targets=["box1"], operators=["alice", "bob"], viewers=["vic"], routers=["r1"], days=2)
    return d


def _revoke_bob(certs_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["certs", str(certs_dir), "--revoke", "operator:bob"]) == 0
    assert "revoked operator:bob" in capsys.readouterr().out


class Box:
    """A target on a TLS node built from ``config`` (so the node reads its own deny list)."""

    def __init__(self, config: zenoh.Config) -> None:
        self.daemon = TargetDaemon("box1", ParameterSet.default(), realtime=False, in_process=True)
        self.events: queue.SimpleQueue[Event] = queue.SimpleQueue()
        self.seen: list[Event] = []
        self.daemon.publish_event = self._event
        self.daemon.start()
        try:
            self.node = TargetNode(config, "box1", self.daemon)
        except BaseException:  # a failed setup must not leave the loop spinning for the session
            self.daemon.close()
            raise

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
        self.daemon.close()


def _stiff() -> str:
    return ParameterSet.default().with_values({"environment.stiffness": 3.0}).to_toml()


def _client(certs_dir: Path, name: str, endpoint: str) -> HostClient:
    # verify=False: a lost laptop's certificate is still valid, its holder does not check the list
    return HostClient(secure_config("operator", certs_dir, name, connect=endpoint, verify=False), timeout=2.0)


def test_the_revocation_list_goes_into_the_generated_access_control(
    certs_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _revoke_bob(certs_dir, capsys)
    entry = json.loads((certs_dir / certs.REVOKED).read_text())["revoked"]
    assert [e["cn"] for e in entry] == ["operator:bob"]
    assert len(entry[0]["sha256"]) == 64
    assert certs.revoked_in(certs_dir) == {"operator:bob"}
    config = secure_config("target", certs_dir, "box1")
    acl = json.loads(config.get_json("access_control"))
    allowed = [cn for s in acl["subjects"] if s["id"] != "revoked" for cn in s["cert_common_names"]]
    assert "operator:bob" not in allowed
    assert "operator:alice" in allowed
    assert acl_facts(config).revoked == {"operator:bob"}
    # a name left in an allow list by hand is still locked out: the deny rule covers everything
    made = access_control(operators=["alice", "bob"], revoked={"operator:bob"})
    assert {s["id"] for s in made["subjects"]} == {"operator-alice", "revoked"}
    (deny,) = [r for r in made["rules"] if r["permission"] == "deny"]
    assert (deny["key_exprs"], sorted(deny["flows"])) == (["hbox/**"], ["egress", "ingress"])
    # bob's own node refuses to start on the revoked certificate; a new one needs a new name
    with pytest.raises(certs.CertificateError, match=r"operator:bob is revoked"):
        secure_config("operator", certs_dir, "bob")
    with pytest.raises(certs.CertificateError, match=r"operator:bob is revoked .* needs a new name"):
        certs.make_certs(certs_dir, operators=["bob"], force=True)
    assert main(["certs", str(certs_dir), "--revoke", "bob"]) == 0  # again: nothing new
    assert "bob: already revoked" in capsys.readouterr().out
    assert main(["certs", str(certs_dir), "--revoke", "carol"]) == 2
    assert "--revoke 'carol': no certificate of that name" in capsys.readouterr().err


def test_a_revoked_operator_can_no_longer_deploy_or_command_the_others_still_can(
    certs_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _revoke_bob(certs_dir, capsys)
    port = _free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    box = Box(secure_config("target", certs_dir, "box1", listen=endpoint))
    try:
        with _client(certs_dir, "bob", endpoint) as bob, _client(certs_dir, "alice", endpoint) as alice:
            # bob's valid certificate still passes the TLS handshake; the deny list drops everything,
            # the target's liveliness token too: for bob there is no target
            with pytest.raises(TargetNotFoundError, match="no target 'box1'"):
                bob.deploy("box1", _stiff())
            with pytest.raises(TargetNotFoundError, match="no target 'box1'"):
                bob.command("box1", CommandKind.START)
            assert bob.list_targets(timeout=0.5) == []
            assert wait_until(lambda: alice.list_targets(timeout=0.5) == ["box1"])  # control
            assert box.daemon.status().revision == 1
            assert alice.deploy("box1", _stiff()).revision == 2
            assert alice.command("box1", CommandKind.HEARTBEAT).ok
            box.wait_event("deploy", "from alice")
            assert box.daemon.status().owner == "alice"
    finally:
        box.close()


def test_behind_a_stale_router_the_target_refuses_the_revoked_name_itself(
    certs_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The router's rules were made before the revocation (it was not restarted): it still lets
    bob through. The target, restarted with the list, refuses his deploys, commands and host
    token by the name in their keys (which the router's rules still bind to his certificate);
    his e-stop still acts, and says so."""
    port = _free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = zenoh.open(secure_config("router", certs_dir, "r1", listen=endpoint))
    _revoke_bob(certs_dir, capsys)
    box = Box(secure_config("target", certs_dir, "box1", listen=[], connect=endpoint, mode="client"))
    try:
        with _client(certs_dir, "bob", endpoint) as bob, _client(certs_dir, "alice", endpoint) as alice:
            assert wait_until(lambda: bob.list_targets(timeout=0.5) == ["box1"])  # the stale router
            with pytest.raises(RequestRejectedError, match="operator:bob is revoked"):
                bob.deploy("box1", _stiff())
            with pytest.raises(RequestRejectedError, match="operator:bob is revoked"):
                bob.command("box1", CommandKind.START)
            assert box.daemon.status().revision == 1
            assert box.daemon.owner() == ""
            assert alice.deploy("box1", _stiff()).revision == 2
            assert alice.command("box1", CommandKind.HEARTBEAT).ok
            assert box.daemon.owner() == "alice"
            # alice's host token came through, bob's (declared with his first request) did not
            assert wait_until(lambda: "alice" in box.node._host_sessions)
            assert "bob" not in box.node._host_sessions
            assert bob.command("box1", CommandKind.ESTOP).ok  # an e-stop always acts
            e = box.wait_event("estop", "from bob")
            assert e.detail == "from bob (a revoked certificate: the e-stop still acts)"
    finally:
        box.close()
        router.close()  # type: ignore[no-untyped-call]


class _Coupled:
    """A TargetService that couples a real TeleopLink over the node's session (no loop)."""

    def __init__(self) -> None:
        self.teleop: TeleopLink | None = None
        self.events: list[str] = []
        self.pset = ParameterSet.from_dict(
            {
                "controller": {"mode": "teleop-position-position"},
                "teleop": {"peer": "tlead", "role": "follower"},
            }
        )

    def params(self) -> ParamsMessage | None:
        return ParamsMessage(self.pset.to_toml(), 1, self.pset.hash)

    def deploy(self, toml_text: str, host_id: str = "", force: bool = False) -> Reply:
        return Reply.failure("not here")

    def command(self, command: Command) -> Reply:
        return Reply.failure("not here")

    def status(self) -> Status:
        return Status("tfoll", "idle", 1, self.pset.hash, (), LoopStats(), 0.0)

    def attach_teleop(self, session: zenoh.Session) -> None:
        self.teleop = TeleopLink(
            session, "tfoll", TeleopPort(), on_event=self.events.append, on_peer_estop=lambda peer: None
        )
        self.teleop.configure(self.pset)


@pytest.mark.parametrize("revoked", [True, False])
def test_a_revoked_targets_teleop_states_are_refused(revoked: bool) -> None:
    """The node hands its deny list's targets to the teleop link (control: not revoked, taken)."""
    port = _free_port()
    service = _Coupled()
    cns = ["target:tlead"] if revoked else []
    node = TargetNode(target_config(listen=[f"tcp/127.0.0.1:{port}"]), "tfoll", service, revoked=cns)
    peer = zenoh.open(host_config(connect=f"tcp/127.0.0.1:{port}"))
    try:
        link = service.teleop
        assert link is not None
        fields: list[Any] = [0.0] * N_FIELDS
        seq = [0]

        def publish() -> bool:
            seq[0] += 1
            fields[T] = seq[0] * 0.001
            peer.put(DeviceKeys("tlead").teleop_state, encode(fields, 1000.0))
            return link.received + link.refused > 0

        # the token first: by the time a state has come through, it has had its chance too
        token = peer.liveliness().declare_token(DeviceKeys("tlead").alive)
        assert wait_until(publish)
        if revoked:
            assert link.received == 0
            said = "teleop: peer tlead refused: its certificate is revoked; no coupling"
            assert wait_until(lambda: said in service.events)
            assert not link.port.link_up  # its liveliness token never raises the link
        else:
            assert link.refused == 0
            assert wait_until(lambda: link.port.link_up)
        token.undeclare()  # type: ignore[no-untyped-call]
    finally:
        peer.close()  # type: ignore[no-untyped-call]
        node.close()
        if service.teleop is not None:
            service.teleop.close()
