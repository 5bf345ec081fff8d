"""The case-study scene on a meshcat visualizer: build it, follow the parameter set, move it.

:class:`Scene` draws the mechanism of :mod:`~hapticbox.host.scene.geometry`
under ``/meshcat/hbox`` of any ``meshcat.Visualizer`` (a live server's, or an
:class:`~hapticbox.host.scene.offline.OfflineWindow`'s), hides meshcat's grid
and axes, lays a light-grey background and places the camera in front of the
mechanism. :meth:`Scene.update` moves it for one sample ``(θ, τ)`` (sending
only the poses that changed), :meth:`Scene.apply_params` rebuilds the parts a
new parameter set changes, and :func:`static_html` renders a recorded run as
one self-contained HTML page with a meshcat animation.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from hapticbox.common.params import ParameterSet
from hapticbox.host.scene import geometry as g
from hapticbox.host.scene.geometry import COLORS, Layout, MeshData, Pose

FloatArray = npt.NDArray[np.float64]

#: the set ``hbox view --local`` runs by default: the thesis' case study (fig. 6.15).
CASE_STUDY_TOML = """\
name = "case-study-rack"
description = "Thesis 6.4 case study: knob, rack and pinion, mass, spring and damper to a wall"

[controller]
mode = "impedance"

[environment]
kind = "rack"
pinion_radius = 0.02
mass = 0.5
linear_stiffness = 500.0
linear_damping = 5.0

[estimator]
name = "kf_ca"

[safety]
watchdog = false

