"""Geometry of the case-study scene (thesis fig. 6.15), independent of meshcat.

The mechanism lies in the world X–Z plane (Z up), seen from −Y: a knob and a
pinion on one shaft along Y, the pinion under a rack along X that carries the
yellow mass; a spring (above) and a damper (below) tie the mass to a wall on
the left. All sizes are metres, at physical scale, so the rack moves exactly
``x = r·θ``.

Sizes follow the environment of the parameter set through the equivalent
linear values: for ``kind = "rack"`` the mass ``m``, spring ``K`` and damper
``c`` themselves; for a disk (or wall) ``m = I/r²``, ``K = k/r²``,
``c = b/r²`` (the rack the knob would feel the same through the pinion).
The spring's coil and wire grow with ``K``, the damper's bore with ``c``, the
mass's cube with ``m`` (all as fourth or cube roots, clamped, so extreme sets
stay drawable); a zero ``K`` or ``c`` hides that element.

:func:`poses` turns a sample ``(θ, τ)`` into the pose of every moving part.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from hapticbox.common.params import EnvironmentParams

FloatArray = npt.NDArray[np.float64]

#: colours (0xRRGGBB), chosen far apart in hue so a screenshot can be classified.
COLORS = {
    "mass": 0xFFD200,  # yellow
    "spring": 0x12B548,  # green
    "knob": 0x1F4FE0,  # blue (the thesis' blue-white knob)
    "knob_mark": 0xFFFFFF,
    "pinion": 0x5F6368,
    "rack": 0x9AA0A6,
    "wall": 0x8D6E63,
    "damper_body": 0x3C4043,
    "damper_rod": 0xDADCE0,
    "plate": 0x80868B,
    "shaft": 0x80868B,
    "torque_pos": 0xE53935,  # red: τ_out > 0 pushes the mass to +x
    "torque_neg": 0x9C27B0,  # purple: τ_out < 0
}
#: the background gradient (top, bottom), RGB in 0..1: light grey, so no part is confused with it.
BACKGROUND = ((0.97, 0.97, 0.97), (0.80, 0.81, 0.83))


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@dataclass(frozen=True)
class Layout:
    """Every dimension of the scene, m (derived from the environment by :meth:`from_env`)."""

    r: float  # pinion pitch radius
    mass: float  # kg (equivalent)
    stiffness: float  # N/m (equivalent)
    damping: float  # N·s/m (equivalent)
    torque_limit: float  # N·m: full-length torque arrow
    mass_side: float
    spring_rest: float  # spring length with θ = 0
    coil_radius: float
    wire_radius: float
    turns: int
    damper_radius: float
    tooth_h: float
    n_teeth: int
    rack_len: float = 0.30
    rack_h: float = 0.010
    depth: float = 0.014  # pinion and rack thickness along Y
    knob_radius: float = 0.036
    knob_thickness: float = 0.018
    wall_thickness: float = 0.010
    arrow_max: float = 0.10  # arrow length at the torque limit
    hidden: frozenset[str] = field(default_factory=frozenset)
    rest: float = 0.0  # knob angle at which the spring is at its rest length, rad (a disk's θ₀)

    @classmethod
    def from_env(cls, env: EnvironmentParams, torque_limit: float = 2.5) -> Layout:
        r = env.pinion_radius
        if env.kind == "rack":
            m, K, c = env.mass, env.linear_stiffness, env.linear_damping
        else:
            m, K, c = env.inertia / r**2, env.stiffness / r**2, env.damping / r**2
        side = _clamp(0.05 * (max(m, 1e-6) / 0.5) ** (1 / 3), 0.025, 0.10)
        coil = _clamp(0.009 * (max(K, 1e-9) / 500.0) ** 0.25, 0.004, 0.22 * side)
        wire = _clamp(0.0013 * (max(K, 1e-9) / 500.0) ** 0.25, 0.0006, 0.35 * coil)
        bore = _clamp(0.006 * (max(c, 1e-9) / 5.0) ** 0.25, 0.0025, 0.18 * side)
        pitch = 0.006
        n_teeth = int(_clamp(round(2 * math.pi * r / pitch), 8, 64))
        hidden = set()
        if K <= 0:
            hidden.add("spring")
        if c <= 0:
            hidden.add("damper")
        return cls(
            r=r,
            mass=m,
            stiffness=K,
            damping=c,
            torque_limit=torque_limit,
            mass_side=side,
            spring_rest=0.15,
            coil_radius=coil,
            wire_radius=wire,
            turns=9,
            damper_radius=bore,
            tooth_h=min(0.004, 0.3 * r),
            n_teeth=n_teeth,
            hidden=frozenset(hidden),
            rest=env.rest_angle if env.kind == "disk" else 0.0,
        )

    # --- derived positions (world, before the centring offset) -----------------------
    @property
    def rack_z(self) -> float:
        """Centre height of the rack bar (its teeth hang below, meshing at the pitch radius)."""
        return self.r + self.tooth_h / 2 + self.rack_h / 2

    @property
    def mass_z(self) -> float:
        return self.rack_z + self.rack_h / 2 + self.mass_side / 2

    @property
    def spring_z(self) -> float:
        return self.mass_z + self.mass_side / 4

    @property
    def damper_z(self) -> float:
        return self.mass_z - self.mass_side / 4

    @property
    def wall_face_x(self) -> float:
        """The wall's right face, where spring and damper are anchored."""
        return -self.mass_side / 2 - self.spring_rest

    @property
    def knob_y(self) -> float:
        """The knob sits on the shaft behind the pinion (seen from −Y)."""
        return self.depth / 2 + 0.012 + self.knob_thickness / 2

    @property
    def centre(self) -> tuple[float, float, float]:
        """Middle of the mechanism's bounding box, for the centring offset and the camera."""
        left = self.wall_face_x - self.wall_thickness
        right = self.rack_len / 2
        bottom = -self.knob_radius
        top = self.mass_z + self.mass_side / 2
        return ((left + right) / 2, 0.0, (bottom + top) / 2)

    @property
    def wall_size(self) -> tuple[float, float, float]:
        top = self.mass_z + self.mass_side / 2 + 0.02
        bottom = -self.knob_radius - 0.01
        return (self.wall_thickness, 0.08, top - bottom)

    @property
    def wall_centre(self) -> tuple[float, float, float]:
        w, _, h = self.wall_size
        bottom = -self.knob_radius - 0.01
        return (self.wall_face_x - w / 2, 0.0, bottom + h / 2)

    @property
    def damper_body_len(self) -> float:
        return 0.55 * self.spring_rest

    @property
    def damper_rod_len(self) -> float:
        return 0.62 * self.spring_rest

    def parts(self) -> dict[str, tuple[float, ...]]:
        """What each rebuildable part depends on (a part is rebuilt when its tuple changes)."""
        return {
            "pinion": (self.r, self.tooth_h, self.n_teeth, self.depth),
            "rack": (self.r, self.tooth_h, self.n_teeth, self.rack_len, self.rack_h, self.depth),
            "mass": (self.mass_side, self.rack_z),
            "spring": (
                self.spring_rest,
                self.coil_radius,
                self.wire_radius,
                self.turns,
                self.spring_z,
                "spring" in self.hidden,
            ),
            "damper": (self.damper_radius, self.damper_z, self.mass_side, "damper" in self.hidden),
            "wall": (*self.wall_size, *self.wall_centre),
            "knob": (self.knob_radius, self.knob_thickness, self.knob_y),
            "torque": (self.mass_z, self.mass_side, self.torque_limit, self.arrow_max),
        }


