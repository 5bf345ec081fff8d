"""Geometry of the teleoperation scene: two knobs side by side and the follower's wall (no meshcat).

Seen from −Y as the case-study scene is (world X right, Z up), the leader's knob sits at
x = −s/2 and the follower's at x = +s/2 (s = :attr:`KnobsLayout.spacing`, m). Each knob turns
about +Y by its angle θ (rad), as the case-study knob does: a point at angle a on its face,
measured from +Z towards +X, sits at (r·sin a, ·, r·cos a), so θ = 0 points its needle up and a
positive θ turns the needle's tip to +X. Each knob carries a needle (its angle) and, under it,
a torque bar along ±X whose length is |τ_out|/τ_max of :attr:`KnobsLayout.bar_max` (red when
τ > 0, purple when τ < 0, as the case-study arrow).

**The follower's environment**: its simulated wall (``sim.wall`` of the follower's set,
:class:`~hapticbox.common.params.WallParams`) is drawn around the follower's knob as an arc
block from the wall's surface angle θ_w over the forbidden side (θ > θ_w for ``above``,
θ < θ_w for ``below``), :data:`WALL_SPAN` rad wide, between radii r_in and r_out just outside
the knob and across the needle's reach, with its face a darker radial slab at θ_w: the
follower's needle meets the face exactly when θ_F = θ_w. A set without the wall draws none.

:func:`knob_poses` turns both sides' samples ``(θ, τ)`` into the pose of every moving part.
All sizes m, angles rad, torques N·m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from hapticbox.common.params import ParameterSet
from hapticbox.host.scene.geometry import HIDDEN_SCALE, MeshData, Pose, _ry, boxes, rot_y

#: the two sides, in the scene's order (left to right)
SIDES = ("leader", "follower")
#: the angular width of the drawn wall, rad (it is a half-space of θ; this much of it is shown)
WALL_SPAN = 1.2
#: colours (0xRRGGBB): the leader's knob blue (the case study's), the follower's orange
COLORS = {
    "leader": 0x1F4FE0,
    "follower": 0xF57C00,
    "needle": 0xFFFFFF,
    "hub": 0x3C4043,
    "wall": 0x8D6E63,  # the case study's wall brown
    "wall_face": 0x4E342E,
    "torque_pos": 0xE53935,
    "torque_neg": 0x9C27B0,
}


@dataclass(frozen=True)
class KnobsLayout:
    """The dimensions of the two-knob scene, m, and the follower's wall (from the two sets)."""

    torque_limit: float  # N·m: a full-length torque bar (the larger of the two sides' limits)
    wall: bool  # the follower's set has its simulated wall on
    wall_angle: float = 0.0  # θ_w, rad
    wall_above: bool = True  # the forbidden side is θ > θ_w
    knob_radius: float = 0.036
    knob_thickness: float = 0.018
    spacing: float = 0.14  # knob centre to knob centre
    bar_max: float = 0.05  # torque bar length at the torque limit
    bar_z: float = -0.075  # the torque bars' height (under the knobs)

    @classmethod
    def from_sets(cls, leader: ParameterSet, follower: ParameterSet) -> KnobsLayout:
        w = follower.sim.wall
        return cls(
            torque_limit=max(leader.safety.torque_limit, follower.safety.torque_limit),
            wall=bool(w.enabled),
            wall_angle=float(w.angle),
            wall_above=w.side == "above",
        )

    def centre(self, side: str) -> tuple[float, float, float]:
        """The knob's centre on its shaft axis (y = 0 is its face's mid-plane)."""
        return ((-0.5 if side == "leader" else 0.5) * self.spacing, 0.0, 0.0)

    @property
    def needle_len(self) -> float:
        """From the knob's centre to the needle's tip: across the wall's block."""
        return 1.45 * self.knob_radius

    @property
    def wall_inner(self) -> float:
        return 1.08 * self.knob_radius

    @property
    def wall_outer(self) -> float:
        return 1.65 * self.knob_radius

    @property
    def wall_range(self) -> tuple[float, float]:
        """The drawn wall's angles (from, to), rad, from its face θ_w over the forbidden side."""
        if self.wall_above:
            return (self.wall_angle, self.wall_angle + WALL_SPAN)
        return (self.wall_angle - WALL_SPAN, self.wall_angle)

    def parts(self) -> dict[str, tuple[float, ...]]:
        """What each rebuildable part depends on (a part is rebuilt when its tuple changes)."""
        return {
            "knobs": (self.knob_radius, self.knob_thickness, self.spacing, self.needle_len),
            "wall": (
                float(self.wall),
                self.wall_angle,
                float(self.wall_above),
                self.wall_inner,
                self.wall_outer,
            ),
            "torque": (self.torque_limit, self.bar_max, self.bar_z),
        }