[sim.operator]
script = "slow-sweep"
scale = 6.0
"""

#: camera position in meshcat's rotated (Y-up) camera frame: in front (−Y), a little right and above.
CAMERA = (0.06, 0.06, 0.27)


def case_study_set() -> ParameterSet:
    return ParameterSet.from_toml(CASE_STUDY_TOML)


def _mesh_geometry(data: MeshData) -> Any:
    """A meshcat BufferGeometry with our normals (meshcat's TriangularMeshGeometry sends none)."""
    from meshcat import geometry as mg

    class NormalMesh(mg.Geometry):  # type: ignore[misc]
        def lower(self, object_data: Any) -> dict[str, Any]:
            return {
                "uuid": self.uuid,
                "type": "BufferGeometry",
                "data": {
                    "attributes": {
                        "position": mg.pack_numpy_array(data.vertices.T),
                        "normal": mg.pack_numpy_array(data.normals.T),
                    },
                    "index": mg.pack_numpy_array(data.faces.T),
                },
            }

    return NormalMesh()


def _lambert(color: int) -> Any:
    from meshcat import geometry as mg

    return mg.MeshLambertMaterial(color=color)


def _phong(color: int) -> Any:
    from meshcat import geometry as mg

    return mg.MeshPhongMaterial(color=color, shininess=40)


def _pose(
    position: tuple[float, float, float], q: tuple[float, float, float, float] | None = None
) -> FloatArray:
    return Pose(position=position, quaternion=q or (1.0, 0.0, 0.0, 0.0)).matrix()


def view_settings(vis: Any, camera: tuple[float, float, float]) -> None:
    """meshcat's grid and axes hidden, the light-grey background, the camera at ``camera`` (m, in
    meshcat's rotated Y-up camera frame)."""
    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    top, bottom = g.BACKGROUND
    vis["/Background"].set_property("top_color", list(top))
    vis["/Background"].set_property("bottom_color", list(bottom))
    vis["/Cameras/default/rotated/<object>"].set_property("position", list(camera))


_ALONG_X = g.rot_z(-math.pi / 2)  # meshcat cylinders' axis is Y: this turns it to +X


class Scene:
    """The mechanism under ``<vis>/hbox``. Thread-safe: one lock serialises every command."""

    def __init__(self, vis: Any, pset: ParameterSet | None = None, root: str = "hbox") -> None:
        self.vis = vis
        self.root = vis[root]
        self.pset = pset if pset is not None else case_study_set()
        self.layout = Layout.from_env(self.pset.environment, self.pset.safety.torque_limit)
        self._lock = threading.RLock()
        self._built: dict[str, tuple[Any, ...]] = {}
        self._sent: dict[str, Pose] = {}
        self.theta = 0.0
        self.tau = 0.0
        self.updates = 0

    # --- building ------------------------------------------------------------------
    def build(self) -> None:
        """Draw everything from scratch (view settings, every part, the pose for θ = τ = 0)."""
        with self._lock:
            view_settings(self.vis, CAMERA)
            self.root.delete()
            self._built.clear()
            self._sent.clear()
            self._build_parts(set(self.layout.parts()))
            self._update_locked(self.theta, self.tau, force=True)

    def apply_params(self, pset: ParameterSet) -> list[str]:
        """Follow a new parameter set: rebuild only the parts whose dimensions changed."""
        with self._lock:
            self.pset = pset
            self.layout = Layout.from_env(pset.environment, pset.safety.torque_limit)
            if not self._built:
                self.build()
                return sorted(self._built)
            new = self.layout.parts()
            changed = {name for name, spec in new.items() if self._built.get(name) != spec}
            if changed:
                self._build_parts(changed)
                self._sent.clear()
                self._update_locked(self.theta, self.tau, force=True)
            return sorted(changed)

    def _build_parts(self, names: set[str]) -> None:
        lay = self.layout
        cx, cy, cz = lay.centre
        self.root.set_transform(_pose((-cx, -cy, -cz)))
        builders = {
            "wall": self._wall,
            "pinion": self._pinion,
            "knob": self._knob,
            "rack": self._rack,
            "mass": self._mass,
            "spring": self._spring,
            "damper": self._damper,
            "torque": self._torque,
        }
        specs = lay.parts()
        for name in sorted(names):
            builders[name]()
            self._built[name] = specs[name]

    def _wall(self) -> None:
        from meshcat import geometry as mg

        lay = self.layout
        node = self.root["wall"]
        node.set_object(mg.Box(list(lay.wall_size)), _phong(COLORS["wall"]))
        node.set_transform(_pose(lay.wall_centre))

    def _pinion(self) -> None:
        from meshcat import geometry as mg

        lay = self.layout
        p = self.root["pinion"]
        p["body"].set_object(mg.Cylinder(lay.depth, radius=lay.r - lay.tooth_h / 2), _phong(COLORS["pinion"]))
        p["teeth"].set_object(_mesh_geometry(g.pinion_teeth(lay)), _phong(COLORS["pinion"]))
        shaft_len = lay.knob_y + lay.knob_thickness / 2 + lay.depth
        shaft = self.root["shaft"]
        shaft.set_object(mg.Cylinder(shaft_len, radius=0.004), _phong(COLORS["shaft"]))
        shaft.set_transform(_pose((0.0, shaft_len / 2 - lay.depth, 0.0)))

    def _knob(self) -> None:
        from meshcat import geometry as mg

        lay = self.layout
        k = self.root["knob"]
        k["disc"].set_object(
            mg.Cylinder(lay.knob_thickness, radius=lay.knob_radius), _lambert(COLORS["knob"])
        )
        # the white grip mark on the face towards the viewer, near the rim, so the rotation shows
        mark_geom = mg.Box([0.006, 0.002, 0.45 * lay.knob_radius])
        for i in range(3):
            a = 2 * math.pi * i / 3
            rr = 0.74 * lay.knob_radius
            mark = k[f"mark{i}"]
            mark.set_object(mark_geom, _lambert(COLORS["knob_mark"]))
            y = -lay.knob_thickness / 2 - 0.001
            mark.set_transform(_pose((rr * math.sin(a), y, rr * math.cos(a)), g.rot_y(a)))
        ring = k["ring"]
        ring.set_object(
            mg.Cylinder(lay.knob_thickness + 0.002, radius=0.45 * lay.knob_radius),
            _lambert(COLORS["knob_mark"]),
        )

    def _rack(self) -> None:
        from meshcat import geometry as mg

        lay = self.layout
        c = self.root["carriage"]
        bar = c["rack"]
        bar.set_object(mg.Box([lay.rack_len, lay.depth, lay.rack_h]), _phong(COLORS["rack"]))
        bar.set_transform(_pose((0.0, 0.0, lay.rack_z)))
        c["rack_teeth"].set_object(_mesh_geometry(g.rack_teeth(lay)), _phong(COLORS["rack"]))

    def _mass(self) -> None:
        from meshcat import geometry as mg

        lay = self.layout
        s = lay.mass_side
        m = self.root["carriage/mass"]
        m.set_object(mg.Box([s, 0.9 * s, s]), _lambert(COLORS["mass"]))
        m.set_transform(_pose((0.0, 0.0, lay.mass_z)))

    def _spring(self) -> None:
        from meshcat import geometry as mg

        lay = self.layout
        spring = self.root["spring"]
        anchor = self.root["spring_anchor"]
        plate = self.root["carriage/spring_plate"]
        if "spring" in lay.hidden:
            for node in (spring, anchor, plate):
                node.delete()
            return
        mesh = g.helix_tube(lay.spring_rest, lay.coil_radius, lay.wire_radius, lay.turns)
        spring.set_object(_mesh_geometry(mesh), _lambert(COLORS["spring"]))
        disc = mg.Cylinder(0.003, radius=lay.coil_radius * 1.4)
        anchor.set_object(disc, _phong(COLORS["plate"]))
        anchor.set_transform(_pose((lay.wall_face_x + 0.0015, 0.0, lay.spring_z), _ALONG_X))
        plate.set_object(disc, _phong(COLORS["plate"]))
        plate.set_transform(_pose((-lay.mass_side / 2 - 0.0015, 0.0, lay.spring_z), _ALONG_X))

    def _damper(self) -> None:
        from meshcat import geometry as mg

        lay = self.layout
        body = self.root["damper_body"]
        rod = self.root["carriage/damper_rod"]
        if "damper" in lay.hidden:
            body.delete()
            rod.delete()
            return
        L = lay.damper_body_len
        body.set_object(mg.Cylinder(L, radius=lay.damper_radius), _phong(COLORS["damper_body"]))
        body.set_transform(_pose((lay.wall_face_x + L / 2, 0.0, lay.damper_z), _ALONG_X))
        R = lay.damper_rod_len
        rod.set_object(mg.Cylinder(R, radius=0.35 * lay.damper_radius), _phong(COLORS["damper_rod"]))
        rod.set_transform(_pose((-lay.mass_side / 2 - R / 2, 0.0, lay.damper_z), _ALONG_X))

    def _torque(self) -> None:
        from meshcat import geometry as mg

        for name in ("torque_pos", "torque_neg"):
            arrow = self.root[f"carriage/{name}"]
            mat = _lambert(COLORS[name])
            arrow["shaft"].set_object(mg.Cylinder(1.0, radius=0.0028), mat)
            arrow["head"].set_object(mg.Cylinder(g.HEAD_LEN, radiusTop=0.0, radiusBottom=0.0075), mat)

    # --- moving ----------------------------------------------------------------------
    def update(self, theta: float, tau: float) -> int:
        """Pose the scene for knob angle θ (rad) and output torque τ (N·m); returns commands sent."""
        with self._lock:
            return self._update_locked(theta, tau, force=False)

    def _update_locked(self, theta: float, tau: float, *, force: bool) -> int:
        self.theta, self.tau = theta, tau
        sent = 0
        for path, pose in g.poses(self.layout, theta, tau).items():
            if path == "spring" and "spring" in self.layout.hidden:
                continue
            if not force and self._sent.get(path) == pose:
                continue
            self.root[path].set_transform(pose.matrix())
            self._sent[path] = pose
            sent += 1
        self.updates += 1
        return sent

    # --- animation -----------------------------------------------------------------
    def animation(self, theta: FloatArray, tau: FloatArray, fps: float = 30.0) -> Any:
        """A meshcat Animation with one frame per sample of ``theta``/``tau`` (already at ``fps``)."""
        from meshcat.animation import Animation

        frames = [g.poses(self.layout, float(a), float(b)) for a, b in zip(theta, tau, strict=True)]
        anim = Animation(default_framerate=fps)
        if not frames:
            return anim
        paths = [p for p in frames[0] if not (p == "spring" and "spring" in self.layout.hidden)]
        varying: dict[str, tuple[bool, bool, bool]] = {}
        for p in paths:
            pos = {f[p].position for f in frames}
            rot = {f[p].quaternion for f in frames}
            scl = {f[p].scale for f in frames}
            varying[p] = (len(pos) > 1, len(rot) > 1, len(scl) > 1)
        for i, f in enumerate(frames):
            with anim.at_frame(self.root, i) as frame:
                for p in paths:
                    vp, vq, vs = varying[p]
                    pose = f[p]
                    node = frame[p]
                    if vp:
                        node.set_property("position", "vector3", list(pose.position))
                    if vq:
                        node.set_property("quaternion", "quaternion", pose.js_quaternion)
                    if vs:
                        node.set_property("scale", "vector3", list(pose.scale))
        return anim


def resample(t: FloatArray, values: list[FloatArray], fps: float) -> tuple[FloatArray, list[FloatArray]]:
    """Latest sample at or before each frame time ``k/fps`` (frames over the whole run)."""
    if len(t) == 0:
        return t, [v[:0] for v in values]
    t0 = float(t[0])
    n = math.floor((float(t[-1]) - t0) * fps) + 1
    ft = t0 + np.arange(n) / fps
    idx = np.clip(np.searchsorted(t, ft, side="right") - 1, 0, len(t) - 1)
    return ft - t0, [np.asarray(v, dtype=np.float64)[idx] for v in values]


def static_html(
    run: Any,
    *,
    fps: float = 30.0,
    repetitions: int = 1,
    pset: ParameterSet | None = None,
    angle: str = "position",
    torque: str = "tau_out",
) -> str:
    """A self-contained HTML page replaying a recorded run (path or Recording) as an animation.

    The scene takes its geometry from the recording's parameter set (or
    ``pset``, or the case study); the knob follows channel ``angle`` and the
    torque arrow ``torque``. The page works offline.
    """
    from hapticbox.common.errors import RecordingError
    from hapticbox.host.recording import Recording, load
    from hapticbox.host.scene.offline import OfflineWindow, import_meshcat

    meshcat = import_meshcat()

    rec: Recording = run if isinstance(run, Recording) else load(run)
    if rec.n == 0:
        raise RecordingError(f"{rec.path.name} holds no samples: nothing to replay")
    for name in (angle, torque):
        if name not in rec.channels:
            raise RecordingError(f"{rec.path.name} has no channel {name!r}")
    if pset is None:
        pset = rec.params or case_study_set()
    window = OfflineWindow(title=f"hapticbox replay — {rec.title}")
    vis = meshcat.Visualizer(window=window)
    scene = Scene(vis, pset)
    th = np.nan_to_num(rec.channels[angle])
    ta = np.nan_to_num(rec.channels[torque])
    t = rec.channels.get("t")
    if t is None or not np.isfinite(t).all():
        rate = float(rec.attrs.get("telemetry_rate", 1000.0)) or 1000.0
        t = (rec.seq - rec.seq[0]) / rate
    _, (th_f, ta_f) = resample(np.asarray(t, dtype=np.float64), [th, ta], fps)
    scene.theta, scene.tau = float(th_f[0]), float(ta_f[0])
    scene.build()
    vis.set_animation(scene.animation(th_f, ta_f, fps), play=True, repetitions=repetitions)
    return window.get_scene()


def write_static_html(run: Any, out: str | Path, **kwargs: Any) -> Path:
    from hapticbox.common.errors import RecordingError

    html = static_html(run, **kwargs)
    path = Path(out)
    try:
        path.write_text(html, encoding="utf-8")
    except OSError as e:
        raise RecordingError(f"cannot write {str(path)!r}: {e}") from None
    return path