# --------------------------------------------------------------------------- poses
@dataclass(frozen=True)
class Pose:
    """Position (m), rotation quaternion (w, x, y, z) and scale of one node."""

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def matrix(self) -> FloatArray:
        w, x, y, z = self.quaternion
        R = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        M = np.eye(4)
        M[:3, :3] = R * np.asarray(self.scale)[None, :]
        M[:3, 3] = self.position
        return M

    @property
    def js_quaternion(self) -> list[float]:
        """three.js order: x, y, z, w."""
        w, x, y, z = self.quaternion
        return [x, y, z, w]


def rot_y(angle: float) -> tuple[float, float, float, float]:
    return (math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0)


def rot_z(angle: float) -> tuple[float, float, float, float]:
    return (math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2))


HIDDEN_SCALE = (1e-5, 1e-5, 1e-5)
HEAD_LEN = 0.014


def spring_length(lay: Layout, theta: float) -> float:
    """Spring length, m: rest length plus the rack travel from the rest angle, r·(θ − θ₀), kept
    ≥ 10 % of rest (drawing only)."""
    return max(lay.spring_rest + lay.r * (theta - lay.rest), 0.1 * lay.spring_rest)


def poses(lay: Layout, theta: float, tau: float) -> dict[str, Pose]:
    """Poses of the moving parts for knob angle θ (rad) and output torque τ (N·m).

    Keys are node paths relative to the scene root. Rotation about +Y by θ
    moves the pinion's top, and so the rack, towards +X: ``x = r·θ``.
    """
    if not math.isfinite(theta):
        theta = 0.0
    if not math.isfinite(tau):
        tau = 0.0
    x = lay.r * theta
    L = spring_length(lay, theta)
    out = {
        "pinion": Pose(quaternion=rot_y(theta)),
        "knob": Pose(position=(0.0, lay.knob_y, 0.0), quaternion=rot_y(theta)),
        "carriage": Pose(position=(x, 0.0, 0.0)),
        "spring": Pose(
            position=(lay.wall_face_x, 0.0, lay.spring_z),
            scale=(L / lay.spring_rest, 1.0, 1.0),
        ),
    }
    frac = min(abs(tau) / lay.torque_limit, 1.0) if lay.torque_limit > 0 else 0.0
    length = lay.arrow_max * frac
    base_z = lay.mass_z + lay.mass_side / 2 + 0.012
    for sign, name in ((1.0, "torque_pos"), (-1.0, "torque_neg")):
        active = length > 1e-4 and (tau > 0) == (sign > 0)
        q = rot_z(-sign * math.pi / 2)  # cylinder axis Y → ±X
        if active:
            out[f"carriage/{name}/shaft"] = Pose(
                position=(sign * length / 2, 0.0, base_z), quaternion=q, scale=(1.0, length, 1.0)
            )
            out[f"carriage/{name}/head"] = Pose(
                position=(sign * (length + HEAD_LEN / 2), 0.0, base_z), quaternion=q
            )
        else:
            out[f"carriage/{name}/shaft"] = Pose(position=(0.0, 0.0, base_z), scale=HIDDEN_SCALE)
            out[f"carriage/{name}/head"] = Pose(position=(0.0, 0.0, base_z), scale=HIDDEN_SCALE)
    return out


