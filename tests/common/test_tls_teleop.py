"""Teleoperation under mutual TLS: two coupled targets see each other's state through a TLS
router whose access control is the generated one; a viewer cannot publish on a teleop key, nor
can a session holding another target's certificate (the follower's own, or a third target's).

Real certificates made at test time (``hbox certs``' own function), a real zenoh router with
``secure_config("router", ...)``, two real TargetDaemons (loops in their own processes) on
TargetNodes that are TLS clients of the router, and a viewer's raw zenoh session. Waits are
bounded and on counts (the links' counters), never on bare sleeps.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
from hapticbox.common import certs
from hapticbox.common.keys import DeviceKeys
from hapticbox.common.params import ParameterSet
from hapticbox.common.security import secure_config
from hapticbox.target.net import TargetNode
from hapticbox.target.service import TargetDaemon
from hapticbox.target.teleop.link import TeleopLink
from hapticbox.target.teleop.message import encode
from hapticbox.target.teleop.slot import N_FIELDS

BOUND = 20.0  # s, upper bound of every wait (a loaded 2-core machine boots two loops)
LEAD, FOLL, OTHER = "tlead", "tfoll", "tother"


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


def teleop_set(peer: str, role: str) -> ParameterSet:
    """A coupled side's set, with room for a loaded 2-core machine (the test is not about timing)."""
    data: dict[str, Any] = {
        "loop": {"overrun_storm": 10000},
        "controller": {"mode": "teleop-position-position"},
        "safety": {"watchdog": False, "heartbeat_timeout": 2.0},
        "teleop": {"peer": peer, "role": role},
        "sim": {"operator": {"script": "release"}},
    }
    return ParameterSet.from_dict(data)


@pytest.fixture(scope="module")
def certs_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    certs.make_certs(
        d, targets=[LEAD, FOLL, OTHER], operators=["alice"], viewers=["vic"], routers=["r1"], days=2
    )
    return d


@dataclass
class Side:
    daemon: TargetDaemon
    node: TargetNode

    @property
    def link(self) -> TeleopLink:
        link = self.daemon.teleop
        assert link is not None
        return link


@dataclass
class Routed:
    port: int
    router: zenoh.Session
    lead: Side
    foll: Side


def _side(certs_dir: Path, device_id: str, pset: ParameterSet, port: int) -> Side:
    daemon = TargetDaemon(device_id, pset, realtime=True)
    daemon.start()
    config = secure_config(
        "target", certs_dir, device_id, listen=[], connect=f"tls/127.0.0.1:{port}", mode="client"
    )
    try:
        return Side(daemon, TargetNode(config, device_id, daemon))
    except BaseException:
        daemon.close()
        raise


@pytest.fixture(scope="module")
def routed(certs_dir: Path) -> Iterator[Routed]:
    port = _free_port()
    router = zenoh.open(secure_config("router", certs_dir, "r1", listen=f"tls/127.0.0.1:{port}"))
    sides: list[Side] = []
    try:
        sides.append(_side(certs_dir, LEAD, teleop_set(FOLL, "leader"), port))
        sides.append(_side(certs_dir, FOLL, teleop_set(LEAD, "follower"), port))
        yield Routed(port, router, *sides)
    finally:
        for s in reversed(sides):
            s.daemon.close()
            s.node.close(timeout=0.5)
        router.close()  # type: ignore[no-untyped-call]


def test_two_tls_targets_coupled_see_each_others_state(routed: Routed) -> None:
    for me, peer in ((routed.lead, routed.foll), (routed.foll, routed.lead)):
        n = me.link.received
        assert wait_until(lambda me=me, n=n: me.link.received > n + 100), (
            f"{me.daemon.device_id} took {me.link.received} states of {peer.daemon.device_id} "
            f"(it sent {peer.link.sent})"
        )
        # the peer's liveliness token came through the router too (the link is up on it)
        assert wait_until(lambda me=me: me.link.port.link_up)
        assert (me.link.bad, me.link.refused) == (0, 0)


