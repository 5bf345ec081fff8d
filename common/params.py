"""Parameter sets: the one description of an experiment.

A set is a TOML file. It names the controller mode, the virtual environment,
the estimator and its settings, the safety limits, the loop rate, and, when
the device is simulated, the plant, the operator and scheduled faults::

    name = "thesis-disk"
    [controller]
    mode = "impedance"
    [environment]
    kind = "disk"
    inertia = 0.001      # I, N·m·s²/rad
    damping = 0.05       # b, N·m·s/rad
    stiffness = 2.0      # k, N·m/rad
    [estimator]
    name = "kf_ca"
    [estimator.settings]
    q = 1e3
    [safety]
    torque_limit = 2.5   # N·m at the knob
    [sim.plant]
    chain_compliance = true
    [sim.operator]
    script = "fast-sweep"

A set never names a file the target opens. A user's operator script is a
table in the set (``[sim.operator.rows]``: ``t``, ``theta`` and optionally
``grasped``, at most :data:`MAX_OPERATOR_ROWS` rows). ``sim.operator.csv``
names a CSV file only where a folder is known to read it from: next to the
set file for :meth:`ParameterSet.load` (the user's own machine: ``hbox
trace``, ``hbox deploy``, ``hbox-target --set``), or inside the target's
``--data-dir`` for ``from_toml(text, data_dir=...)``. Either way the file is
checked before it is read (a regular file of at most :data:`MAX_FILE_BYTES`;
inside the data dir: a relative path with no ``..``, no symlink out of it),
read into rows and dropped: a validated set holds ``csv = ""`` and the rows,
so what reaches the loop process, and its hash, is the content. Refusals
name the path and the rule, never the file's content.

Every field has a type, a unit, a default and a rule. Validation is
field-level and exhaustive: unknown keys, wrong types (``true`` is not a
number, ``1.5`` is not an integer), NaN/Inf, negative inertia and values out
of range are all reported at once, as ``(field, message)`` pairs in a
:class:`~hapticbox.common.errors.ParameterError`, each message naming the
value and the rule. A validated :class:`ParameterSet` is immutable (frozen
dataclasses, read-only mappings) and carries a content hash: the SHA-256 of
its canonical form, so two files that mean the same set hash the same.

Defaults marked ``[assumed]`` in a field's ``source`` are our engineering
assumptions (see :mod:`hapticbox.common.constants`); ``[seed]`` comes from
the thesis.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import difflib
import hashlib
import importlib
import io
import json
import math
import os
import stat
import tomllib
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any, Final, Protocol, TypeVar, cast

from hapticbox.common import constants as C
from hapticbox.common.errors import ParameterError
from hapticbox.common.messages import MAX_MESSAGE_BYTES
from hapticbox.common.settings import Rule

Scalar = float | int | bool | str


class ModeCatalogue(Protocol):
    """What validation asks of the control modes (their registry,
    :mod:`hapticbox.target.control.registry`, answers)."""

    def names(self) -> tuple[str, ...]:
        """The usable modes' names."""
        ...

    def check(self, p: ControllerParams) -> list[tuple[str, str]]:
        """What is wrong with ``[controller]`` for its mode (name, settings), as pairs."""
        ...


#: the module whose ``CATALOGUE`` lists the control modes: imported when a set is first
#: validated, never when this module is (``common`` does not import ``hapticbox.target`` at
#: import: the host's wire codec and tools import it alone)
MODE_REGISTRY: Final = "hapticbox.target.control.registry"


def mode_catalogue() -> ModeCatalogue:
    """The control modes' catalogue (the registry, imported on first use)."""
    return cast(ModeCatalogue, importlib.import_module(MODE_REGISTRY).CATALOGUE)


class RegistryNames(Sequence[str]):
    """The names of a name-keyed table that lives in ``hapticbox.target``, read from it when
    first asked (iterated, tested with ``in``, indexed), never when this module is imported.

    ``module`` holds a function ``attr() -> tuple[str, ...]``: the one table is the
    target's (the implementations are there); this is only a view of its keys."""

    def __init__(self, module: str, attr: str) -> None:
        self._module = module
        self._attr = attr

    def _names(self) -> tuple[str, ...]:
        names: tuple[str, ...] = getattr(importlib.import_module(self._module), self._attr)()
        return names

    def __getitem__(self, i: int) -> str:  # type: ignore[override]
        return self._names()[i]

    def __len__(self) -> int:
        return len(self._names())

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __contains__(self, name: object) -> bool:
        return name in self._names()

    def __repr__(self) -> str:
        return f"RegistryNames({self._module}.{self._attr}: {', '.join(self._names())})"


#: The controller modes (thesis ch. 4 and 6.4, and any installed package's): the mode registry's names.
CONTROLLER_MODES: Final = RegistryNames(MODE_REGISTRY, "names")
#: The virtual environments: :data:`hapticbox.target.control.environment.KINDS`' names.
ENVIRONMENTS: Final = RegistryNames("hapticbox.target.control.environment", "kind_names")
#: The simulated operator's scripts: :data:`hapticbox.target.device.operator.SCRIPTS`' names.
OPERATOR_SCRIPTS: Final = RegistryNames("hapticbox.target.device.operator", "script_names")
#: The motion estimators (and any installed package's): the estimator registry's names.
#: ``estimator.name`` is checked against them with the registry's own words (its ``check_name``).
ESTIMATOR_REGISTRY: Final = "hapticbox.target.estimation.registry"
ESTIMATORS: Final = RegistryNames(ESTIMATOR_REGISTRY, "estimator_names")
#: The most rows a simulated operator's table (``sim.operator.rows``) may have: 10 s of a
#: 1 kHz recording, or hours of breakpoints; written out, it fits a deploy message.
MAX_OPERATOR_ROWS: Final = 10_000
#: The most rows an excitation table (``controller.excitation``) may have: as many as an
#: operator's table, 10 s of breakpoints at 1 kHz.
MAX_EXCITATION_ROWS: Final = MAX_OPERATOR_ROWS
#: The largest set file :meth:`ParameterSet.load` reads, and the largest operator CSV, bytes:
#: the wire's cap on a message (a set that big could not be deployed anyway).
MAX_FILE_BYTES: Final = MAX_MESSAGE_BYTES
#: Faults the simulator can inject.
FAULT_KINDS = ("encoder-glitch", "stuck-encoder", "amp-fault", "transducer-disconnect", "estop")


def _f(
    default: Any,
    unit: str = "",
    doc: str = "",
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: Sequence[str] | None = None,
    source: str = "",
    max_items: int | None = None,
    listed: Sequence[str] | None = None,
) -> Any:
    """A field with its rule, unit and source, kept in dataclass metadata (``max_items``: an
    array's longest length; ``choices`` may be a :class:`RegistryNames`, read when a value is
    checked; ``listed``: names ``hbox params --describe`` shows, checked by their registry)."""
    meta = {"unit": unit, "doc": doc, "ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices}
    meta["source"] = source
    meta["max_items"] = max_items
    meta["listed"] = listed
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True, slots=True)
class LoopParams:
    """The real-time loop."""

    rate: float = _f(
        1000.0,
        "Hz",
        "loop rate (every estimator and controller uses 1/rate)",
        ge=50.0,
        le=20000.0,
        source="[seed] 6.1",
    )
    overrun_storm: int = _f(
        10,
        "ticks",
        "this many consecutive deadline misses, or one stall this many periods long, is a fault",
        ge=1,
        le=10000,
        source="[assumed]",
    )


