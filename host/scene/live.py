"""A live scene of a target on Zenoh: telemetry drives it, deploys reshape it.

:class:`LiveView` subscribes to a target's telemetry (each batch's last
sample goes to a :class:`~hapticbox.host.scene.driver.SceneDriver`, which
refreshes at ≥ 30 Hz whatever the loop rate) and to its events; after a
``deploy`` event it fetches the new set and lets the scene rebuild what
changed (pinion radius, spring and damper sizes follow k and b). The
meshcat server listens on loopback unless ``listen`` says otherwise and
stops with :meth:`close`.
"""

from __future__ import annotations

import threading

from hapticbox.common.messages import Event
from hapticbox.common.params import ParameterSet
from hapticbox.host.client import HostClient, Subscription
from hapticbox.host.scene.builder import Scene
from hapticbox.host.scene.driver import SceneDriver
from hapticbox.host.scene.server import MeshcatServer


class LiveView:
    """The case-study scene of ``target``, live."""

    def __init__(
        self,
        client: HostClient,
        target: str,
        *,
        listen: str = "127.0.0.1",
        port: int | None = None,
        rate: float = 60.0,
    ) -> None:
        self.client = client
        self.target = target
        params = client.get_params(target)
        self.revision = params.revision
        self.pset = ParameterSet.from_toml(params.toml)
        self.server = MeshcatServer(listen=listen, port=port).start()
        self._subs: list[Subscription] = []
        self._redeploy = threading.Event()
        self._stop = threading.Event()
        try:
            self.scene = Scene(self.server.visualizer(), self.pset)
            self.scene.build()
            self.driver = SceneDriver(self.scene, rate=rate).start()
            self._subs.append(client.subscribe_telemetry(target, self.driver.submit_batch))
            self._subs.append(client.subscribe_events(target, self._on_event))
        except BaseException:
            self.server.close()
            raise
        self._watcher = threading.Thread(target=self._watch, name="scene-params", daemon=True)
        self._watcher.start()
        self.rebuilds = 0

    @property
    def url(self) -> str:
        return str(self.server.web_url)

    def _on_event(self, event: Event) -> None:  # a zenoh thread: only flag it
        if event.kind == "deploy":
            self._redeploy.set()

    def _watch(self) -> None:
        while not self._stop.is_set():
            if not self._redeploy.wait(0.2):
                continue
            self._redeploy.clear()
            try:
                params = self.client.get_params(self.target)
            except Exception:
                continue
            if params.revision != self.revision:
                self.revision = params.revision
                self.pset = ParameterSet.from_toml(params.toml)
                self.scene.apply_params(self.pset)
                self.rebuilds += 1

    def close(self) -> None:
        self._stop.set()
        for s in self._subs:
            s.close()
        self.driver.stop()
        self._watcher.join(1.0)
        self.server.close()
