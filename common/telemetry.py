"""The telemetry wire schema: one definition of every channel, safety state and fault code.

The target's loop writes rows of :data:`CHANNELS` (float64, in this order) into
its ring; the daemon publishes them in batches (see docs/protocol.md); the
recorder, the plots, the scene, the exports and any third-party client read
them by name through :data:`INDEX`. Units are the SI units written in every
recording's ``unit`` attribute. Codes (``mode``, ``safety_state``, ``fault``)
are stored as float64 like every other channel; their meanings are
:data:`MODE_CODES`, :class:`SafetyState` and :class:`Fault`.

This module imports nothing from :mod:`hapticbox.target`, so a host that only
talks to a target over the network needs none of the target's code.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final


@dataclass(frozen=True)
class Channel:
    """One telemetry channel: its name, SI unit, meaning and the dtype its values have."""

    name: str
    unit: str
    meaning: str
    #: ``float64`` for measured values, ``int64`` for counts and codes (still carried as float64)
    dtype: str = "float64"


#: the channels of one telemetry sample, in row order
CHANNELS: Final[tuple[Channel, ...]] = (
    Channel("seq", "1", "tick number since the loop was built", "int64"),
    Channel("t", "s", "device time of the sample"),
    Channel("count", "counts", "encoder count (4X quadrature)", "int64"),
    Channel("edge_ticks", "ticks", "counter timebase ticks of the latest edge (-1: none)", "int64"),
    Channel("position", "rad", "estimated knob angle"),
    Channel("velocity", "rad/s", "estimated knob velocity"),
    Channel("acceleration", "rad/s²", "estimated knob acceleration (NaN if the method gives none)"),
    Channel("tau_ref", "N·m", "torque the operator should feel (thesis eq. 6.11)"),
    Channel("tau_cmd", "N·m", "knob torque the controller asked for, after the passivity controller"),
    Channel("tau_out", "N·m", "knob torque written, after safety"),
    Channel("volts", "V", "reference written to the amplifier"),
    Channel("tau_meas_raw", "N·m", "transducer torque K_t·V, unfiltered"),
    Channel("tau_meas", "N·m", "transducer torque after its Kalman filter"),
    Channel("theta_ref", "rad", "admittance reference angle (NaN in other modes)"),
    Channel("mode", "code", "control mode (MODE_CODES)", "int64"),
    Channel("safety_state", "code", "safety layer state (SafetyState)", "int64"),
    Channel("fault", "code", "why the layer is in FAULT or ESTOP (Fault)", "int64"),
    Channel("lateness", "s", "wake-up lateness of the tick"),
    Channel("body", "s", "time of the tick's work"),
    Channel("pc_energy", "J", "passivity observer energy"),
    Channel("pc_damping", "N·m·s/rad", "damping added by the passivity controller"),
    Channel("revision", "1", "parameter-set revision in force", "int64"),
    Channel("theta_true", "rad", "simulator ground truth angle (NaN on hardware)"),
    Channel("omega_true", "rad/s", "simulator ground truth velocity (NaN on hardware)"),
    Channel("alpha_true", "rad/s²", "simulator ground truth acceleration (NaN on hardware)"),
    Channel("peer_position", "rad", "teleoperation: the peer's latest knob angle (NaN in other modes)"),
    Channel("peer_force", "N·m", "teleoperation: the peer's latest interaction torque (NaN in other modes)"),
    Channel("peer_age", "ticks", "teleoperation: periods since the latest new peer sample", "int64"),
    Channel("coupling_gain", "1", "teleoperation: the coupling's ramp, 0 (peer lost) to 1"),
    Channel("channel_energy_in", "J", "teleoperation: energy this side put into the channel, E_in"),
    Channel("channel_energy_out", "J", "teleoperation: energy the channel gave this side, E_out"),
    Channel("round_trip", "s", "teleoperation: device time now − this side's time the peer echoed"),
)
#: channel names in row order
NAMES: Final[tuple[str, ...]] = tuple(c.name for c in CHANNELS)
#: row index of each channel
INDEX: Final[Mapping[str, int]] = {c.name: i for i, c in enumerate(CHANNELS)}
#: SI unit of each channel
UNITS: Final[Mapping[str, str]] = {c.name: c.unit for c in CHANNELS}
N_CHANNELS: Final = len(CHANNELS)

#: the ``mode`` channel's codes
MODE_CODES: Final[Mapping[str, int]] = {
    "impedance": 0,
    "impedance-ff": 1,
    "admittance": 2,
    "excitation": 3,
    "teleop-position-position": 4,
    "teleop-position-force": 5,
}


class SafetyState(enum.IntEnum):
    """The safety layer's state (the ``safety_state`` channel)."""

    IDLE = 0
    RUNNING = 1
    STOPPING = 2
    FAULT = 3
    ESTOP = 4


class Fault(enum.IntEnum):
    """Why the layer is in FAULT or ESTOP (the ``fault`` channel)."""

    NONE = 0
    DEVICE = 1
    ESTOP_LINE = 2
    ESTOP_COMMAND = 3
    VELOCITY = 4
    OVERRUN = 5
    NONFINITE = 6
    LIMIT_CYCLE = 7
    SATURATION = 8


#: one line of text per fault code, as events and summaries say it
FAULT_TEXT: Final[Mapping[Fault, str]] = {
    Fault.NONE: "",
    Fault.DEVICE: "device fault",
    Fault.ESTOP_LINE: "e-stop line",
    Fault.ESTOP_COMMAND: "e-stop command",
    Fault.VELOCITY: "velocity limit",
    Fault.OVERRUN: "overrun storm",
    Fault.NONFINITE: "non-finite torque",
    Fault.LIMIT_CYCLE: "limit cycle at the torque limit",
    Fault.SATURATION: "torque held at the limit (safety.saturation_time)",
}

__all__ = [
    "CHANNELS",
    "FAULT_TEXT",
    "INDEX",
    "MODE_CODES",
    "NAMES",
    "N_CHANNELS",
    "UNITS",
    "Channel",
    "Fault",
    "SafetyState",
]