@dataclass(frozen=True, slots=True)
class ExcitationParams:
    """controller.mode = excitation: the knob torque τ(t) as a table, t from the last START.

    τ(t) is piecewise linear between the rows (t_i, τ_i), zero before the first row and
    after the last. ``velocity_guard``: once |θ̂̇| exceeds it the mode's output is zero
    until the next START (a free knob never runs away). The safety layer's limits apply
    on top, as for every mode.
    """

    t: tuple[float, ...] = _f(
        (), "s", "breakpoint times from START, increasing", ge=0.0, le=1e6, max_items=MAX_EXCITATION_ROWS
    )
    torque: tuple[float, ...] = _f(
        (),
        "N·m",
        "knob torque at each time (|τ| ≤ safety.torque_limit)",
        ge=-1000.0,
        le=1000.0,
        max_items=MAX_EXCITATION_ROWS,
    )
    velocity_guard: float = _f(
        10.0,
        "rad/s",
        "|θ̂̇| above this zeroes the mode's output until the next START",
        gt=0.0,
        le=C.MOTOR_MAX_SPEED_KNOB,
    )


@dataclass(frozen=True, slots=True)
class ControllerParams:
    """How the virtual environment is rendered."""

    mode: str = _f("impedance", "", "the control mode (its registry lists them)", choices=CONTROLLER_MODES)
    kp_force: float = _f(
        -0.2,
        "1",
        "force-feedback gain K_p in τ_cmd = τ_ref + K_p·(τ_ref − τ_meas)",
        ge=-10.0,
        le=10.0,
        source="[seed] 6.4.2",
    )
    position_kp: float = _f(
        20.0, "N·m/rad", "admittance mode: PD position gain", ge=0.0, le=1000.0, source="[assumed]"
    )
    position_kd: float = _f(
        0.2, "N·m·s/rad", "admittance mode: PD velocity gain", ge=0.0, le=100.0, source="[assumed]"
    )
    admittance_deadband: float = _f(
        0.0,
        "N·m",
        "admittance mode: the measured torque's dead band (τ − w·sign τ beyond ±w, else 0) before the "
        "virtual dynamics, so transducer noise does not move a released knob (0: none)",
        ge=0.0,
        le=10.0,
        source="[assumed]",
    )
    switch_ramp: float = _f(
        0.05, "s", "torque rate-limit window across a parameter switch", ge=0.0, le=5.0, source="[assumed]"
    )
    lag_compensation: float = _f(
        0.0,
        "s",
        "the amplifier's current-loop lag τ_c to pre-compensate: the knob torque is led by "
        "u = (τ − a·m̂)/(1 − a), a = e^(−T/τ_c), m̂ the modelled delivered torque (0: off; the "
        "simulated box's lag is sim.plant.current_lag)",
        ge=0.0,
        le=0.01,
        source="[assumed]",
    )
    #: a mode's own settings (``[controller.settings]``), checked against what the mode declares
    settings: Mapping[str, Scalar] = field(default_factory=lambda: types.MappingProxyType({}))
    #: the excitation mode's torque table (``[controller.excitation]``)
    excitation: ExcitationParams = field(default_factory=ExcitationParams)


@dataclass(frozen=True, slots=True)
class EnvironmentParams:
    """The virtual environment (thesis eq. 6.11 and fig. 6.15)."""

    kind: str = _f("disk", "", "the virtual environment (its table lists them)", choices=ENVIRONMENTS)
    inertia: float = _f(0.0, "N·m·s²/rad", "I, the virtual disk's inertia", ge=0.0, le=1.0)
    damping: float = _f(0.0, "N·m·s/rad", "b, damping to ground", ge=0.0, le=100.0)
    stiffness: float = _f(0.0, "N·m/rad", "k, spring to ground", ge=0.0, le=10000.0)
    rest_angle: float = _f(0.0, "rad", "the spring's rest angle", ge=-1000.0, le=1000.0)
    pinion_radius: float = _f(0.02, "m", "rack: pinion radius r", gt=0.0, le=1.0)
    mass: float = _f(0.5, "kg", "rack: the mass on the rack", ge=0.0, le=1000.0)
    linear_damping: float = _f(5.0, "N·s/m", "rack: damper between mass and wall", ge=0.0, le=1e5)
    linear_stiffness: float = _f(500.0, "N/m", "rack: spring between mass and wall", ge=0.0, le=1e7)
    wall_angle: float = _f(0.5, "rad", "wall: the wall's surface angle", ge=-1000.0, le=1000.0)
    wall_side: str = _f(
        "above", "", "wall: the forbidden side, above or below wall_angle", choices=("above", "below")
    )


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """Which motion estimator runs, and its settings (checked by the estimator registry)."""

    name: str = _f("kf_ca", "", "estimator name; `hbox estimators` lists them", listed=ESTIMATORS)
    settings: Mapping[str, Scalar] = field(default_factory=lambda: types.MappingProxyType({}))


@dataclass(frozen=True, slots=True)
class SafetyParams:
    """Limits the safety layer enforces."""

    torque_limit: float = _f(
        2.5,
        "N·m",
        "|τ| at the knob never exceeds this",
        gt=0.0,
        le=1000.0,
        source="[derived] ±10 V = ±2.74 N·m on the Haptic Box; the target also refuses a limit "
        "above what the connected device can apply",
    )
    velocity_limit: float = _f(
        30.0, "rad/s", "|ω| above this trips a fault", gt=0.0, le=C.MOTOR_MAX_SPEED_KNOB, source="[assumed]"
    )
    watchdog: bool = _f(True, "", "ramp to zero and idle when no host heartbeat is seen")
    heartbeat_timeout: float = _f(
        0.5, "s", "host silence that trips the watchdog", gt=0.0, le=60.0, source="[assumed]"
    )
    stop_ramp: float = _f(
        0.1, "s", "commanded stop: torque ramps to zero over this", ge=0.0, le=5.0, source="[assumed]"
    )
    limit_cycle: bool = _f(
        True,
        "",
        "a limit cycle at the torque limit (the written torque reversing between ±limit_cycle_level "
        "of the limit, limit_cycle_reversals times, each within limit_cycle_gap) is a fault, zero torque",
    )
    limit_cycle_reversals: int = _f(
        10,
        "1",
        "reversals of the written torque's sign beyond ±limit_cycle_level × the limit, in one chain, "
        "that make a limit cycle (10: five cycles, 90 ms at the 56 Hz of a released admittance)",
        ge=2,
        le=10000,
        source="[assumed]",
    )
    limit_cycle_gap: float = _f(
        0.05,
        "s",
        "a reversal chains on when it follows the last within this (0.05 s: the half-period of 10 Hz, "
        "above voluntary hand motion, 5-10 Hz)",
        gt=0.0,
        le=1.0,
        source="[assumed]",
    )
    limit_cycle_level: float = _f(
        0.95,
        "1",
        "the level of the limit-cycle and saturation checks, as a fraction of the torque limit",
        gt=0.0,
        le=1.0,
        source="[assumed]",
    )
    saturation_time: float = _f(
        0.0,
        "s",
        "|torque| at or above limit_cycle_level × the limit without a break for this long is a fault; "
        "0 = off (a user pushing into a stiff wall holds the limit as long as they push)",
        ge=0.0,
        le=3600.0,
        source="[assumed]",
    )


