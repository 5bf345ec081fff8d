"""The teleoperation scene on a meshcat visualizer: the leader's and the follower's knobs side by
side, each with its needle and torque bar, and the follower's wall at its angle.

:class:`KnobsScene` draws :mod:`~hapticbox.host.scene.knobs_geometry` under ``/meshcat/hbox``
(the view settings of the case-study scene: no grid or axes, a light-grey background, the camera
in front), moves one side per sample with :meth:`KnobsScene.update` (or through
:meth:`KnobsScene.side`, which a :class:`~hapticbox.host.scene.driver.SceneDriver` drives) and
follows new parameter sets with :meth:`KnobsScene.apply_params` (the wall is redrawn when the
follower's ``sim.wall`` changes). Thread-safe: one lock serialises every command.
"""

from __future__ import annotations

import threading
from typing import Any

from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.host.scene import knobs_geometry as kg
from hapticbox.host.scene.builder import _lambert, _mesh_geometry, _phong, _pose, view_settings
from hapticbox.host.scene.geometry import Pose

#: camera position in meshcat's rotated (Y-up) camera frame: in front of both knobs, a little above.
CAMERA = (0.0, 0.04, 0.34)


class _Side:
    """One side of a :class:`KnobsScene`, as a SceneDriver's ``Updatable``."""

    def __init__(self, scene: KnobsScene, name: str) -> None:
        self.scene = scene
        self.name = name

    def update(self, theta: float, tau: float) -> int:
        return self.scene.update(self.name, theta, tau)


class KnobsScene:
    """Both knobs and the follower's wall under ``<vis>/hbox``."""

    def __init__(self, vis: Any, leader: ParameterSet, follower: ParameterSet, root: str = "hbox") -> None:
        self.vis = vis
        self.root = vis[root]
        self.sets = {"leader": leader, "follower": follower}
        self.layout = kg.KnobsLayout.from_sets(leader, follower)
        self._lock = threading.RLock()
        self._built: dict[str, tuple[float, ...]] = {}
        self._sent: dict[str, Pose] = {}
        self.samples: dict[str, tuple[float, float]] = {s: (0.0, 0.0) for s in kg.SIDES}
        self.updates = 0

    def side(self, name: str) -> _Side:
        """What a SceneDriver of ``name`` (``leader`` or ``follower``) updates."""
        if name not in kg.SIDES:
            raise ParameterError([("side", f"{name!r}: must be one of {', '.join(kg.SIDES)}")])
        return _Side(self, name)

    # --- building ------------------------------------------------------------------
    def build(self) -> None:
        """Draw everything from scratch (view settings, both knobs, the wall, the torque bars)."""
        with self._lock:
            view_settings(self.vis, CAMERA)
            self.root.delete()
            self._built.clear()
            self._sent.clear()
            self._build_parts(set(self.layout.parts()))
            self._update_locked(force=True)

    def apply_params(
        self, leader: ParameterSet | None = None, follower: ParameterSet | None = None
    ) -> list[str]:
        """Follow new sets (either side's): rebuild only the parts whose dimensions changed."""
        with self._lock:
            if leader is not None:
                self.sets["leader"] = leader
            if follower is not None:
                self.sets["follower"] = follower
            self.layout = kg.KnobsLayout.from_sets(self.sets["leader"], self.sets["follower"])
            if not self._built:
                self.build()
                return sorted(self._built)
            changed = {n for n, spec in self.layout.parts().items() if self._built.get(n) != spec}
            if changed:
                self._build_parts(changed)
                self._sent.clear()
                self._update_locked(force=True)
            return sorted(changed)

    def _build_parts(self, names: set[str]) -> None:
        builders = {"knobs": self._knobs, "wall": self._wall, "torque": self._torque}
        specs = self.layout.parts()
        for name in sorted(names):
            builders[name]()
            self._built[name] = specs[name]

    def _knobs(self) -> None:
        from meshcat import geometry as mg

        lay = self.layout
        for side in kg.SIDES:
            k = self.root[f"{side}/knob"]
            # meshcat's cylinder axis is Y: the shaft's, as the case-study knob's
            k["disc"].set_object(
                mg.Cylinder(lay.knob_thickness, radius=lay.knob_radius), _lambert(kg.COLORS[side])
            )
            k["hub"].set_object(
                mg.Cylinder(lay.knob_thickness + 0.002, radius=0.2 * lay.knob_radius),
                _phong(kg.COLORS["hub"]),
            )
            needle = k["needle"]
            needle.set_object(mg.Box([0.005, 0.003, lay.needle_len]), _lambert(kg.COLORS["needle"]))
            needle.set_transform(_pose((0.0, -lay.knob_thickness / 2 - 0.002, lay.needle_len / 2)))

    def _wall(self) -> None:
        lay = self.layout
        node = self.root["follower/wall"]
        if not lay.wall:
            node.delete()
            return
        cx, cy, cz = lay.centre("follower")
        node.set_transform(_pose((cx, cy, cz)))
        node["block"].set_object(_mesh_geometry(kg.wall_mesh(lay)), _phong(kg.COLORS["wall"]))
        node["face"].set_object(_mesh_geometry(kg.wall_face_mesh(lay)), _phong(kg.COLORS["wall_face"]))

    def _torque(self) -> None:
        from meshcat import geometry as mg

        for side in kg.SIDES:
            for name in ("torque_pos", "torque_neg"):
                bar = self.root[f"{side}/{name}"]
                bar.set_object(mg.Box([1.0, 0.01, 0.008]), _lambert(kg.COLORS[name]))

    # --- moving ----------------------------------------------------------------------
    def update(self, side: str, theta: float, tau: float) -> int:
        """Pose ``side``'s knob for angle θ (rad) and its torque bar for τ_out (N·m); returns
        the commands sent (only the poses that changed)."""
        with self._lock:
            if side not in self.samples:
                raise ParameterError([("side", f"{side!r}: must be one of {', '.join(kg.SIDES)}")])
            self.samples[side] = (float(theta), float(tau))
            return self._update_locked(force=False)

    def _update_locked(self, *, force: bool) -> int:
        sent = 0
        for path, pose in kg.knob_poses(self.layout, self.samples).items():
            if not force and self._sent.get(path) == pose:
                continue
            self.root[path].set_transform(pose.matrix())
            self._sent[path] = pose
            sent += 1
        self.updates += 1
        return sent
