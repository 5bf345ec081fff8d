"""The teleoperation scene in a real browser: headless Chromium screenshots of a
:class:`~hapticbox.host.scene.knobs.KnobsScene` on a real meshcat server (loopback).

Chromium (Debian package ``chromium``) is required: without it this test fails, it does not
skip. It waits (bounded) until a screenshot shows the leader's blue knob on the left, the
follower's orange knob on the right, and the follower's brown wall beside the follower's knob
on the side its angle says (θ_w = 0.3 rad, forbidden above: from 0.3 rad clockwise of the
knob's top as seen, so up and to the right of the knob's centre). Where each needle points is
checked without a browser (tests/host/scene/test_two_knobs.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.host.scene.knobs import KnobsScene
from hapticbox.host.scene.server import MeshcatServer
from hbox_browser import Browser, BrowserError
from PIL import Image


@pytest.fixture
def browser() -> Iterator[Browser]:
    with Browser() as b:
        yield b


def _hsv(png: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with Image.open(png) as im:
        a = np.asarray(im.convert("RGB")).astype(np.float64) / 255.0
    mx, mn = a.max(axis=-1), a.min(axis=-1)
    d = mx - mn
    s = np.where(mx > 0, d / np.maximum(mx, 1e-9), 0.0)
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    dd = np.maximum(d, 1e-9)
    h = np.where(mx == r, ((g - b) / dd) % 6, np.where(mx == g, (b - r) / dd + 2, (r - g) / dd + 4)) * 60
    return h, s, mx


def _blob(mask: np.ndarray) -> tuple[int, float, float]:
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return 0, float("nan"), float("nan")
    return len(xs), float(xs.mean()), float(ys.mean())


def classify(png: Path) -> dict[str, Any]:
    """Pixel counts and centroids (x, y; image y down) of the knobs' and the wall's colours."""
    h, s, v = _hsv(png)
    blue = (h >= 210) & (h <= 240) & (s > 0.6) & (v > 0.4)  # the leader's knob
    orange = (h >= 22) & (h <= 40) & (s > 0.75) & (v > 0.6)  # the follower's knob
    brown = (h >= 5) & (h <= 30) & (s > 0.2) & (s < 0.55) & (v > 0.2) & (v < 0.7)  # the wall
    return {"blue": _blob(blue), "orange": _blob(orange), "brown": _blob(brown)}


def _drawn(png: Path) -> dict[str, Any] | None:
    c = classify(png)
    if c["blue"][0] > 300 and c["orange"][0] > 300 and c["brown"][0] > 100:
        return c
    return None


def _sets() -> tuple[ParameterSet, ParameterSet]:
    mode = {"mode": "teleop-position-position"}
    lead = ParameterSet.from_dict({"controller": mode, "teleop": {"peer": "foll", "role": "leader"}})
    foll = ParameterSet.from_dict(
        {
            "controller": mode,
            "teleop": {"peer": "lead", "role": "follower"},
            "sim": {"wall": {"enabled": True, "angle": 0.3, "side": "above"}},
        }
    )
    return lead, foll


def test_both_knobs_and_the_followers_wall_are_drawn_where_they_are(browser: Browser, tmp_path: Path) -> None:
    with MeshcatServer() as server:
        scene = KnobsScene(server.visualizer(), *_sets())
        scene.build()
        browser.navigate(str(server.web_url))
        try:
            c = browser.wait_for(
                lambda i: tmp_path / f"knobs{i}.png", _drawn, timeout=90.0, what="both knobs and the wall"
            )
        except BrowserError as e:
            pytest.fail(str(e))
        (_, bx, _), (_, ox, oy), (_, wx, wy) = c["blue"], c["orange"], c["brown"]
        assert bx < ox, f"the leader (x {bx:.0f}) is not left of the follower (x {ox:.0f})"
        # the wall: beside the follower's knob, up and to the right (θ from 0.3 to 1.5 rad)
        assert wx > ox, f"the wall (x {wx:.0f}) is not right of the follower's centre (x {ox:.0f})"
        assert wy < oy, f"the wall (y {wy:.0f}) is not above the follower's centre (y {oy:.0f})"
        assert abs(wx - ox) < abs(ox - bx), "the wall is not by the follower's knob"