@dataclass(frozen=True, slots=True)
class PassivityParams:
    """Passivity observer/controller (Hannaford and Ryu 2002)."""

    enabled: bool = _f(False, "", "observe port energy and add damping to keep it non-negative")
    port: str = _f(
        "motor",
        "",
        "motor | transducer: the port observed, τ_out·Δθ (motor, needs no operator) or "
        "τ_meas·Δθ (the operator's port through the transducer); Δθ from encoder counts",
        choices=("motor", "transducer"),
    )
    max_damping: float = _f(
        2.0, "N·m·s/rad", "the largest damping the controller may add", ge=0.0, le=100.0, source="[assumed]"
    )
    energy_bound: float = _f(
        0.0,
        "J",
        "energy deficit E_b the controller tolerates before it damps: it keeps the port's energy ≥ −E_b "
        "(0: ≥ 0, the plain controller; 0.05 J kicks the bare knob to ≈ 11 rad/s, under the "
        "velocity limit)",
        ge=0.0,
        le=0.05,
        source="[assumed]",
    )


@dataclass(frozen=True, slots=True)
class PlantParams:
    """The simulated Haptic Box (see ``shared/haptic-box.md``). Torques and inertias at the knob."""

    gear_ratio: float = _f(C.GEAR_RATIO, "1", "knob : motor", gt=0.0, le=1000.0, source="[seed] ch. 3")
    rotor_inertia: float = _f(
        C.ROTOR_INERTIA_MOTOR, "kg·m²", "rotor inertia at the motor", ge=0.0, le=1.0, source="[seed] B.1"
    )
    knob_inertia: float = _f(
        C.KNOB_SIDE_INERTIA * C.KNOB_FRONT_FRACTION,
        "kg·m²",
        "knob, in front of the transducer",
        gt=0.0,
        le=1.0,
        source="[assumed]",
    )
    sprocket_inertia: float = _f(
        C.KNOB_SIDE_INERTIA * (1 - C.KNOB_FRONT_FRACTION),
        "kg·m²",
        "sprocket and shaft, behind the transducer",
        gt=0.0,
        le=1.0,
        source="[assumed]",
    )
    motor_friction: float = _f(
        C.MOTOR_FRICTION_KNOB,
        "N·m",
        "motor Coulomb friction at the knob",
        ge=0.0,
        le=10.0,
        source="[derived] no-load current",
    )
    chain_friction: float = _f(
        C.CHAIN_COULOMB_FRICTION,
        "N·m",
        "chain and bearing Coulomb friction",
        ge=0.0,
        le=10.0,
        source="[assumed]",
    )
    viscous_friction: float = _f(
        C.CHAIN_VISCOUS_FRICTION, "N·m·s/rad", "viscous friction", ge=0.0, le=10.0, source="[assumed]"
    )
    stiction_ratio: float = _f(1.0, "1", "breakaway / Coulomb friction", ge=1.0, le=5.0, source="[assumed]")
    chain_compliance: bool = _f(False, "", "model the chain as a spring: two-mass plant")
    chain_stiffness: float = _f(
        C.CHAIN_STIFFNESS, "N·m/rad", "chain stiffness at the knob", gt=0.0, le=1e6, source="[assumed]"
    )
    chain_damping: float = _f(
        C.CHAIN_DAMPING, "N·m·s/rad", "chain damping", ge=0.0, le=100.0, source="[assumed]"
    )
    transducer_compliance: bool = _f(False, "", "model the transducer as a spring (knob separate)")
    transducer_stiffness: float = _f(
        C.TRANSDUCER_STIFFNESS, "N·m/rad", "transducer stiffness", gt=0.0, le=1e6, source="[assumed]"
    )
    transducer_damping: float = _f(
        C.TRANSDUCER_DAMPING, "N·m·s/rad", "transducer damping", ge=0.0, le=100.0, source="[assumed]"
    )
    torque_constant: float = _f(C.MOTOR_TORQUE_CONSTANT, "N·m/A", "K_a", gt=0.0, le=10.0, source="[seed] B.1")
    motor_resistance: float = _f(
        C.MOTOR_RESISTANCE, "Ω", "terminal resistance", gt=0.0, le=100.0, source="[seed] B.1"
    )
    supply_voltage: float = _f(
        C.SUPPLY_VOLTAGE, "V", "amplifier bus: limits current at speed", gt=0.0, le=1000.0, source="[assumed]"
    )
    amp_gain: float = _f(
        C.AMP_GAIN, "A/V", "K_av (negative on the Haptic Box)", ge=-100.0, le=100.0, source="[seed] 6.3"
    )
    reference_limit: float = _f(
        C.AMP_REFERENCE_LIMIT, "V", "± reference range", gt=0.0, le=100.0, source="[seed] 3.1.1"
    )
    dac_bits: int = _f(
        C.DAC_BITS, "bit", "DAC resolution over ±reference_limit", ge=1, le=32, source="[seed] B.5"
    )
    peak_current: float = _f(
        C.AMP_PEAK_CURRENT, "A", "amplifier peak current", gt=0.0, le=1000.0, source="[seed] C.3"
    )
    continuous_current: float = _f(
        C.AMP_CONTINUOUS_CURRENT, "A", "amplifier continuous current", gt=0.0, le=1000.0, source="[seed] C.3"
    )
    peak_time: float = _f(
        C.AMP_PEAK_TIME,
        "s",
        "time at peak current before I²t fold-back",
        gt=0.0,
        le=100.0,
        source="[assumed]",
    )
    current_lag: float = _f(
        C.AMP_CURRENT_LAG, "s", "current-loop first-order lag (0: none)", ge=0.0, le=1.0, source="[assumed]"
    )
    encoder_counts: int = _f(
        C.ENCODER_COUNTS_PER_MOTOR_REV, "counts/rev", "at the motor, 4X", ge=4, le=10**9, source="[seed] 6.1"
    )
    encoder_phase: float = _f(
        C.ENCODER_PHASE, "count", "offset from an edge at power-up", ge=0.0, lt=1.0, source="[assumed]"
    )
    monitor_counts: int = _f(
        C.MONITOR_COUNTS_PER_MOTOR_REV,
        "counts/rev",
        "monitor, at the motor",
        ge=4,
        le=10**9,
        source="[seed] 6.1",
    )
    timebase: float = _f(
        C.COUNTER_TIMEBASE_HZ, "Hz", "edge time stamp clock", gt=0.0, le=1e10, source="[seed] B.6"
    )
    transducer_gain: float = _f(C.TRANSDUCER_GAIN, "N·m/V", "K_t", gt=0.0, le=1000.0, source="[seed] 6.3")
    transducer_noise: float = _f(
        C.TRANSDUCER_NOISE, "V", "white noise rms", ge=0.0, le=10.0, source="[assumed]"
    )
    adc_bits: int = _f(C.ADC_BITS, "bit", "ADC resolution over ±adc_range", ge=1, le=32, source="[seed] B.5")
    adc_range: float = _f(C.ADC_RANGE, "V", "ADC ± range", gt=0.0, le=100.0, source="[seed] B.5")
    encoder_sign: int = _f(
        1,
        "1",
        "+1, or -1: the encoder counts down where a positive knob torque turns (a wiring fault to test)",
        ge=-1,
        le=1,
    )
    amplifier_sign: int = _f(
        1,
        "1",
        "+1, or -1: multiplies amp_gain, a swapped motor lead (a wiring fault to test; the device "
        "still describes itself with amp_gain)",
        ge=-1,
        le=1,
    )
    substeps: int = _f(
        C.SIM_SUBSTEPS,
        "1",
        "integration sub-steps per tick (≥ 10 kHz overall)",
        ge=1,
        le=1000,
        source="[assumed]",
    )


