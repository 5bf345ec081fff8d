"""A live scene of a target on Zenoh: telemetry drives it, deploys reshape it.

:class:`LiveView` subscribes to a target's telemetry (each batch's last
sample goes to a :class:`~hapticbox.host.scene.driver.SceneDriver`, which
refreshes at ≥ 30 Hz whatever the loop rate) and to its events; after a
``deploy`` event it fetches the new set and lets the scene rebuild what
changed (pinion radius, spring and damper sizes follow k and b). The
meshcat server listens on loopback unless ``listen`` says otherwise and
stops with :meth:`close`.

:class:`PairView` is the same for a teleoperation's two targets on one
:class:`~hapticbox.host.scene.knobs.KnobsScene`: both knobs side by side (a
driver each, fed by that target's telemetry) and the follower's wall, redrawn
when a deploy to the follower changes its ``sim.wall``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from hapticbox.common.messages import Event
from hapticbox.common.params import ParameterSet
from hapticbox.host.client import HostClient, Subscription
from hapticbox.host.scene.builder import Scene
from hapticbox.host.scene.driver import SceneDriver
from hapticbox.host.scene.knobs import KnobsScene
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

    @property
    def frames(self) -> int:
        """Scene frames sent so far."""
        return self.driver.frames

    @property
    def error(self) -> BaseException | None:
        """The first scene update that failed (the driver then stopped), else None."""
        return self.driver.error

    def describe(self) -> str:
        return f"{self.target}, set {self.pset.name or '(unnamed)'} revision {self.revision}"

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


class PairView:
    """The two-knob scene of ``leader`` and ``follower`` (a teleoperation's targets), live."""

    def __init__(
        self,
        client: HostClient,
        leader: str,
        follower: str,
        *,
        listen: str = "127.0.0.1",
        port: int | None = None,
        rate: float = 60.0,
    ) -> None:
        self.client = client
        self.targets = {"leader": leader, "follower": follower}
        self.revisions: dict[str, int] = {}
        self.sets: dict[str, ParameterSet] = {}
        for side, target in self.targets.items():
            params = client.get_params(target)
            self.revisions[side] = params.revision
            self.sets[side] = ParameterSet.from_toml(params.toml)
        self.server = MeshcatServer(listen=listen, port=port).start()
        self._subs: list[Subscription] = []
        self._redeploy = {side: threading.Event() for side in self.targets}
        self._stop = threading.Event()
        self.drivers: dict[str, SceneDriver] = {}
        try:
            self.scene = KnobsScene(self.server.visualizer(), self.sets["leader"], self.sets["follower"])
            self.scene.build()
            for side, target in self.targets.items():
                driver = SceneDriver(self.scene.side(side), rate=rate).start()
                self.drivers[side] = driver
                self._subs.append(client.subscribe_telemetry(target, driver.submit_batch))
                self._subs.append(client.subscribe_events(target, self._on_event(side)))
        except BaseException:
            for d in self.drivers.values():
                d.stop()
            self.server.close()
            raise
        self.rebuilds = 0
        self._watcher = threading.Thread(target=self._watch, name="scene-params", daemon=True)
        self._watcher.start()

    @property
    def url(self) -> str:
        return str(self.server.web_url)

    @property
    def frames(self) -> int:
        return sum(d.frames for d in self.drivers.values())

    @property
    def error(self) -> BaseException | None:
        return next((d.error for d in self.drivers.values() if d.error is not None), None)

    @property
    def revision(self) -> str:
        """Both sides' revisions, ``leader/follower``."""
        return f"{self.revisions['leader']}/{self.revisions['follower']}"

    def describe(self) -> str:
        return ", ".join(
            f"{side} {self.targets[side]} (set {self.sets[side].name or '(unnamed)'} revision "
            f"{self.revisions[side]})"
            for side in self.targets
        ) + (
            f"; the follower's wall at {self.scene.layout.wall_angle:g} rad"
            if self.scene.layout.wall
            else "; the follower has no wall"
        )

    def _on_event(self, side: str) -> Callable[[Event], None]:
        def flag(event: Event) -> None:  # a zenoh thread: only flag it
            if event.kind == "deploy":
                self._redeploy[side].set()

        return flag

    def _watch(self) -> None:
        while not self._stop.is_set():
            self._stop.wait(0.2)
            for side, flag in self._redeploy.items():
                if not flag.is_set():
                    continue
                flag.clear()
                try:
                    params = self.client.get_params(self.targets[side])
                except Exception:
                    continue
                if params.revision != self.revisions[side]:
                    self.revisions[side] = params.revision
                    self.sets[side] = ParameterSet.from_toml(params.toml)
                    self.scene.apply_params(**{side: self.sets[side]})
                    self.rebuilds += 1

    def close(self) -> None:
        self._stop.set()
        for s in self._subs:
            s.close()
        for d in self.drivers.values():
            d.stop()
        self._watcher.join(1.0)
        self.server.close()
