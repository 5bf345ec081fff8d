"""The in-process rig: a simulated target and a host in one Python process, on loopback.

For tests and notebooks::

    from hapticbox.host.rig import Rig
    from hapticbox.common.messages import CommandKind

    with Rig() as rig:                       # target "rig" on a free loopback port
        rig.client.command(rig.device_id, CommandKind.START)
        rig.client.start_heartbeat(rig.device_id)
        ...                                  # deploy, subscribe_telemetry, get_params
        print(rig.daemon.status())

Each end has its own Zenoh session (the real stack, multicast scouting off):
the target's :class:`~hapticbox.target.net.node.TargetNode` listens on
``tcp/127.0.0.1:<port>``, the host's :class:`~hapticbox.host.client.HostClient`
connects to it. The loop runs in its own process (``loop_in_process=False``,
the default: the real-time arrangement of ``hbox-target``) or on a thread of
this one; ``clock`` is ``"realtime"`` or ``"virtual"`` (as fast as possible:
the watchdog then counts loop time, so disable it or heartbeat often).
``device="NAME[:ARG]"`` picks the backend as ``hbox-target --device`` does
(default: the set's ``[device]`` table, the simulator unless it says otherwise).
"""

from __future__ import annotations

from types import TracebackType

from hapticbox.common.errors import ParameterError
from hapticbox.common.netconfig import host_config, target_config
from hapticbox.common.params import ParameterSet
from hapticbox.host.client import HostClient
from hapticbox.host.launch import free_port as free_port
from hapticbox.target.net.node import TargetNode
from hapticbox.target.service import TargetDaemon


class Rig:
    """A target and a host, started together, closed together."""

    def __init__(
        self,
        pset: ParameterSet | None = None,
        *,
        device_id: str = "rig",
        clock: str = "realtime",
        loop_in_process: bool = False,
        port: int | None = None,
        device: str | None = None,
    ) -> None:
        if clock not in ("realtime", "virtual"):
            raise ParameterError([("clock", f"{clock!r}: must be 'realtime' or 'virtual'")])
        self.device_id = device_id
        self.pset = pset or ParameterSet.default()
        if device is not None:  # NAME[:ARG], as hbox-target --device
            from hapticbox.target.device import registry

            self.pset = registry.apply(self.pset, device)
        self.endpoint = f"tcp/127.0.0.1:{port or free_port()}"
        self.daemon = TargetDaemon(
            device_id, self.pset, realtime=clock == "realtime", in_process=loop_in_process
        )
        self.daemon.start()
        try:
            self.node = TargetNode(target_config(listen=[self.endpoint]), device_id, self.daemon)
            self.daemon.publish_telemetry = self.node.publish_telemetry
            self.daemon.publish_event = self.node.publish_event
            self.client = HostClient(host_config(connect=[self.endpoint]))
        except BaseException:
            self.daemon.close()
            raise

    def close(self) -> None:
        self.client.close()
        self.node.close()
        self.daemon.close()

    def __enter__(self) -> Rig:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