@dataclass(frozen=True, slots=True)
class OperatorRows:
    """script = csv: θ_i(t) as a table, interpolated linearly, ω_i the segment's slope, the
    grasp flag the one of the segment's first row, the last row held (ω_i = 0)."""

    t: tuple[float, ...] = _f(
        (), "s", "breakpoint times, increasing", ge=0.0, le=1e6, max_items=MAX_OPERATOR_ROWS
    )
    theta: tuple[float, ...] = _f(
        (), "rad", "intended angle at each time", ge=-1000.0, le=1000.0, max_items=MAX_OPERATOR_ROWS
    )
    grasped: tuple[bool, ...] = _f(
        (), "", "grasp flag of each row (empty: always grasped)", max_items=MAX_OPERATOR_ROWS
    )


@dataclass(frozen=True, slots=True)
class OperatorParams:
    """The simulated hand: inertia, damping and grasp stiffness tied to an intended angle."""

    script: str = _f("hold", "", "what the intended angle θ_i(t) does", choices=OPERATOR_SCRIPTS)
    csv: str = _f(
        "",
        "",
        "script = csv: a CSV file (columns t, theta [, grasped]) read into rows when the set is "
        "loaded: beside the set file, or inside the target's --data-dir; always empty once validated",
    )
    rows: OperatorRows = field(default_factory=OperatorRows)
    hand_inertia: float = _f(
        C.HAND_INERTIA, "kg·m²", "hand inertia at the knob", ge=0.0, le=1.0, source="[assumed]"
    )
    grasp_damping: float = _f(
        C.GRASP_DAMPING, "N·m·s/rad", "grasp damping", ge=0.0, le=100.0, source="[assumed]"
    )
    grasp_stiffness: float = _f(
        C.GRASP_STIFFNESS, "N·m/rad", "grasp stiffness", ge=0.0, le=1e5, source="[assumed]"
    )
    scale: float = _f(1.0, "1", "multiplies the script's angles (and so its speeds)", gt=0.0, le=100.0)


@dataclass(frozen=True, slots=True)
class FaultParams:
    """One scheduled fault."""

    kind: str = _f("amp-fault", "", "|".join(FAULT_KINDS), choices=FAULT_KINDS)
    at: float = _f(0.0, "s", "start time", ge=0.0, le=1e6)
    duration: float = _f(0.0, "s", "0: until the end of the run", ge=0.0, le=1e6)
    counts: int = _f(8, "counts", "encoder-glitch: counts added at once", ge=-(10**6), le=10**6)


@dataclass(frozen=True, slots=True)
class WallParams:
    """A stiff wall on the simulated knob (the remote environment of a teleoperation follower).

    One-sided spring-damper at the knob, in front of the transducer: with penetration
    p = θ − θ_w (side above) or θ_w − θ (below), τ_w = ∓(K_w·p + B_w·θ̇) while p > 0, never
    pulling; zero when ``enabled`` is false (the plant is then unchanged, bit for bit).
    """

    enabled: bool = _f(False, "", "put the wall on the simulated knob")
    angle: float = _f(0.5, "rad", "the wall's surface angle θ_w", ge=-1000.0, le=1000.0)
    side: str = _f("above", "", "the forbidden side: above or below angle", choices=("above", "below"))
    stiffness: float = _f(50.0, "N·m/rad", "K_w, the wall's stiffness", ge=0.0, le=1e5, source="[assumed]")
    damping: float = _f(
        0.05, "N·m·s/rad", "B_w, the wall's damping while in contact", ge=0.0, le=100.0, source="[assumed]"
    )


@dataclass(frozen=True, slots=True)
class SimParams:
    """Everything the simulated device needs."""

    seed: int = _f(0, "", "seed of every noise source", ge=0, le=2**63 - 1)
    plant: PlantParams = field(default_factory=PlantParams)
    operator: OperatorParams = field(default_factory=OperatorParams)
    faults: tuple[FaultParams, ...] = ()
    wall: WallParams = field(default_factory=WallParams)


@dataclass(frozen=True, slots=True)
class DeviceParams:
    """Which device backend the target drives, and its settings (checked by the backend).

    ``hbox-target --device NAME[:ARG]`` sets ``name`` and ``arg``; ``hbox devices``
    lists the installed backends and their settings. The device is fixed for the
    life of a target: a deploy that changes this table is refused.
    """

    name: str = _f("sim", "", "device backend; `hbox devices` lists them")
    arg: str = _f("", "", "the backend's argument, e.g. a serial port path (NAME:ARG)")
    settings: Mapping[str, Scalar] = field(default_factory=lambda: types.MappingProxyType({}))


@dataclass(frozen=True, slots=True)
class TeleopParams:
    """Bilateral teleoperation (``controller.mode`` = teleop-position-position or
    teleop-position-force): the peer target, the coupling's gains, the time-domain passivity
    controller, peer-loss handling and the delay line (a test facility, see docs/protocol.md)."""

    peer: str = _f("", "", "the peer target's device id (empty: no teleoperation)")
    role: str = _f(
        "leader",
        "",
        "leader | follower (position-force: the follower tracks)",
        choices=("leader", "follower"),
    )
    coupling_stiffness: float = _f(
        2.0,
        "N·m/rad",
        "K_c: position-position spring, and the position-force follower's P gain",
        ge=0.0,
        le=1000.0,
        source="[assumed]",
    )
    coupling_damping: float = _f(
        0.02,
        "N·m·s/rad",
        "B_c: position-position damper, and the position-force follower's D gain",
        ge=0.0,
        le=100.0,
        source="[assumed]",
    )
    force_gain: float = _f(
        1.0,
        "1",
        "position-force: the leader feels force_gain × the follower's interaction force",
        ge=0.0,
        le=100.0,
    )
    force_source: str = _f(
        "transducer",
        "",
        "position-force follower's interaction force: transducer (measured) or coupling (−τ_PD, estimated)",
        choices=("transducer", "coupling"),
    )
    passivity: bool = _f(
        False, "", "time-domain passivity: energy observers on both sides, damping the excess"
    )
    max_damping: float = _f(
        100.0,
        "N·m·s/rad",
        "the largest damping the passivity controller adds; it never takes the coupling's torque "
        "through zero (β ≤ τ/ω), so it cannot ring as a plain discrete damper of β·T/J ≥ 2 "
        "would, and a bound below what the excess needs lets the channel generate energy",
        ge=0.0,
        le=100.0,
        source="[assumed]",
    )
    reference_rate: float = _f(
        15.0,
        "rad/s",
        "position-force follower: its reference (the leader's angle) moves at most this fast, so a "
        "jump after a gap in the leader's samples is a ramp, not a step at the torque limit",
        gt=0.0,
        le=1e6,
        source="[assumed]",
    )
    energy_reserve: float = _f(
        0.02,
        "J",
        "the most energy the passivity controller keeps in reserve (what the peer put in and "
        "this side has not taken out); older energy is forgotten, never spent (0: strictly passive)",
        ge=0.0,
        le=100.0,
        source="[assumed]",
    )
    peer_loss_periods: int = _f(
        50,
        "ticks",
        "no new peer sample for this many periods: the coupling ramps to zero",
        ge=1,
        le=100000,
        source="[assumed]",
    )
    loss_ramp: float = _f(
        0.02,
        "s",
        "the coupling torque's ramp to zero (peer lost) and back",
        ge=0.0,
        le=5.0,
        source="[assumed]",
    )
    delay: float = _f(
        0.0,
        "s",
        "test facility: round-trip delay added on the peer path (half in each direction)",
        ge=0.0,
        le=10.0,
    )
    jitter: float = _f(
        0.0, "s", "test facility: extra one-way delay, uniform in [0, jitter]", ge=0.0, le=10.0
    )
    loss: float = _f(0.0, "1", "test facility: fraction of peer samples dropped", ge=0.0, le=0.99)
    seed: int = _f(0, "", "test facility: seed of the delay line's jitter and loss", ge=0, le=2**63 - 1)


