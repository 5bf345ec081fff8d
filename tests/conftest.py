"""Suite-wide: the shared test helpers are importable, and no developer's Zenoh config leaks in."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hapticbox.common.netconfig import ENV_VAR
from hypothesis import HealthCheck, settings

# Hypothesis's per-example deadline (200 ms) and its too-slow health check time the machine,
# not the code: a loaded CI run (2 shared cores) saw a params example take 1058 ms. Speed is
# measured in benchmarks/; the tests judge results only.
settings.register_profile("hapticbox", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("hapticbox")

_here = str(Path(__file__).parent)
if _here not in sys.path:
    sys.path.insert(0, _here)


@pytest.fixture(autouse=True)
def _no_zenoh_config_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every test (and every process it starts) uses the loopback defaults, scouting off,
    unless the test passes a config itself: a developer's HBOX_ZENOH_CONFIG must not
    turn multicast on or point a test at a real device."""
    monkeypatch.delenv(ENV_VAR, raising=False)
