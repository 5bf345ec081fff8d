"""Suite-wide: the shared test helpers are importable, and no developer's Zenoh config leaks in."""

from __future__ import annotations

import contextlib
import os
import sys
import threading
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


#: how long the interpreter may take to exit after the session (s) before the guard ends it
EXIT_GRACE = 60.0
_exit_status: list[int] = [0]


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    _exit_status[0] = int(exitstatus)


def pytest_unconfigure(config: pytest.Config) -> None:
    """A test that leaks an open Zenoh session (its non-daemon native threads) or a child
    process keeps the interpreter from exiting: a loaded CI run sat in ``threading._shutdown``
    after its summary because a failed fixture left a target's node open. The guard turns that
    hang into a loud failure: it names what is still alive, ends the children and exits 1."""

    def guard() -> None:
        import psutil

        alive = [t.name for t in threading.enumerate() if not t.daemon and t is not threading.main_thread()]
        children = psutil.Process().children(recursive=True)
        sys.stderr.write(
            f"\ntests: the interpreter did not exit within {EXIT_GRACE:g} s of the session's end: "
            f"non-daemon threads {alive}, child processes "
            f"{[(c.pid, ' '.join(c.cmdline()[:3])) for c in children if c.is_running()]}; "
            "a test leaked them (ending them, exit 1)\n"
        )
        sys.stderr.flush()
        for c in children:
            with contextlib.suppress(psutil.Error):
                c.kill()
        os._exit(_exit_status[0] or 1)

    timer = threading.Timer(EXIT_GRACE, guard)
    timer.daemon = True
    timer.start()
