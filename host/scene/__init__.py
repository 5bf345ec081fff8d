"""The meshcat scene of the thesis' case study (fig. 6.15): knob, rack and pinion, yellow mass,
spring and damper to a wall, and a torque arrow.

* :mod:`~hapticbox.host.scene.geometry`: dimensions from the parameter set, poses, meshes (no meshcat);
* :mod:`~hapticbox.host.scene.builder`: :class:`~hapticbox.host.scene.builder.Scene` on a visualizer,
  :func:`~hapticbox.host.scene.builder.static_html` for a recorded run;
* :mod:`~hapticbox.host.scene.driver`: :class:`~hapticbox.host.scene.driver.SceneDriver`, latest
  sample at ≥ 30 Hz from any source; :class:`~hapticbox.host.scene.driver.RingFeeder`;
* :mod:`~hapticbox.host.scene.server`: :class:`~hapticbox.host.scene.server.MeshcatServer`, bound to
  loopback and dying with its parent;
* :mod:`~hapticbox.host.scene.offline`: a server-less meshcat window for static pages;
* :mod:`~hapticbox.host.scene.knobs_geometry`, :mod:`~hapticbox.host.scene.knobs`: a
  teleoperation's two knobs side by side and the follower's wall (``hbox view LEADER FOLLOWER``,
  :class:`~hapticbox.host.scene.live.PairView`).

Nothing here imports meshcat at module import time.
"""