def radial(angle: float, radius: float) -> tuple[float, float]:
    """(x, z) of the point at ``radius`` and ``angle`` on a knob's face (from +Z towards +X)."""
    return (radius * math.sin(angle), radius * math.cos(angle))


def wall_mesh(lay: KnobsLayout, segments: int = 24) -> MeshData:
    """The follower's wall, in the follower knob's frame: the arc block over :attr:`KnobsLayout.
    wall_range` between ``wall_inner`` and ``wall_outer`` (``segments`` boxes), each box turned
    radially, as thick along Y as the knob."""
    a0, a1 = lay.wall_range
    mid_r = (lay.wall_inner + lay.wall_outer) / 2
    depth = lay.wall_outer - lay.wall_inner
    step = (a1 - a0) / segments
    width = 2 * mid_r * math.sin(step / 2) * 1.02  # chord, a hair over so that the boxes join
    items = []
    for i in range(segments):
        a = a0 + (i + 0.5) * step
        x, z = radial(a, mid_r)
        items.append((np.array([x, 0.0, z]), np.array([width, lay.knob_thickness, depth]), _ry(a)))
    return boxes(items)


def wall_face_mesh(lay: KnobsLayout) -> MeshData:
    """The wall's face: a radial slab at θ_w, its side towards the knob's free side on θ_w."""
    t = 0.004
    mid_r = (lay.wall_inner + lay.wall_outer) / 2
    a = lay.wall_angle
    # the slab's centre is set back by half its thickness into the forbidden side
    back = (t / 2) / mid_r * (1.0 if lay.wall_above else -1.0)
    x, z = radial(a + back, mid_r)
    size = np.array([t, lay.knob_thickness * 1.2, lay.wall_outer - lay.wall_inner + 0.004])
    return boxes([(np.array([x, 0.0, z]), size, _ry(a))])


def knob_poses(lay: KnobsLayout, samples: dict[str, tuple[float, float]]) -> dict[str, Pose]:
    """Poses of the moving parts for each side's ``(θ rad, τ N·m)`` in ``samples`` (keys
    :data:`SIDES`; a side left out, or a non-finite value, is drawn at 0). Keys are node paths
    relative to the scene's root: ``<side>/knob`` (the knob, its needle with it) and
    ``<side>/torque_pos|torque_neg``."""
    out: dict[str, Pose] = {}
    for side in SIDES:
        theta, tau = samples.get(side, (0.0, 0.0))
        if not math.isfinite(theta):
            theta = 0.0
        if not math.isfinite(tau):
            tau = 0.0
        cx, cy, cz = lay.centre(side)
        out[f"{side}/knob"] = Pose(position=(cx, cy, cz), quaternion=rot_y(theta))
        frac = min(abs(tau) / lay.torque_limit, 1.0) if lay.torque_limit > 0 else 0.0
        length = lay.bar_max * frac
        for sign, name in ((1.0, "torque_pos"), (-1.0, "torque_neg")):
            if length > 1e-4 and (tau > 0) == (sign > 0):
                out[f"{side}/{name}"] = Pose(
                    position=(cx + sign * length / 2, cy, cz + lay.bar_z), scale=(length, 1.0, 1.0)
                )
            else:
                out[f"{side}/{name}"] = Pose(position=(cx, cy, cz + lay.bar_z), scale=HIDDEN_SCALE)
    return out


def needle_tip(lay: KnobsLayout, side: str, theta: float) -> tuple[float, float, float]:
    """The world position of ``side``'s needle tip at angle θ (what the scene draws)."""
    pose = knob_poses(lay, {side: (theta, 0.0)})[f"{side}/knob"]
    tip = pose.matrix() @ np.array([0.0, 0.0, lay.needle_len, 1.0])
    return (float(tip[0]), float(tip[1]), float(tip[2]))
