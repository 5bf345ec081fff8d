"""The teleoperation scene without a browser: two knobs side by side, their needles and torque
bars, the follower's wall at its angle (geometry), and the scene built on a server-less meshcat
window (what it draws, what a new set rebuilds, what an update sends)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.host.scene import knobs_geometry as kg
from hapticbox.host.scene.knobs import KnobsScene
from hapticbox.host.scene.offline import OfflineWindow, import_meshcat
from meshcat.servers.tree import find_node


def _sets(wall: bool = True, angle: float = 0.3, side: str = "above") -> tuple[ParameterSet, ParameterSet]:
    mode = {"mode": "teleop-position-position"}
    lead = ParameterSet.from_dict({"controller": mode, "teleop": {"peer": "foll", "role": "leader"}})
    foll = ParameterSet.from_dict(
        {
            "controller": mode,
            "teleop": {"peer": "lead", "role": "follower"},
            "sim": {"wall": {"enabled": wall, "angle": angle, "side": side}},
        }
    )
    return lead, foll


def _angle(x: float, z: float) -> float:
    """The angle of (x, z) on a knob's face, from +Z towards +X (the scene's convention)."""
    return math.atan2(x, z)


def test_the_knobs_sit_side_by_side_leader_on_the_left() -> None:
    lay = kg.KnobsLayout.from_sets(*_sets())
    (xl, _, zl), (xf, _, zf) = lay.centre("leader"), lay.centre("follower")
    assert xl < 0 < xf
    assert xf - xl == pytest.approx(lay.spacing)
    assert zl == zf
    assert xf - xl > 2 * lay.wall_outer  # the follower's wall stays clear of the leader's knob


@pytest.mark.parametrize("side", kg.SIDES)
@pytest.mark.parametrize("theta", [-2.0, -0.4, 0.0, 0.3, 1.1])
def test_each_needle_points_at_its_own_knobs_angle(side: str, theta: float) -> None:
    lay = kg.KnobsLayout.from_sets(*_sets())
    cx, _, cz = lay.centre(side)
    x, _, z = kg.needle_tip(lay, side, theta)
    assert math.hypot(x - cx, z - cz) == pytest.approx(lay.needle_len)
    assert _angle(x - cx, z - cz) == pytest.approx(theta)
    other = "follower" if side == "leader" else "leader"
    poses = kg.knob_poses(lay, {side: (theta, 0.0)})
    assert poses[f"{other}/knob"].quaternion == (1.0, 0.0, 0.0, 0.0)  # the other knob stays put


@pytest.mark.parametrize(("angle", "side"), [(0.3, "above"), (-0.5, "below"), (2.0, "above")])
def test_the_wall_covers_the_forbidden_side_from_its_angle(angle: float, side: str) -> None:
    lay = kg.KnobsLayout.from_sets(*_sets(angle=angle, side=side))
    assert lay.wall
    assert lay.wall_angle == angle
    assert lay.wall_above == (side == "above")
    block = kg.wall_mesh(lay).vertices.astype(np.float64)
    a = np.arctan2(block[:, 0], block[:, 2])
    r = np.hypot(block[:, 0], block[:, 2])
    slack = 0.05  # rad: a box's corners stand out of the arc by its half-chord
    sign = 1.0 if side == "above" else -1.0
    rel = sign * (a - angle)
    rel = (rel + math.pi) % (2 * math.pi) - math.pi  # the angle from θ_w into the forbidden side
    assert rel.min() > -slack
    assert rel.max() < kg.WALL_SPAN + slack
    assert r.min() > lay.knob_radius  # outside the knob, which turns freely under it
    assert r.min() < lay.needle_len < r.max()  # across the needle's reach: the needle meets it
    # the face: a slab whose near side lies on θ_w, in the forbidden side
    face = kg.wall_face_mesh(lay).vertices.astype(np.float64)
    fa = sign * (np.arctan2(face[:, 0], face[:, 2]) - angle)
    fa = (fa + math.pi) % (2 * math.pi) - math.pi
    assert fa.min() == pytest.approx(0.0, abs=0.02)
    assert fa.max() > 0.02
    # a needle at θ_w touches the face (its tip is at the face's radius range, on its line)
    x, _, z = kg.needle_tip(lay, "follower", angle)
    cx, _, cz = lay.centre("follower")
    assert _angle(x - cx, z - cz) == pytest.approx(angle)  # (every angle here is within ±π)


def test_torque_bars_follow_each_sides_torque_sign_and_size() -> None:
    lay = kg.KnobsLayout.from_sets(*_sets())
    poses = kg.knob_poses(
        lay, {"leader": (0.0, 0.5 * lay.torque_limit), "follower": (0.0, -4 * lay.torque_limit)}
    )
    assert poses["leader/torque_pos"].scale[0] == pytest.approx(0.5 * lay.bar_max)
    assert poses["leader/torque_pos"].position[0] > lay.centre("leader")[0]
    assert poses["leader/torque_neg"].scale == kg.HIDDEN_SCALE
    assert poses["follower/torque_neg"].scale[0] == pytest.approx(lay.bar_max)  # saturates
    assert poses["follower/torque_neg"].position[0] < lay.centre("follower")[0]
    assert poses["follower/torque_pos"].scale == kg.HIDDEN_SCALE
    nan = kg.knob_poses(lay, {"leader": (math.nan, math.nan)})
    assert nan["leader/knob"].quaternion == (1.0, 0.0, 0.0, 0.0)


def _scene(wall: bool = True, angle: float = 0.3) -> tuple[KnobsScene, OfflineWindow]:
    window = OfflineWindow()
    scene = KnobsScene(import_meshcat().Visualizer(window=window), *_sets(wall=wall, angle=angle))
    scene.build()
    return scene, window


def _has_object(window: OfflineWindow, path: str) -> bool:
    node: Any = window.tree
    for part in ["meshcat", *path.split("/")]:
        if part not in node:
            return False
        node = node[part]
    return node.object is not None


def test_the_scene_draws_both_knobs_and_the_followers_wall() -> None:
    _, window = _scene()
    for side in kg.SIDES:
        for part in ("disc", "needle", "hub"):
            assert _has_object(window, f"hbox/{side}/knob/{part}"), (side, part)
        assert _has_object(window, f"hbox/{side}/torque_pos")
    assert _has_object(window, "hbox/follower/wall/block")
    assert _has_object(window, "hbox/follower/wall/face")
    assert not _has_object(window, "hbox/leader/wall/block")  # the leader's environment is the hand
    _bare, bare_window = _scene(wall=False)
    assert not _has_object(bare_window, "hbox/follower/wall/block")
    assert find_node(bare_window.tree, ["meshcat", "hbox", "follower", "knob", "disc"]).object is not None


def test_a_new_follower_wall_rebuilds_the_wall_only_and_updates_send_what_changed() -> None:
    scene, window = _scene()
    _lead, foll = _sets()
    assert scene.apply_params(follower=foll) == []
    assert scene.apply_params(follower=_sets(angle=0.6)[1]) == ["wall"]
    assert scene.layout.wall_angle == 0.6
    assert scene.apply_params(follower=_sets(wall=False)[1]) == ["wall"]
    assert not _has_object(window, "hbox/follower/wall/block")
    assert scene.update("leader", 0.0, 0.0) == 0
    assert scene.update("leader", 0.2, 0.0) == 1  # the leader's knob
    assert scene.side("follower").update(0.1, 0.3) == 2  # its knob and its positive bar
    assert scene.samples == {"leader": (0.2, 0.0), "follower": (0.1, 0.3)}
    with pytest.raises(ParameterError, match="side"):
        scene.update("observer", 0.0, 0.0)
    with pytest.raises(ParameterError, match="side"):
        scene.side("observer")