@dataclass(frozen=True, slots=True)
class _Body:
    name: str = _f("", "", "a short name for the set")
    description: str = _f("", "", "what the set is for")
    loop: LoopParams = field(default_factory=LoopParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    environment: EnvironmentParams = field(default_factory=EnvironmentParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    safety: SafetyParams = field(default_factory=SafetyParams)
    passivity: PassivityParams = field(default_factory=PassivityParams)
    sim: SimParams = field(default_factory=SimParams)
    device: DeviceParams = field(default_factory=DeviceParams)
    teleop: TeleopParams = field(default_factory=TeleopParams)


T = TypeVar("T")


# --------------------------------------------------------------------------- validation
_KIND_NAMES: Final[Mapping[type, str]] = {bool: "bool", int: "int", float: "float", str: "str"}


def _rule(meta: Mapping[str, Any], kind: type = float) -> Rule:
    """A field's scalar rule (its ``ge``/``gt``/``le``/``lt`` and choices): the one checker
    the settings and the wire codec use too. A set's integers are strict (``2.0`` is not one)."""
    gt, lt = meta.get("gt"), meta.get("lt")
    return Rule(
        _KIND_NAMES[kind],
        gt if gt is not None else meta.get("ge"),
        lt if lt is not None else meta.get("le"),
        exclusive_minimum=gt is not None,
        exclusive_maximum=lt is not None,
        choices=_choices(meta) or (),
        strict=True,
    )


def _rule_text(meta: Mapping[str, Any], kind: type = float) -> str:
    """A numeric field's rule in words (``""`` for one without bounds, and for strings and
    flags unless they have choices): the words of every error about it."""
    bounded = any(meta.get(k) is not None for k in ("ge", "gt", "le", "lt"))
    if (kind in (int, float) and bounded) or (kind is str and _choices(meta)):
        return _rule(meta, kind).text()
    if kind is str and meta.get("listed") is not None:
        return Rule("str", choices=tuple(meta["listed"])).text()
    return ""


def _choices(meta: Mapping[str, Any]) -> tuple[str, ...] | None:
    """A field's allowed strings: fixed, or asked of a registry now."""
    choices = meta.get("choices")
    return tuple(choices) if choices is not None else None


def _check_scalar(
    path: str, value: Any, kind: type, meta: Mapping[str, Any], errors: list[tuple[str, str]]
) -> Any:
    """``value`` checked against the field's :class:`~hapticbox.common.settings.Rule` and
    normalised (an int for a float field gives a float); None, with the error appended, if not."""
    rule = _rule(meta, kind)
    what, checked = rule.problem(value)
    if not what:
        return checked
    shown = value
    if kind is float and isinstance(value, int) and not isinstance(value, bool) and what != "is not a number":
        with contextlib.suppress(OverflowError):
            shown = float(value)  # as the set will hold it: 5000 is shown 5000.0
    if what == "is out of range" and "inertia" in path.rsplit(".", 1)[-1] and shown < 0:
        what = "is negative inertia"
    errors.append((path, rule.message(shown, what)))
    return None


def _unknown(path: str, key: str, valid: list[str]) -> tuple[str, str]:
    near = difflib.get_close_matches(key, valid, n=1)
    hint = f" (did you mean {near[0]!r}?)" if near else ""
    return (f"{path}{key}", f"unknown key{hint}; valid keys: {', '.join(sorted(valid))}")


def _build(cls: type[T], data: Any, path: str, errors: list[tuple[str, str]]) -> T | None:
    if not isinstance(data, Mapping):
        errors.append((path.rstrip(".") or "<set>", f"expected a table, got {data!r}"))
        return None
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for key in data:
        if key not in fields:
            errors.append(_unknown(path, str(key), list(fields)))
    kwargs: dict[str, Any] = {}
    n_errors = len(errors)
    for name, f in fields.items():
        if name not in data:
            continue
        value = data[name]
        hint = hints[name]
        fpath = f"{path}{name}"
        if dataclasses.is_dataclass(hint):
            kwargs[name] = _build(hint, value, f"{fpath}.", errors)  # type: ignore[arg-type]
        elif typing.get_origin(hint) is tuple and not dataclasses.is_dataclass(typing.get_args(hint)[0]):
            kwargs[name] = _check_array(fpath, value, typing.get_args(hint)[0], f.metadata, errors)
        elif typing.get_origin(hint) is tuple:
            item_cls = typing.get_args(hint)[0]
            if not isinstance(value, list):
                errors.append((fpath, f"expected an array of tables, got {value!r}"))
                continue
            kwargs[name] = tuple(
                _build(item_cls, item, f"{fpath}[{i}].", errors) for i, item in enumerate(value)
            )
        elif typing.get_origin(hint) in (Mapping, dict) or hint is Mapping:
            kwargs[name] = _settings(fpath, value, errors)
        else:
            kwargs[name] = _check_scalar(fpath, value, hint, f.metadata, errors)
    if len(errors) > n_errors:
        return None
    return cls(**kwargs)


def _check_array(
    path: str, value: Any, kind: type, meta: Mapping[str, Any], errors: list[tuple[str, str]]
) -> tuple[Any, ...]:
    """An array of scalars: its length checked before any element; the first bad element named."""
    if not isinstance(value, (list, tuple)):
        errors.append((path, f"expected an array, got {_short(value)}"))
        return ()
    cap = meta.get("max_items")
    if cap is not None and len(value) > cap:
        errors.append((path, f"{len(value)} items: at most {cap}"))
        return ()
    out = []
    mine: list[tuple[str, str]] = []
    for i, v in enumerate(value):
        checked = _check_scalar(f"{path}[{i}]", v, kind, meta, mine)
        if mine:
            bad = sum(1 for rest in value[i + 1 :] if _check_scalar("", rest, kind, meta, []) is None)
            more = f" ({bad} more bad items after it)" if bad else ""
            errors.append((mine[0][0], mine[0][1] + more))
            return ()
        out.append(checked)
    return tuple(out)


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text)} characters)"


def _settings(path: str, value: Any, errors: list[tuple[str, str]]) -> Mapping[str, Scalar]:
    if not isinstance(value, Mapping):
        errors.append((path, f"expected a table of settings, got {value!r}"))
        return types.MappingProxyType({})
    out: dict[str, Scalar] = {}
    for k, v in value.items():
        if isinstance(v, float) and not math.isfinite(v):
            errors.append((f"{path}.{k}", f"{v!r} is not finite (NaN and Inf are refused)"))
        elif not isinstance(v, (bool, int, float, str)):
            errors.append((f"{path}.{k}", f"{v!r} is not a number, boolean or string"))
        else:
            out[str(k)] = v
    return types.MappingProxyType(dict(sorted(out.items())))


def _cross_checks(body: _Body, errors: list[tuple[str, str]]) -> None:
    errors.extend(mode_catalogue().check(body.controller))  # the mode's own settings
    errors.extend(importlib.import_module(ESTIMATOR_REGISTRY).check_name(body.estimator.name))
    errors.extend(_teleop_errors(body))
    plant = body.sim.plant
    if plant.continuous_current > plant.peak_current:
        errors.append(
            (
                "sim.plant.continuous_current",
                f"{plant.continuous_current!r} exceeds peak_current {plant.peak_current!r}",
            )
        )
    if body.loop.rate * plant.substeps < 10000.0:
        need = math.ceil(10000.0 / body.loop.rate)
        errors.append(
            (
                "sim.plant.substeps",
                f"{plant.substeps} at {body.loop.rate:g} Hz integrates below 10 kHz: must be ≥ {need}",
            )
        )
    for sign in ("encoder_sign", "amplifier_sign"):
        if getattr(plant, sign) == 0:
            errors.append((f"sim.plant.{sign}", "0 is not allowed: must be 1 or -1"))
    errors.extend(_excitation_errors(body.controller.excitation, body.safety.torque_limit))
    errors.extend(_lead_errors(body))
    op = body.sim.operator
    errors.extend(_rows_errors(op.rows))
    if op.script == "csv" and not op.rows.t and not any(f == _CSV for f, _ in errors):
        errors.append(
            (
                "sim.operator.rows",
                "script = 'csv' needs rows: [sim.operator.rows] t = [...], theta = [...] "
                "(or sim.operator.csv naming a file, in a set file loaded from disk)",
            )
        )


