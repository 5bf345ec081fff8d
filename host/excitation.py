"""Playing an open-loop torque table on a running target (``hbox check``, ``hbox identify``).

The target's ``excitation`` control mode (target/control/excitation.py) plays
``[controller.excitation]``: ``t`` (s) and ``torque`` (N·m at the knob), piecewise
linear from START, zero outside, with a velocity guard that latches the output to zero.
This module builds the set that plays one table from the target's active set, and stops a
play; both commands use it, so a table is always played the same way:

* the passivity controller off (it would change the torque the fit or the check reads);
* the host watchdog on, whatever the active set says: an open-loop table must end with its
  host (a stand-alone set with the watchdog off would play on after the host is killed);
* on the simulator, the simulated hand off the knob (``release``) or holding it (``hold``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from hapticbox.common.messages import CommandKind
from hapticbox.common.params import ParameterSet
from hapticbox.host.client import HostClient


def table_set(
    active: ParameterSet,
    t: Sequence[float],
    torque: Sequence[float],
    velocity_guard: float,
    *,
    hand: str | None = None,
) -> ParameterSet:
    """``active`` playing the table (``t`` s, ``torque`` N·m, ``velocity_guard`` rad/s); on the
    simulator ``hand`` is "off" (the knob free) or "on" (held), None to leave the script."""
    fields: dict[str, object] = {
        "controller.mode": "excitation",
        "controller.excitation.t": list(t),
        "controller.excitation.torque": list(torque),
        "controller.excitation.velocity_guard": velocity_guard,
        "passivity.enabled": False,
        "safety.watchdog": True,
    }
    if hand is not None and active.device.name == "sim":
        fields["sim.operator.script"] = "release" if hand == "off" else "hold"
    return active.with_values(fields)


def stop_playing(client: HostClient, target: str, say: Callable[[str], object], who: str) -> None:
    """STOP (the torque ramps to zero) and no more heartbeats; never raises (the target's
    watchdog stops it anyway once the heartbeats stop)."""
    client.stop_heartbeat()
    try:
        client.command(target, CommandKind.STOP, check=False)
    except Exception as e:
        say(f"{who}: STOP not confirmed ({e}); the heartbeat watchdog stops the target")