# --------------------------------------------------------------------------- meshes
@dataclass(frozen=True)
class MeshData:
    """A triangle mesh with per-vertex normals (float32 vertices/normals, uint32 faces)."""

    vertices: FloatArray
    normals: FloatArray
    faces: npt.NDArray[np.uint32]


def helix_tube(length: float, coil_radius: float, wire_radius: float, turns: int) -> MeshData:
    """A coil spring along +X from 0 to ``length``: a tube around a helix, plus straight end leads.

    Built at the rest length and scaled along X to stretch it.
    """
    per_turn = 28
    sides = 10
    lead = 0.06 * length
    n = turns * per_turn + 1
    u = np.linspace(0.0, 1.0, n)
    phi = 2 * np.pi * turns * u
    coil_len = length - 2 * lead
    centre = np.stack(
        [lead + coil_len * u, coil_radius * np.sin(phi), coil_radius * np.cos(phi)],
        axis=1,
    )
    # straight leads from the axis to the coil's ends
    start = np.array([[0.0, 0.0, coil_radius], [lead * 0.5, 0.0, coil_radius]])
    end = np.array(
        [[length - lead * 0.5, centre[-1, 1], centre[-1, 2]], [length, centre[-1, 1], centre[-1, 2]]]
    )
    path = np.concatenate([start, centre, end])
    t = np.gradient(path, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ref = np.array([1.0, 0.0, 0.0])
    nrm = np.cross(t, ref)
    bad = np.linalg.norm(nrm, axis=1) < 1e-6
    nrm[bad] = np.cross(t[bad], np.array([0.0, 1.0, 0.0]))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    bin_ = np.cross(t, nrm)
    psi = 2 * np.pi * np.arange(sides) / sides
    ring = np.cos(psi)[None, :, None] * nrm[:, None, :] + np.sin(psi)[None, :, None] * bin_[:, None, :]
    verts = path[:, None, :] + wire_radius * ring
    m = len(path)
    faces = []
    for i in range(m - 1):
        for j in range(sides):
            a = i * sides + j
            b = i * sides + (j + 1) % sides
            c = (i + 1) * sides + j
            d = (i + 1) * sides + (j + 1) % sides
            faces.append((a, c, b))
            faces.append((b, c, d))
    return MeshData(
        verts.reshape(-1, 3).astype(np.float32),
        ring.reshape(-1, 3).astype(np.float32),
        np.asarray(faces, dtype=np.uint32),
    )


_BOX_FACES = (
    ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    ((-1, 0, 0), (0, 0, 1), (0, 1, 0)),
    ((0, 1, 0), (0, 0, 1), (1, 0, 0)),
    ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
    ((0, 0, -1), (0, 1, 0), (1, 0, 0)),
)


def boxes(items: list[tuple[FloatArray, FloatArray, FloatArray]]) -> MeshData:
    """Merge boxes ``(centre, size, 3×3 rotation)`` into one mesh with flat normals."""
    verts: list[FloatArray] = []
    norms: list[FloatArray] = []
    faces: list[tuple[int, int, int]] = []
    for centre, size, R in items:
        half = np.asarray(size, dtype=np.float64) / 2
        for n, a, b in _BOX_FACES:
            nv, av, bv = (np.asarray(v, dtype=np.float64) for v in (n, a, b))
            k = len(verts)
            for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = nv * half + sa * av * half + sb * bv * half
                verts.append(np.asarray(centre) + R @ p)
                norms.append(R @ nv)
            faces.append((k, k + 1, k + 2))
            faces.append((k, k + 2, k + 3))
    return MeshData(
        np.asarray(verts, dtype=np.float32),
        np.asarray(norms, dtype=np.float32),
        np.asarray(faces, dtype=np.uint32),
    )


def _ry(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def pinion_teeth(lay: Layout) -> MeshData:
    """Teeth around the pinion (in the pinion's frame; tooth 0 points to +Z)."""
    w = math.pi * lay.r / lay.n_teeth  # half the pitch: tooth and gap alike
    items = []
    for i in range(lay.n_teeth):
        a = 2 * math.pi * i / lay.n_teeth
        R = _ry(a)
        centre = R @ np.array([0.0, 0.0, lay.r])
        items.append((centre, np.array([w, lay.depth, lay.tooth_h]), R))
    return boxes(items)


def rack_teeth(lay: Layout) -> MeshData:
    """Teeth under the rack (in the carriage frame), between the pinion's at θ = 0."""
    pitch = 2 * math.pi * lay.r / lay.n_teeth
    w = pitch / 2
    k_max = int(lay.rack_len / 2 / pitch)
    items = []
    for k in range(-k_max, k_max):
        x = (k + 0.5) * pitch
        items.append((np.array([x, 0.0, lay.r]), np.array([w, lay.depth, lay.tooth_h]), np.eye(3)))
    return boxes(items)
