"""A host whose sessions are all gone is refused until a new session of it shows its token.

Issue 13: a START right after the lease holder's liveliness token vanished re-leased the dead
host (a command it had in flight, or anyone sending under its name), until the lease lapsed.
A real target (TargetDaemon, loop on a thread, on a real TargetNode) on loopback; the hosts are
real zenoh sessions: HostClient (which declares its token before its first command) and a bare
session that sends commands with no token at all (what a dead host's late query, an impostor,
or a new host whose token has not arrived yet looks like to the target).

The rule: a host never seen (no token yet) is taken, so a new host's first query may arrive
before its token; a host whose token was seen and is now gone is refused, e-stop aside, until
a token of a new session of it arrives.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator

import pytest
import zenoh
from hapticbox.common.keys import DeviceKeys
from hapticbox.common.messages import ENCODING, Command, CommandKind, Deploy, Event, Reply
from hapticbox.common.netconfig import host_config, target_config
from hapticbox.common.params import ParameterSet
from hapticbox.host.client import HostClient
from hapticbox.target.net import TargetNode
from hapticbox.target.service import TargetDaemon

BOUND = 10.0  # s, generous upper bound of every wait (each takes ms when the machine is idle)
DEVICE = "hosts1"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_until(cond: Callable[[], bool], bound: float = BOUND) -> bool:
    deadline = time.monotonic() + bound
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


class Box:
    """A real target daemon (loop on a thread) served by a real TargetNode on its own port."""

    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{_free_port()}"
        pset = ParameterSet.default().with_values(
            {"safety.heartbeat_timeout": 2.0, "loop.overrun_storm": 10000}
        )
        self.daemon = TargetDaemon(DEVICE, pset, realtime=False, in_process=True)
        self.events: list[Event] = []
        self._seq = 0
        opened: list[Callable[[], object]] = [self.daemon.close]
        try:  # a failed setup closes what it opened (a leaked loop spins a CPU for the session)
            self.session = zenoh.open(target_config(listen=self.endpoint))
            opened.append(self.session.close)
            self.node = TargetNode(self.session, DEVICE, self.daemon)
            opened.append(self.node.close)
            self.daemon.publish_event = self.events.append
            self.daemon.start()
            # a bare host session: requests with no host token behind them
            self.bare = zenoh.open(host_config(connect=[self.endpoint]))
        except BaseException:
            for close in reversed(opened):
                close()
            raise

    def send(self, kind: str, host: str) -> Reply:
        """A command sent as ``host`` from the bare session (no token)."""
        self._seq += 1
        payload = Command(CommandKind(kind), host, self._seq).encode()
        return self._get(DeviceKeys(DEVICE).command_as(host), payload)

    def deploy(self, toml: str, host: str) -> Reply:
        return self._get(DeviceKeys(DEVICE).deploy_as(host), Deploy(toml, host).encode())

    def _get(self, key: str, payload: bytes) -> Reply:
        for _ in range(50):  # until the queryable is reachable (the link may still be coming up)
            replies = list(
                self.bare.get(key, payload=payload, encoding=zenoh.Encoding(ENCODING), timeout=BOUND)
            )
            if replies:
                r = replies[0]
                sample = r.ok if r.ok is not None else r.err
                return Reply.decode(sample.payload.to_bytes())
        raise AssertionError(f"no reply on {key}")

    def client(self, host: str) -> HostClient:
        return HostClient(host_config(connect=[self.endpoint]), host_id=host)

    def close(self) -> None:
        self.bare.close()  # type: ignore[no-untyped-call]
        self.node.close()
        self.session.close()  # type: ignore[no-untyped-call]
        self.daemon.close()


@pytest.fixture
def box() -> Iterator[Box]:
    b = Box()
    yield b
    b.close()


def test_a_host_whose_sessions_are_gone_is_refused_until_a_new_token_of_it_shows(box: Box) -> None:
    # a host whose token was never seen is taken (a new host's query may beat its token)
    assert box.send("heartbeat", "carol").ok
    assert box.daemon.owner() == "carol"
    assert box.send("release", "carol").ok
    alice = box.client("alice")
    try:
        assert alice.command(DEVICE, CommandKind.HEARTBEAT).ok  # token first, then the command
        assert box.daemon.owner() == "alice"
    finally:
        alice.close()  # every session of alice is gone now: its token goes
    lost = "alice lost the control lease: its session is gone"
    assert _wait_until(lambda: lost in [e.detail for e in box.events])
    assert box.daemon.owner() == ""
    # what comes as alice now (her late start, or anyone using her name) is refused, forced or not
    for kind in ("start", "heartbeat", "reset"):
        refused = box.send(kind, "alice")
        assert not refused.ok, (kind, refused)
        assert f"{kind} refused: every session of alice is gone" in refused.message, refused.message
    # a stop only lowers the torque: it is carried out, and leases nobody
    assert box.send("stop", "alice").ok
    assert box.daemon.owner() == ""
    deploy = box.deploy(ParameterSet.default().to_toml(), "alice")
    assert not deploy.ok
    assert "deploy refused: every session of alice is gone" in deploy.message
    assert box.daemon.owner() == ""
    assert box.daemon.status().revision == 1
    assert box.send("estop", "alice").ok  # an e-stop is taken from anyone, always
    # alice comes back: once her new session's token is seen here she is taken again
    again = box.client("alice")
    try:
        # at once, as a restarted `hbox start` does: the client declares its token and sends;
        # a refusal because the target has not yet seen the token is sent again (bounded)
        assert again.command(DEVICE, CommandKind.RESET).ok
        assert "alice" not in box.daemon._gone
        assert box.daemon.owner() == "alice"
    finally:
        again.close()
