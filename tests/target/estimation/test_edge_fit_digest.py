"""edge_fit replays bit for bit: estimates on simulated traces hash to digests pinned from the code.

The digests were computed before ``EdgeFit.update`` was split into named pieces
(issue 10). Each trace's own digest is pinned too, so a failure says whether the
simulator or the estimator changed. A deliberate change re-pins them and says so.
"""

from __future__ import annotations

import hashlib
import struct
from functools import cache
from typing import Any

import numpy as np
import pytest
from hapticbox.common.trace import Trace
from hapticbox.target.device.simtrace import profile_set, simulate
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.replay import readings, spec_of

SECONDS = 10.0

#: operator script of each simulated trace (default plant, seed 3, 1 kHz, amplifier off)
PROFILES = ("regions", "flick-release", "demo")

#: edge_fit settings replayed on every trace
SETTINGS: dict[str, dict[str, Any]] = {
    "default": {},
    "order1-no-anchor": {"order": 1, "anchor_edges": 0, "learn_breakaway": False},
    "order2-short": {"order": 2, "max_edges": 6, "min_edges": 2, "window": 0.01, "timeout": 0.02},
    "wide-tolerant": {"max_edges": 40, "tolerance": 0.2, "anchor_edges": 30, "timeout": 0.2},
}

TRACE_DIGESTS = {
    "regions": "146af12bd9284a47e6726f88a3dd0429a59abd5cc5d274df755cdc421fb0cfb3",
    "flick-release": "9d485a7da2d8d095e41bb59dfdf7a4f894bcdd78723df0a48532cc5d114f705a",
    "demo": "c0af3e5384bc0a1bf20d4326db43f26d0ec166835b82467fe1361f28ee76704a",
}

PINNED = {
    ("regions", "default"): "02294668f3000d557bda0a92f0ad966c587618fc243817446b82dbf1e301f1f1",
    ("regions", "order1-no-anchor"): "6bfa5e150792ca027086d7966f83e0cbd010700d5012ffcbb1d593c131f39363",
    ("regions", "order2-short"): "db994bb903ab5c27a76134eedc882a506de1afb00a44c8d67dada2f919f69d87",
    ("regions", "wide-tolerant"): "0c229339c6d45b083e6ea8a8d57a5cc88703cc62d9c14ff42219a0ded040e652",
    ("flick-release", "default"): "0858234bf7600ae5e25e6c95c3bec6d2c4be8a8941e77ca67b8de9d5b1f1d008",
    ("flick-release", "order1-no-anchor"): "4f41136212dd021531923565a3a9540921d5bc208d277da332083db83f78a9c0",
    ("flick-release", "order2-short"): "95f0d98ca0f7f81af532bfe144a9eba16bd90cf9db8f7163359a61f7fe4e9f06",
    ("flick-release", "wide-tolerant"): "05286082fa6aebd842e33db5dcb8f1f5b92feacafe284875bcb5a297aca3178f",
    ("demo", "default"): "4fbdedfd2bad2622f76928ae088b9788b0ea0a388fb0a2b2aa6528917baa19d8",
    ("demo", "order1-no-anchor"): "89fa911cbf46974f0131545b3d946cefd13e03ba523aa3eee7ce3a959fc1de72",
    ("demo", "order2-short"): "949bbad4be362ed40040518d289aced1c1d5a371bd75f711e886315cc72efb4a",
    ("demo", "wide-tolerant"): "b7966833ca2565700aab8b383398304b76d7551bf0bee3b57520c44fe9544546",
}


@cache
def _trace(profile: str) -> Trace:
    return simulate(profile_set(profile, seed=3), SECONDS)


def trace_digest(tr: Trace) -> str:
    h = hashlib.sha256()
    for a in (tr.t, tr.count, tr.edge_time, tr.edge_count):
        assert a is not None
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def replay_digest(profile: str, setting: str) -> str:
    """sha256 of every tick's estimate and internals (stage, window, residual, ...)."""
    tr = _trace(profile)
    est = registry.make("edge_fit", spec_of(tr), SETTINGS[setting])
    est.reset()
    h = hashlib.sha256()
    for r in readings(tr):
        e = est.update(r)
        h.update(struct.pack("<3d", e.position, e.velocity, e.acceleration))
        h.update(struct.pack(f"<{len(est.internals())}d", *est.internals().values()))
    return h.hexdigest()


@pytest.mark.parametrize("profile", PROFILES)
def test_the_simulated_traces_are_the_pinned_ones(profile: str) -> None:
    got = trace_digest(_trace(profile))
    assert got == TRACE_DIGESTS[profile], f"{profile}: the simulated trace changed (digest now {got})"


@pytest.mark.parametrize("setting", sorted(SETTINGS))
@pytest.mark.parametrize("profile", PROFILES)
def test_replay_is_bit_identical_to_the_pinned_digest(profile: str, setting: str) -> None:
    got = replay_digest(profile, setting)
    assert got == PINNED.get((profile, setting)), f"{profile}/{setting}: estimates changed (digest now {got})"


def test_the_digest_sees_a_different_setting() -> None:
    """The hash covers the estimates: one edge fewer in the ring changes it."""
    SETTINGS["_probe"] = {"max_edges": 15}
    try:
        assert replay_digest("regions", "_probe") != replay_digest("regions", "default")
    finally:
        del SETTINGS["_probe"]