def test_a_viewer_cannot_publish_on_a_teleop_key(routed: Routed, certs_dir: Path) -> None:
    """The follower takes states on hbox/tlead/teleop/state. A viewer's states there (well formed,
    at another loop rate: one that arrived would count in the follower's ``refused``) never reach
    it: the router's rules give a viewer no put. Control: a session with the leader's own
    certificate reaches the follower on that key (its garbage counts in ``bad``)."""
    foll = routed.foll.link
    key = DeviceKeys(LEAD).teleop_state
    endpoint = f"tls/127.0.0.1:{routed.port}"
    forged = encode([0.0] * N_FIELDS, 500.0)
    viewer = zenoh.open(secure_config("viewer", certs_dir, "vic", connect=endpoint))
    owner = zenoh.open(secure_config("target", certs_dir, LEAD, listen=[], connect=endpoint, mode="client"))

    def forge() -> None:
        for _ in range(50):
            viewer.put(key, forged)
        # a round trip of the viewer's own session through the router to the follower: its
        # puts, sent before on the same link, had their chance to arrive
        replies = list(viewer.get(DeviceKeys(FOLL).params, timeout=BOUND))
        assert [r.ok is not None for r in replies] == [True]

    try:
        refused = foll.refused
        forge()
        bad = foll.bad
        assert wait_until(lambda: bool(owner.put(key, b"\xc1 garbage")) or foll.bad > bad)
        forge()
        assert foll.refused == refused, f"{foll.refused - refused} of the viewer's states reached it"
    finally:
        owner.close()  # type: ignore[no-untyped-call]
        viewer.close()  # type: ignore[no-untyped-call]


@pytest.mark.parametrize("holder", [FOLL, OTHER])
def test_another_targets_certificate_cannot_publish_on_a_peers_teleop_key(
    routed: Routed, certs_dir: Path, holder: str
) -> None:
    """A session with ``holder``'s target certificate (the follower's own, or a third listed
    target's) puts well-formed states, at another loop rate, on the leader's
    hbox/tlead/teleop/state: the generated rules let a target put on its own keys only, so none
    reaches the follower (one that did would count in its ``refused``). The barrier: the same
    session's later puts on its own key reach a viewer (so the router has taken the forged ones
    off that link before), then the leader's certificate's garbage on the key reaches the follower
    (``bad``; after anything the router forwarded to it before). Control: that garbage does."""
    foll = routed.foll.link
    key = DeviceKeys(LEAD).teleop_state
    marker_key = f"{DeviceKeys(holder).prefix}/test/marker"
    endpoint = f"tls/127.0.0.1:{routed.port}"
    forged = encode([0.0] * N_FIELDS, 500.0)
    forger = zenoh.open(
        secure_config("target", certs_dir, holder, listen=[], connect=endpoint, mode="client")
    )
    viewer = zenoh.open(secure_config("viewer", certs_dir, "vic", connect=endpoint))
    owner = zenoh.open(secure_config("target", certs_dir, LEAD, listen=[], connect=endpoint, mode="client"))
    markers: list[str] = []
    sub = viewer.declare_subscriber(marker_key, lambda s: markers.append(str(s.key_expr)))
    try:
        refused, received = foll.refused, foll.received
        for _ in range(50):
            forger.put(key, forged)
        # the router took the forger's link up to here: its own-key marker reached the viewer
        assert wait_until(lambda: bool(forger.put(marker_key, b"m")) or bool(markers)), (
            f"{holder}'s marker on its own key never reached the viewer"
        )
        bad = foll.bad
        assert wait_until(lambda: bool(owner.put(key, b"\xc1 garbage")) or foll.bad > bad), (
            "the leader's certificate's put on its own teleop key never reached the follower"
        )
        assert foll.received > received  # the real leader's states still come through
        assert foll.refused == refused, f"{foll.refused - refused} of {holder}'s forged states reached it"
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
        owner.close()  # type: ignore[no-untyped-call]
        viewer.close()  # type: ignore[no-untyped-call]
        forger.close()  # type: ignore[no-untyped-call]
