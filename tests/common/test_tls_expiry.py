"""A certificate that expires closes a live link (zenoh's ``close_link_on_expiration``).

A leaf certificate valid for a few seconds (``certs.issue(valid_until=...)``), a live
mutual-TLS session between a real TargetNode and a real HostClient on loopback, and
the link observed closed after the expiry, from the other side: the host's watch on
the target's liveliness token fires, and the target sees the host's token go. A
control session with a long-lived certificate stays connected throughout. Waits are
bounded and on events.
"""

from __future__ import annotations

import datetime as dt
import socket
import threading
import time
from pathlib import Path

import pytest
import zenoh
from hapticbox.common import certs
from hapticbox.common.messages import Command, CommandKind, LoopStats, ParamsMessage, Reply, Status
from hapticbox.common.params import ParameterSet
from hapticbox.common.security import secure_config
from hapticbox.host.client import HostClient
from hapticbox.target.net import TargetNode

LIFE = 4.0  # s, the short certificate's validity from now
BOUND = 20.0  # s, upper bound of the wait for the link to close (LIFE + margin for a loaded VM)


class Service:
    """A minimal TargetService (the link, not the daemon, is under test)."""

    def __init__(self) -> None:
        self.current = ParameterSet.from_toml("")

    def params(self) -> ParamsMessage | None:
        return ParamsMessage(self.current.to_toml(), 1, self.current.hash)

    def deploy(self, toml_text: str, host_id: str = "", force: bool = False) -> Reply:
        return Reply.success(2, "deployed")

    def command(self, command: Command) -> Reply:
        return Reply.success(1, command.kind.value)

    def status(self) -> Status:
        return Status("box1", "idle", 1, self.current.hash, (), LoopStats(), time.monotonic())


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


@pytest.fixture
def certs_dir(tmp_path: Path) -> Path:
    certs.make_certs(tmp_path, targets=["box1"], operators=["alice"], days=2)
    return tmp_path


def _short(certs_dir: Path, role: str, name: str) -> dt.datetime:
    until = dt.datetime.now(dt.UTC) + dt.timedelta(seconds=LIFE)
    certs.issue(certs_dir, role, name, valid_until=until)
    return until


@pytest.mark.parametrize("expiring", ["operator", "target"])
def test_an_expiring_certificate_closes_the_live_link(certs_dir: Path, expiring: str) -> None:
    until = _short(certs_dir, "operator", "brief") if expiring == "operator" else None
    if expiring == "target":
        until = dt.datetime.now(dt.UTC) + dt.timedelta(seconds=LIFE)
        certs.issue(certs_dir, "target", "box1", valid_until=until, force=True)
    assert until is not None
    port = _free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    session = zenoh.open(secure_config("target", certs_dir, "box1", listen=endpoint))
    node = TargetNode(session, "box1", Service(), status_period=0.05)
    name = "brief" if expiring == "operator" else "alice"
    host = HostClient(secure_config("operator", certs_dir, name, connect=endpoint))
    control = (
        HostClient(secure_config("operator", certs_dir, "alice", connect=endpoint))
        if expiring == "operator"
        else None
    )
    try:
        closed = threading.Event()
        closed_at: list[dt.datetime] = []

        def on_gone(_: str) -> None:
            closed_at.append(dt.datetime.now(dt.UTC))
            closed.set()

        watch = host.watch_liveliness("box1", on_gone)
        deadline = time.monotonic() + 5.0
        while watch.received == 0 and time.monotonic() < deadline:  # the token's PUT: connected
            closed.wait(0.01)
        assert watch.received == 1
        assert not closed.is_set()
        assert host.command("box1", CommandKind.HEARTBEAT).ok  # its token reaches the target
        while name not in node._host_sessions and time.monotonic() < deadline:
            closed.wait(0.01)
        assert name in node._host_sessions
        # the link is live until the certificate runs out, then closed by zenoh
        assert closed.wait(BOUND), f"the link with the {expiring}'s expired certificate stayed open"
        assert closed_at[0] >= until - dt.timedelta(seconds=1.0), "closed before the expiry"
        deadline = time.monotonic() + 5.0
        while name in node._host_sessions and time.monotonic() < deadline:
            closed.wait(0.01)
        assert name not in node._host_sessions  # the target saw the host's session go
        if control is not None:  # a valid certificate's link is untouched
            assert control.get_params("box1").revision == 1
    finally:
        host.close()
        if control is not None:
            control.close()
        node.close()
        session.close()  # type: ignore[no-untyped-call]


def test_valid_until_must_be_aware_and_after_the_start(certs_dir: Path) -> None:
    with pytest.raises(certs.CertificateError, match="valid_until"):
        certs.issue(certs_dir, "operator", "x", valid_until=dt.datetime.now())  # naive
    with pytest.raises(certs.CertificateError, match="after the start"):
        certs.issue(certs_dir, "operator", "x", valid_until=dt.datetime.now(dt.UTC) - dt.timedelta(hours=1))