#: the largest low-frequency gain 1/(1 − a) the current-lag lead may have (a = e^(−T/τ_c)): its
#: gain at the Nyquist frequency is then (1 + a)/(1 − a) ≤ 7, so one encoder count under a stiff
#: spring is not turned into a torque step many times larger (τ_c ≤ T/ln(4/3) ≈ 3.5 T)
LEAD_GAIN_MAX: Final = 4.0


def _lead_errors(body: _Body) -> list[tuple[str, str]]:
    """controller.lag_compensation: the lead's gain bounded for the loop period, and no passivity
    controller with it (the observer would see the led torque, not the delivered one, and
    overstate the port's dissipation: that combination carries no passivity claim)."""
    tau_c = body.controller.lag_compensation
    if tau_c <= 0.0:
        return []
    period = 1.0 / body.loop.rate
    a = math.exp(-period / tau_c)
    out: list[tuple[str, str]] = []
    if 1.0 / (1.0 - a) > LEAD_GAIN_MAX:
        most = period / math.log(LEAD_GAIN_MAX / (LEAD_GAIN_MAX - 1.0))
        out.append(
            (
                "controller.lag_compensation",
                f"{tau_c:g} s at {body.loop.rate:g} Hz gives the lead a gain of {1.0 / (1.0 - a):.3g} "
                f"(high frequencies ×{(1.0 + a) / (1.0 - a):.3g}): must be ≤ {most:.3g} s "
                f"(gain ≤ {LEAD_GAIN_MAX:g})",
            )
        )
    if body.passivity.enabled:
        out.append(
            (
                "controller.lag_compensation",
                "cannot be used with passivity.enabled: the observer would count the led torque, not "
                "the torque the amplifier delivers (switch one off)",
            )
        )
    return out


#: the prefix of the teleoperation modes' names (their registry is hapticbox.target.teleop)
TELEOP_MODE_PREFIX: Final = "teleop-"


def _teleop_errors(body: _Body) -> list[tuple[str, str]]:
    """[teleop]: a teleoperation mode needs a peer, a peer needs a teleoperation mode, and the
    peer is a device id."""
    tp = body.teleop
    teleop_mode = body.controller.mode.startswith(TELEOP_MODE_PREFIX)
    if teleop_mode and not tp.peer:
        return [("teleop.peer", f"controller.mode {body.controller.mode!r} needs the peer target's id")]
    if tp.peer and not teleop_mode:
        return [
            (
                "teleop.peer",
                f"{tp.peer!r} is set, but controller.mode {body.controller.mode!r} is no teleoperation "
                "mode (teleop-position-position or teleop-position-force)",
            )
        ]
    if tp.peer:
        from hapticbox.common.errors import KeyExprError
        from hapticbox.common.keys import validate_device_id

        try:
            validate_device_id(tp.peer)
        except KeyExprError as e:
            return [("teleop.peer", str(e))]
    return []


def _rows_errors(rows: OperatorRows) -> list[tuple[str, str]]:
    out = []
    n = len(rows.t)
    if len(rows.theta) != n:
        out.append(("sim.operator.rows.theta", f"{len(rows.theta)} values for {n} times: one per time"))
    if rows.grasped and len(rows.grasped) != n:
        out.append(
            ("sim.operator.rows.grasped", f"{len(rows.grasped)} values for {n} times: one per time, or none")
        )
    for i in range(1, n):
        if rows.t[i] <= rows.t[i - 1]:
            out.append(
                ("sim.operator.rows.t", f"t[{i}] = {rows.t[i]!r} does not increase: times must increase")
            )
            break
    return out


def _excitation_errors(x: ExcitationParams, torque_limit: float) -> list[tuple[str, str]]:
    """The excitation table: one torque per time, times increasing, |τ| within the set's limit."""
    out = []
    n = len(x.t)
    if len(x.torque) != n:
        out.append(("controller.excitation.torque", f"{len(x.torque)} values for {n} times: one per time"))
    for i in range(1, n):
        if x.t[i] <= x.t[i - 1]:
            out.append(
                ("controller.excitation.t", f"t[{i}] = {x.t[i]!r} does not increase: times must increase")
            )
            break
    for i, tau in enumerate(x.torque):
        if abs(tau) > torque_limit:
            out.append(
                (
                    f"controller.excitation.torque[{i}]",
                    f"{tau!r} N·m is beyond the torque limit: must be within ±safety.torque_limit "
                    f"= {torque_limit:g} N·m",
                )
            )
            break
    return out


# --------------------------------------------------------------------------- files
_CSV = "sim.operator.csv"
_NO_DIR = (
    "a set sent to a target names no file the target opens: send the script as rows "
    "([sim.operator.rows] t = [...], theta = [...], grasped = [...]; `hbox deploy FILE` reads a CSV "
    "beside FILE into rows), or start the target with --data-dir DIR and name a file inside DIR"
)


class _FileRefusedError(Exception):
    """Why a file was not read: the path and the rule, never its content."""


