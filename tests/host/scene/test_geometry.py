"""The scene's geometry, poses, parameter following, offline page and SceneDriver (no browser)."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.host.recording import Recorder, RunInfo, load
from hapticbox.host.scene import geometry as g
from hapticbox.host.scene.builder import Scene, case_study_set, resample, static_html
from hapticbox.host.scene.driver import RingFeeder, SceneDriver
from hapticbox.host.scene.offline import OfflineWindow, import_meshcat
from hapticbox.target.loop.telemetry import CHANNELS, TelemetryRing


def _layout(**env: float | str) -> g.Layout:
    pset = case_study_set().with_values({f"environment.{k}": v for k, v in env.items()})
    return g.Layout.from_env(pset.environment, pset.safety.torque_limit)


@pytest.mark.parametrize("theta", [-1.0, 0.0, 0.5, 2.0])
@pytest.mark.parametrize("r", [0.01, 0.02, 0.05])
def test_the_mass_moves_r_theta_and_the_spring_stretches_with_it(theta: float, r: float) -> None:
    lay = _layout(pinion_radius=r)
    p = g.poses(lay, theta, 0.0)
    assert p["carriage"].position[0] == pytest.approx(r * theta)
    assert p["spring"].scale[0] * lay.spring_rest == pytest.approx(lay.spring_rest + r * theta)
    assert p["pinion"].quaternion == pytest.approx(g.rot_y(theta))
    assert p["knob"].quaternion == p["pinion"].quaternion
    # the pinion's top point moves with the rack: rotation about +Y by θ, arc r·θ to +X
    top = p["pinion"].matrix() @ np.array([0.0, 0.0, r, 1.0])
    assert math.atan2(top[0], top[2]) * r == pytest.approx(r * theta)


def test_a_disk_spring_is_at_rest_length_at_its_rest_angle() -> None:
    pset = case_study_set().with_values(
        {"environment.kind": "disk", "environment.stiffness": 2.0, "environment.rest_angle": 0.5}
    )
    lay = g.Layout.from_env(pset.environment, pset.safety.torque_limit)
    assert lay.rest == 0.5
    assert g.poses(lay, 0.5, 0.0)["spring"].scale[0] == pytest.approx(1.0)
    assert g.poses(lay, 0.0, 0.0)["spring"].scale[0] == pytest.approx(1.0 - lay.r * 0.5 / lay.spring_rest)


def test_spring_and_damper_sizes_follow_k_and_b() -> None:
    soft, stiff = _layout(linear_stiffness=100.0), _layout(linear_stiffness=2000.0)
    assert stiff.coil_radius > soft.coil_radius
    assert stiff.wire_radius > soft.wire_radius
    weak, strong = _layout(linear_damping=1.0), _layout(linear_damping=20.0)
    assert strong.damper_radius > weak.damper_radius
    assert "spring" in _layout(linear_stiffness=0.0).hidden
    assert "damper" in _layout(linear_damping=0.0).hidden
    assert _layout(mass=2.0).mass_side > _layout(mass=0.2).mass_side
    disk = g.Layout.from_env(
        ParameterSet.from_dict(
            {"environment": {"kind": "disk", "stiffness": 0.2, "damping": 0.002}}
        ).environment
    )
    rack = _layout()
    assert disk.stiffness == pytest.approx(rack.stiffness)  # k = K·r² both ways
    assert disk.damping == pytest.approx(rack.damping)


def test_torque_arrow_length_and_colour_follow_the_sign() -> None:
    lay = _layout()
    pos = g.poses(lay, 0.0, 0.5 * lay.torque_limit)
    assert pos["carriage/torque_pos/shaft"].scale[1] == pytest.approx(0.5 * lay.arrow_max)
    assert pos["carriage/torque_neg/shaft"].scale == g.HIDDEN_SCALE
    neg = g.poses(lay, 0.0, -2 * lay.torque_limit)
    assert neg["carriage/torque_neg/shaft"].scale[1] == pytest.approx(lay.arrow_max)  # saturates
    assert neg["carriage/torque_neg/head"].position[0] < 0
    assert neg["carriage/torque_pos/head"].scale == g.HIDDEN_SCALE
    assert g.poses(lay, math.nan, math.nan)["carriage"].position == (0.0, 0.0, 0.0)


def test_helix_is_a_closed_tube_along_x() -> None:
    m = g.helix_tube(0.15, 0.01, 0.001, 9)
    assert m.vertices.shape == m.normals.shape
    assert m.faces.max() < len(m.vertices)
    assert m.vertices[:, 0].min() == pytest.approx(0.0, abs=0.0011)
    assert m.vertices[:, 0].max() == pytest.approx(0.15, abs=0.0011)
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, rtol=1e-5)
    assert np.abs(m.vertices[:, 1]).max() == pytest.approx(0.011, rel=0.05)


def test_apply_params_rebuilds_only_what_changed() -> None:
    scene = Scene(import_meshcat().Visualizer(window=OfflineWindow()), case_study_set())
    scene.build()
    base = case_study_set()
    assert scene.apply_params(base) == []
    assert scene.apply_params(base.with_values({"environment.linear_stiffness": 1500.0})) == ["spring"]
    assert scene.apply_params(base.with_values({"environment.linear_damping": 30.0})) == ["damper", "spring"]
    changed = scene.apply_params(base.with_values({"environment.pinion_radius": 0.03}))
    assert {"pinion", "rack"} <= set(changed)
    assert scene.layout.r == 0.03


def test_update_sends_only_changed_poses() -> None:
    scene = Scene(import_meshcat().Visualizer(window=OfflineWindow()), case_study_set())
    scene.build()
    assert scene.update(0.0, 0.0) == 0
    assert scene.update(0.3, 0.0) == 4  # pinion, knob, carriage, spring
    assert scene.update(0.3, 0.2) == 2  # the positive arrow's shaft and head


def _rack_recording(path: Path) -> None:
    pset = case_study_set()
    t = np.arange(2000) * 1e-3
    cols = {"t": t, "position": 1.0 - np.cos(2 * np.pi * t), "tau_out": -0.2 * (1.0 - np.cos(2 * np.pi * t))}
    with Recorder(path, list(cols), RunInfo.from_params(pset)) as r:
        r.append(0, cols)


def test_static_html_is_self_contained_and_animated(tmp_path: Path) -> None:
    path = tmp_path / "r.h5"
    _rack_recording(path)
    html = static_html(load(path), fps=30)
    assert html.startswith("<!DOCTYPE html>")
    assert "<script src" not in html
    assert "http://" not in html.split("<script>", 2)[2][-5000:]  # the commands reference nothing remote
    assert html.count("handle_command_bytearray") > 30
    assert "MeshCat.Viewer" in html


def test_resample_takes_the_latest_sample_per_frame() -> None:
    t = np.array([0.0, 0.01, 0.05, 0.1])
    ft, (v,) = resample(t, [np.array([1.0, 2.0, 3.0, 4.0])], 20.0)
    np.testing.assert_allclose(ft, [0.0, 0.05, 0.1])
    np.testing.assert_array_equal(v, [1.0, 3.0, 4.0])


class _Counter:
    def __init__(self) -> None:
        self.calls: list[tuple[float, float]] = []

    def update(self, theta: float, tau: float) -> int:
        self.calls.append((theta, tau))
        return 1


def test_driver_keeps_the_latest_and_refreshes_at_its_rate_whatever_the_source_rate() -> None:
    scene = _Counter()
    driver = SceneDriver(scene, rate=50.0).start()
    stop = threading.Event()

    def source() -> None:  # as fast as Python goes: far above 1 kHz
        k = 0
        while not stop.is_set():
            k += 1
            driver.submit(k * 1e-3, 0.1)

    th = threading.Thread(target=source)
    t0 = time.monotonic()
    th.start()
    deadline = t0 + 10.0
    while len(scene.calls) < 5 and time.monotonic() < deadline:  # five refreshes (≥ 80 ms at 50 Hz)
        stop.wait(0.01)
    stop.set()
    th.join()
    elapsed = time.monotonic() - t0
    assert len(scene.calls) >= 5, "the driver did not refresh"
    deadline = time.monotonic() + 2.0
    while scene.calls[-1][0] != driver._latest[0] and time.monotonic() < deadline:  # type: ignore[index]
        stop.wait(0.01)
    driver.stop()
    assert driver.submitted > len(scene.calls)  # the source outran the scene: samples were dropped
    # never faster than its rate; how much slower depends on the machine (not a timing test)
    assert len(scene.calls) <= 50 * elapsed + 5
    assert scene.calls[-1][0] == pytest.approx(driver.submitted * 1e-3)  # the very last sample shown


def test_driver_refuses_a_rate_below_30_hz_and_reports_scene_errors() -> None:
    with pytest.raises(ParameterError, match="scene rate: .*≥ 30 Hz"):
        SceneDriver(_Counter(), rate=20.0)

    class Broken:
        def update(self, theta: float, tau: float) -> int:
            raise RuntimeError("server gone")

    seen: list[BaseException] = []
    done = threading.Event()
    d = SceneDriver(Broken(), on_error=lambda e: (seen.append(e), done.set()))
    d.start()
    d.submit(1.0, 0.0)
    assert done.wait(2.0)
    assert isinstance(d.error, RuntimeError)
    d.stop()
    assert not d.running


def test_ring_feeder_submits_the_last_row_and_sinks_every_row() -> None:
    ring = TelemetryRing(capacity=256)
    i_pos, i_tau = CHANNELS.index("position"), CHANNELS.index("tau_out")
    for k in range(100):
        s = ring.slot(ring.seq)
        ring.flat[s + i_pos] = k * 0.01
        ring.flat[s + i_tau] = -k * 0.001
        ring.commit()
    got: list[int] = []
    driver = SceneDriver(_Counter())
    feeder = RingFeeder(ring, driver, sink=lambda first, rows: got.append(len(rows)))
    assert feeder.drain_once() == 100
    assert driver._latest is not None
    assert driver._latest[:2] == pytest.approx((0.99, -0.099))
    assert got == [100]
