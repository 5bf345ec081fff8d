"""Helpers for the TargetNode tests: a fake service, free loopback ports, real zenoh sessions.

Everything runs on 127.0.0.1 with multicast scouting off; each test gets its
own port (a socket bound to port 0 first), so tests never see each other.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pytest
import zenoh
from hapticbox.common.errors import ParameterError
from hapticbox.common.messages import Command, CommandKind, LoopStats, ParamsMessage, Reply, Status
from hapticbox.common.netconfig import host_config, target_config
from hapticbox.common.params import ParameterSet
from hapticbox.target.net import TargetNode

DEVICE = "box1"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def wait_until(predicate: Callable[[], bool], timeout: float = 2.0, step: float = 0.005) -> bool:
    """Poll ``predicate`` until true or ``timeout`` s pass; the last value."""
    deadline = time.monotonic() + timeout
    done = threading.Event()
    while not predicate():
        if time.monotonic() > deadline:
            return predicate()
        done.wait(step)
    return True


@dataclass
class FakeService:
    """An in-process TargetService: validates with ParameterSet.from_toml, records calls."""

    device_id: str = DEVICE
    calls: list[tuple[str, object]] = field(default_factory=list)
    heartbeats: int = 0
    revision: int = 1
    fail_with: Exception | None = None
    block: threading.Event | None = None
    state: str = "inactive"

    def __post_init__(self) -> None:
        self.current = ParameterSet.from_toml("")
        self.lock = threading.Lock()
        self.heartbeat_seen = threading.Event()

    def params(self) -> ParamsMessage | None:
        with self.lock:
            self.calls.append(("params", None))
            return ParamsMessage(self.current.to_toml(), self.revision, self.current.hash)

    def deploy(self, toml_text: str, host_id: str = "", force: bool = False) -> Reply:
        with self.lock:
            self.calls.append(("deploy", toml_text))
            try:
                new = ParameterSet.from_toml(toml_text)
            except ParameterError as exc:
                return Reply.from_parameter_error(exc, self.revision)
            self.current = new
            self.revision += 1
            return Reply.success(self.revision, "deployed")

    def command(self, command: Command) -> Reply:
        if self.block is not None:
            self.block.wait(5.0)
        if self.fail_with is not None:
            raise self.fail_with
        with self.lock:
            self.calls.append(("command", command))
            if command.kind is CommandKind.HEARTBEAT:
                self.heartbeats += 1
                self.heartbeat_seen.set()
                return Reply.success(self.revision)
            if command.kind is CommandKind.START and self.state == "fault":
                return Reply.failure("cannot start: faulted", revision=self.revision)
            self.state = {"start": "active", "stop": "inactive", "estop": "fault", "reset": "inactive"}.get(
                command.kind.value, self.state
            )
            return Reply.success(self.revision, self.state)

    def status(self) -> Status:
        with self.lock:
            return Status(
                self.device_id,
                self.state,
                self.revision,
                self.current.hash,
                (),
                LoopStats(),
                time.monotonic(),
            )

    def request_calls(self) -> list[tuple[str, object]]:
        """The deploy and command calls (params reads excluded)."""
        with self.lock:
            return [c for c in self.calls if c[0] != "params"]


@dataclass
class Rig:
    """A target session with a node, and a raw host-side client session connected to it."""

    port: int
    service: FakeService
    node: TargetNode
    target: zenoh.Session
    host: zenoh.Session


@pytest.fixture
def rig() -> Iterator[Rig]:
    port = free_port()
    target = zenoh.open(target_config(listen=endpoint(port)))
    service = FakeService()
    node = TargetNode(target, DEVICE, service, telemetry_queue=4096)
    host = zenoh.open(host_config(connect=endpoint(port)))
    try:
        yield Rig(port, service, node, target, host)
    finally:
        node.close()
        host.close()  # type: ignore[no-untyped-call]
        target.close()  # type: ignore[no-untyped-call]