def _read_bounded(path: Path, *, regular_only: bool, follow: bool = True) -> bytes:
    """At most :data:`MAX_FILE_BYTES` of ``path``: its type and size checked before reading, and
    never more than the cap read whatever the size said (a /proc file says 0)."""
    flags = os.O_RDONLY | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NONBLOCK", 0)
    if not follow:
        flags |= getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise _FileRefusedError("no such file") from None
    except OSError as e:
        raise _FileRefusedError(f"cannot open it ({e.strerror or type(e).__name__})") from None
    try:
        st = os.fstat(fd)
        if regular_only and not stat.S_ISREG(st.st_mode):
            raise _FileRefusedError("not a regular file")
        if stat.S_ISREG(st.st_mode) and st.st_size > MAX_FILE_BYTES:
            raise _FileRefusedError(f"{st.st_size} bytes: larger than the {MAX_FILE_BYTES}-byte limit")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        chunks: list[bytes] = []
        size = 0
        while size <= MAX_FILE_BYTES:
            chunk = os.read(fd, MAX_FILE_BYTES + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > MAX_FILE_BYTES:
            raise _FileRefusedError(f"more than the {MAX_FILE_BYTES}-byte limit")
        return b"".join(chunks)
    except OSError as e:
        raise _FileRefusedError(f"cannot read it ({e.strerror or type(e).__name__})") from None
    finally:
        os.close(fd)


def _inside(data_dir: Path, name: str) -> Path:
    """``name`` resolved inside ``data_dir``; refused, before the file is touched, when it is
    absolute, climbs with ``..`` or resolves (through a symlink) outside the directory."""
    if not name or "\x00" in name:
        raise _FileRefusedError("not a file name")
    posix, windows = PurePosixPath(name), PureWindowsPath(name)
    if posix.is_absolute() or windows.is_absolute() or windows.drive or name.startswith(("/", "\\")):
        raise _FileRefusedError("an absolute path: name a file inside the target's data dir, relative to it")
    if ".." in posix.parts or ".." in windows.parts:
        raise _FileRefusedError("'..' would leave the target's data dir")
    try:
        root = data_dir.resolve(strict=True)
        if not root.is_dir():
            raise _FileRefusedError("the target's data dir is not a directory")
        resolved = (root / posix).resolve()
    except (OSError, RuntimeError):  # a symlink loop (RuntimeError before Python 3.13)
        raise _FileRefusedError("cannot be resolved inside the target's data dir") from None
    if not resolved.is_relative_to(root):
        raise _FileRefusedError("leaves the target's data dir (a symlink out of it)")
    return resolved


def _csv_meta(name: str) -> Mapping[str, Any]:
    return next(f.metadata for f in dataclasses.fields(OperatorRows) if f.name == name)


def _parse_operator_csv(data: bytes) -> dict[str, list[Any]]:
    """Columns t, theta [, grasped] as the plain ``sim.operator.rows`` table, every value checked
    here against the rows' rules so that no refusal quotes what the file holds."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise _FileRefusedError("not UTF-8 text") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    t: list[float] = []
    theta: list[float] = []
    grasped: list[bool] = []
    rules = {name: _rule(_csv_meta(name)) for name in ("t", "theta")}
    try:
        header = [h.strip() for h in next(reader, [])]
        if "t" not in header or "theta" not in header:
            raise _FileRefusedError(
                "needs a first line naming the columns t and theta (and optionally grasped)"
            )
        it, ith = header.index("t"), header.index("theta")
        ig = header.index("grasped") if "grasped" in header else None
        for row in reader:
            line = reader.line_num
            if not row or all(not c.strip() for c in row):
                continue
            if len(t) >= MAX_OPERATOR_ROWS:
                raise _FileRefusedError(f"more than {MAX_OPERATOR_ROWS} rows")
            try:
                values = {"t": float(row[it]), "theta": float(row[ith])}
                g = row[ig].strip() if ig is not None and ig < len(row) else ""
                grip = float(g) != 0.0 if g else True
            except (ValueError, IndexError):
                raise _FileRefusedError(f"line {line}: t and theta (and grasped) must be numbers") from None
            for col, v in values.items():
                if rules[col].problem(v)[0]:
                    raise _FileRefusedError(f"line {line}: {col} must be {rules[col].text()}")
            if t and values["t"] <= t[-1]:
                raise _FileRefusedError(f"line {line}: t must increase")
            t.append(values["t"])
            theta.append(values["theta"])
            grasped.append(grip)
    except csv.Error:
        raise _FileRefusedError(f"line {reader.line_num}: not valid CSV") from None
    if not t:
        raise _FileRefusedError("has no rows")
    return {"t": t, "theta": theta, "grasped": grasped if ig is not None else []}


def _inline_csv(
    data: Mapping[str, Any], *, data_dir: Path | None, set_dir: Path | None, errors: list[tuple[str, str]]
) -> Mapping[str, Any]:
    """``data`` with ``sim.operator.csv`` read into ``sim.operator.rows`` (and emptied).

    ``data_dir``: the file must be inside it (a target's --data-dir). ``set_dir``: the folder of
    the set file the user named (host-local): a relative path is taken from there. Neither: a
    named file is refused. A refusal is appended to ``errors``; the data is returned without
    the file so that the rest of the set is still validated."""
    sim = data.get("sim") if isinstance(data, Mapping) else None
    if not isinstance(sim, Mapping):
        return data
    op = sim.get("operator")
    if not isinstance(op, Mapping):
        return data
    name = op.get("csv")
    if not isinstance(name, str) or not name:
        return data  # absent, empty, or not a string (_build says so)
    new_op = {k: v for k, v in op.items() if k != "csv"}
    out = {**data, "sim": {**sim, "operator": new_op}}
    shown = _short(name)
    if "rows" in op:
        errors.append((_CSV, f"{shown}: name a file or give rows, not both"))
        return out
    try:
        if data_dir is not None:
            path = _inside(data_dir, name)
            raw = _read_bounded(path, regular_only=True, follow=False)
        elif set_dir is not None:
            raw = _read_bounded(set_dir / Path(name).expanduser(), regular_only=True)
        else:
            errors.append((_CSV, f"{shown}: {_NO_DIR}"))
            return out
        new_op["rows"] = _parse_operator_csv(raw)
    except _FileRefusedError as e:
        errors.append((_CSV, f"{shown}: {e}"))
    return out


# --------------------------------------------------------------------------- the set
def _to_plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return [_to_plain(v) for v in obj]
    return obj


@dataclass(frozen=True)
class ParameterSet:
    """A validated, immutable parameter set. Build it with :meth:`from_toml`, :meth:`load` or
    :meth:`from_dict`; every section is a frozen dataclass (``pset.safety.torque_limit``)."""

    body: _Body = field(default_factory=_Body)

    # --- construction -----------------------------------------------------
    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], *, data_dir: Path | None = None, _set_dir: Path | None = None
    ) -> ParameterSet:
        """Validate a plain set. ``data_dir``: a ``sim.operator.csv`` is read from inside this
        directory (a target's --data-dir) into rows; without it a named file is refused."""
        errors: list[tuple[str, str]] = []
        data = _inline_csv(data, data_dir=data_dir, set_dir=_set_dir, errors=errors)
        body = _build(_Body, data, "", errors)
        if body is not None:
            _cross_checks(body, errors)
        if errors or body is None:
            raise ParameterError(errors or [("<set>", "invalid")])
        return cls(body)

    @classmethod
    def from_toml(
        cls,
        text: str,
        *,
        device: DeviceParams | None = None,
        data_dir: Path | None = None,
        _set_dir: Path | None = None,
    ) -> ParameterSet:
        """Parse and validate a TOML set. ``device``: the table a set without ``[device]`` takes
        (a target's own, for a deploy: a set file need not name the device it is deployed to).
        ``data_dir``: the target's --data-dir, the only place a ``sim.operator.csv`` is read
        from (checked and read into rows); without it a set naming a file is refused."""
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ParameterError([("<toml>", f"not valid TOML: {e}")]) from None
        except RecursionError:  # e.g. 2000 nested arrays: refused, not a traceback
            raise ParameterError([("<toml>", "not a parameter set: nested too deeply")]) from None
        if device is not None and "device" not in data:
            data["device"] = _to_plain(device)
        return cls.from_dict(data, data_dir=data_dir, _set_dir=_set_dir)

    @classmethod
    def load(cls, path: str | Path) -> ParameterSet:
        """A set file on this machine. One larger than a deploy message
        (:data:`MAX_FILE_BYTES`) is refused before it is read, so every command refuses what
        ``hbox deploy`` would. A ``sim.operator.csv`` in it is a file of the user's, taken
        relative to the set file's folder, checked (a regular file within the size cap) and
        read into ``sim.operator.rows``: nothing sent or run from the set names a path."""
        p = Path(path)
        try:
            raw = _read_bounded(p, regular_only=False)
            text = raw.decode("utf-8")
        except _FileRefusedError as e:
            raise ParameterError([("<file>", f"cannot read {_short(str(path))}: {e}")]) from None
        except UnicodeDecodeError:
            raise ParameterError([("<file>", f"cannot read {_short(str(path))}: not UTF-8 text")]) from None
        return cls.from_toml(text, _set_dir=p.parent)

    @classmethod
    def default(cls) -> ParameterSet:
        return cls.from_dict({})

    # --- access -------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.body.name

    @property
    def loop(self) -> LoopParams:
        return self.body.loop

    @property
    def controller(self) -> ControllerParams:
        return self.body.controller

    @property
    def environment(self) -> EnvironmentParams:
        return self.body.environment

    @property
    def estimator(self) -> EstimatorParams:
        return self.body.estimator

    @property
    def safety(self) -> SafetyParams:
        return self.body.safety

    @property
    def passivity(self) -> PassivityParams:
        return self.body.passivity

    @property
    def teleop(self) -> TeleopParams:
        return self.body.teleop

    @property
    def sim(self) -> SimParams:
        return self.body.sim

    @property
    def device(self) -> DeviceParams:
        return self.body.device

    def to_dict(self) -> dict[str, Any]:
        """The canonical plain form: every field, defaults filled in."""
        plain: dict[str, Any] = _to_plain(self.body)
        return plain

    @cached_property
    def hash(self) -> str:
        """SHA-256 (hex) of the canonical JSON form."""
        canon = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(canon.encode()).hexdigest()

    def to_toml(self) -> str:
        """The set as TOML; ``from_toml(to_toml())`` gives the same hash."""
        return dumps_toml(self.to_dict())

    def get(self, key: str) -> Any:
        """A value by dotted path, e.g. ``"environment.stiffness"``."""
        node: Any = self.to_dict()
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                raise ParameterError([(key, "no such field")])
            node = node[part]
        return node

    def with_values(self, updates: Mapping[str, Any], *, data_dir: Path | None = None) -> ParameterSet:
        """A new, revalidated set with dotted-path fields replaced (``hbox set``). A
        ``sim.operator.csv`` among them replaces the rows, read from inside ``data_dir``
        (refused without it)."""
        data = self.to_dict()
        if "sim.operator.csv" in updates and "sim.operator.rows" not in updates:
            del data["sim"]["operator"]["rows"]
        errors: list[tuple[str, str]] = []
        for key, value in updates.items():
            parts = key.split(".")
            node: Any = data
            ok = True
            for depth, part in enumerate(parts[:-1]):
                nxt = node.get(part) if isinstance(node, dict) else None
                settings = depth == len(parts) - 2 and part == "settings"
                if not isinstance(nxt, dict) and not settings:
                    errors.append((key, f"no such section {'.'.join(parts[: depth + 1])!r}"))
                    ok = False
                    break
                node = node.setdefault(part, {})
            if ok:
                node[parts[-1]] = value
        if errors:
            raise ParameterError(errors)
        return ParameterSet.from_dict(data, data_dir=data_dir)

    def __repr__(self) -> str:
        return f"ParameterSet(name={self.name!r}, hash={self.hash[:12]})"


def parse_value(text: str) -> Scalar:
    """A CLI value: TOML syntax if it parses (``2.5``, ``true``, ``"x"``), else the bare string."""
    try:
        v = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    if isinstance(v, (bool, int, float, str)):
        return v
    return text


def parse_assignments(items: list[str]) -> dict[str, Scalar]:
    """``["a.b=1", ...]`` to ``{"a.b": 1}``; a malformed item is a :class:`ParameterError`."""
    out: dict[str, Scalar] = {}
    errors = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            errors.append((item, "expected KEY=VALUE"))
            continue
        out[key.strip()] = parse_value(value.strip())
    if errors:
        raise ParameterError(errors)
    return out


# --------------------------------------------------------------------------- TOML out
def _toml_scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    raise TypeError(f"cannot write {v!r} as TOML")


def toml_scalar(v: Scalar) -> str:
    """A scalar as TOML writes it, which :func:`parse_value` reads back as the same value and
    type (a string is quoted: ``"1"`` stays the string "1")."""
    return _toml_scalar(v)


def _toml_string(text: str) -> str:
    """A TOML basic string. Not ``json.dumps`` as is: it writes a character beyond the BMP as a
    surrogate pair (``\\ud83d\\ude42``), which TOML refuses; and TOML wants DEL escaped."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else _toml_string(k)


def dumps_toml(data: Mapping[str, Any], prefix: str = "") -> str:
    """Write nested tables, arrays of tables and scalars (the subset parameter sets use)."""
    lines: list[str] = []
    tables: list[tuple[str, Any]] = []
    for k, v in data.items():
        if isinstance(v, Mapping) or (isinstance(v, list) and v and isinstance(v[0], Mapping)):
            tables.append((k, v))
        elif isinstance(v, list):
            lines.append(f"{_toml_key(k)} = [{', '.join(_toml_scalar(x) for x in v)}]")
        else:
            lines.append(f"{_toml_key(k)} = {_toml_scalar(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}{_toml_key(k)}"
        if isinstance(v, list):
            for item in v:
                out += f"\n[[{name}]]\n" + dumps_toml(item, f"{name}.")
        else:
            scalars = {kk: vv for kk, vv in v.items() if not _is_table(vv)}
            nested = {kk: vv for kk, vv in v.items() if _is_table(vv)}
            out += f"\n[{name}]\n" + dumps_toml(scalars, f"{name}.")
            if nested:
                out += dumps_toml(nested, f"{name}.")
    return out


def _is_table(v: Any) -> bool:
    return isinstance(v, Mapping) or (isinstance(v, list) and bool(v) and isinstance(v[0], Mapping))


@dataclasses.dataclass(frozen=True)
class FieldInfo:
    """One field of a parameter set, as ``hbox params --describe`` lists it."""

    path: str  #: dotted name, as ``--set`` takes it (``[]``: an entry of an array of tables)
    kind: str  #: bool, int, float, str, or "array of <kind>"
    default: str  #: the default, as Python writes it
    unit: str  #: SI unit ("" for none)
    rule: str  #: what a value must be
    source: str  #: where the default comes from (thesis section, datasheet, [assumed])
    meaning: str = ""  #: what the field is


#: the open tables of a set, each checked against what its owner declares
_SETTINGS_TABLES: Final[Mapping[str, str]] = {
    "controller.settings": "the mode's own settings, as the mode declares them (none for the built-in modes)",
    "estimator.settings": "the estimator's settings: `hbox estimators` lists them with defaults and rules",
    "device.settings": "the device backend's settings: `hbox devices` lists them",
}


def fields_info() -> list[FieldInfo]:
    """Every field of a parameter set, in file order."""
    rows: list[FieldInfo] = []

    def walk(cls: type, path: str) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            hint = hints[f.name]
            if dataclasses.is_dataclass(hint):
                walk(hint, f"{path}{f.name}.")  # type: ignore[arg-type]
            elif typing.get_origin(hint) is tuple and dataclasses.is_dataclass(typing.get_args(hint)[0]):
                walk(typing.get_args(hint)[0], f"{path}{f.name}[].")
            elif f"{path}{f.name}" in _SETTINGS_TABLES:
                rows.append(
                    FieldInfo(f"{path}{f.name}", "table", "{}", "", _SETTINGS_TABLES[f"{path}{f.name}"], "")
                )
            elif f.metadata:
                m = f.metadata
                kind = hint if hint in _KIND_NAMES else typing.get_args(hint)[0]
                rule = _rule_text(m, kind)
                kind_name = _KIND_NAMES.get(kind, getattr(kind, "__name__", str(kind)))
                if m.get("max_items") is not None:
                    rule = f"array of at most {m['max_items']}" + (f", each {rule}" if rule else "")
                    kind_name = f"array of {kind_name}"
                default = "[]" if f.default == () else repr(f.default)
                rows.append(
                    FieldInfo(f"{path}{f.name}", kind_name, default, m["unit"], rule, m["source"], m["doc"])
                )

    walk(_Body, "")
    return rows


def describe() -> list[tuple[str, str, str, str, str]]:
    """Every field as ``(path, default, unit, rule, source)``: for docs and ``hbox params``."""
    return [(f.path, f.default, f.unit, f.rule, f.source) for f in fields_info() if f.kind != "table"]
