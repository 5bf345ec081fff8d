"""The target daemon's service: a stuck loop process is noticed and killed."""

from __future__ import annotations

import os
import signal
import threading

from hapticbox.common.messages import Event
from hapticbox.common.params import ParameterSet
from hapticbox.target.loop.process import LoopProcess
from hapticbox.target.service import TargetDaemon


def test_a_loop_process_that_stops_ticking_is_killed_and_reported() -> None:
    daemon = TargetDaemon(
        "stall",
        ParameterSet.default().with_values({"safety.watchdog": False}),
        realtime=False,
        stall_timeout=0.5,
    )
    events: list[Event] = []
    seen = threading.Event()

    def on_event(e: Event) -> None:
        events.append(e)
        if e.detail == "loop process stalled":
            seen.set()

    daemon.publish_event = on_event
    daemon.start()
    try:
        assert isinstance(daemon.loop, LoopProcess)
        pid = daemon.loop._proc.pid
        assert pid is not None
        assert daemon.loop.alive()
        assert "loop process stalled" not in daemon.status().faults
        os.kill(pid, signal.SIGSTOP)  # a tick that never ends (SIGTERM would not help either)
        assert seen.wait(10.0), f"no stall event: {events}"
        assert daemon.stalled
        assert not daemon.loop.alive()  # killed, not left stopped with its output latched
        faults = daemon.status().faults
        assert "loop process stalled" in faults
        assert "loop process not running" in faults
    finally:
        daemon.close()
