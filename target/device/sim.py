"""The simulated Haptic Box: a thin stateful backend over the pure :func:`plant.step`.

Each :meth:`read` advances the plant by one period under the command written
during the previous tick (zero-order hold) and returns the sensors at the new
instant, so a loop of read → compute → write sees the one-sample delay a real
DAQ loop has. Ground truth is available from :meth:`truth` for evaluation
only; nothing on the control path may call it.

**The operator's script restarts on START.** The script gives the hand's intent
θ_i(τ), ω_i(τ) and grasp at *script time* τ (s), which is the device time t unless
the device was started later than t = 0:

* a device **opened** for a loop (:meth:`SimDevice.open`: ``hbox-target``, the Rig)
  holds the hand at the script's first pose, τ = 0, until its first activation;
* an **activation** at t₀ > 0 (INACTIVE → ACTIVE: the safety layer's START,
  :meth:`SimDevice.activate`) restarts the script: τ = t − t₀, and re-anchors the hand
  where the knob lies, θ_i'(τ) = θ_i(τ) + θ_knob(t₀) − θ_i(0) (rad), so the grasp spring
  K_g·(θ_i − θ_knob) does not jump at START (after a hold the offset is 0: the knob was
  held at θ_i(0)). Every later START restarts it again;
* otherwise (never opened nor activated: ``hbox trace``, the estimator bench; started at
  t = 0: the batch sweeps, ``Loop.start`` before the first tick) τ = t, bit for bit as
  before.

So a target booted long before its START runs the whole script from the START on
(``flick-release`` no longer ends a second after boot, before anyone pressed start),
whenever that is. Only the script's origin moves: the plant step, the device clock t
and the fault schedule (``sim.faults[].at``, device time) are unchanged. A set
deployed meanwhile keeps the hold, or t₀ and the offset.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from hapticbox.common import constants as C
from hapticbox.common.errors import DeviceError, ParameterError
from hapticbox.common.params import ParameterSet, SimParams
from hapticbox.target.device import plant
from hapticbox.target.device.base import Device, DeviceReading, GroundTruth, Lifecycle
from hapticbox.target.device.operator import Intent, OperatorScript
from hapticbox.target.device.plant import PlantModel, SimCommand, SimState


class RestartedScript(OperatorScript):
    """An operator script on its own clock and anchor: ``script(t)`` is the set's script at
    τ = t − t₀, its angle moved by ``offset`` (see the module docstring).

    ``origin`` is t₀, s of device time; ``offset`` rad. It is an :class:`OperatorScript`
    (the plant calls it as one), built around one rather than from a name.
    """

    def __init__(self, inner: OperatorScript, origin: float = 0.0, offset: float = 0.0) -> None:
        # not OperatorScript.__init__: the script is ``inner``'s, already built
        self.inner = inner
        self.name = inner.name
        self.scale = inner.scale
        self.origin = origin
        self.offset = offset

    def __call__(self, t: float) -> Intent:
        th, om, grasped = self.inner(t - self.origin)
        return th + self.offset, om, grasped


class HeldScript(OperatorScript):
    """An operator script held at its first pose: ``script(t)`` is the set's script at τ = 0."""

    def __init__(self, inner: OperatorScript) -> None:
        # not OperatorScript.__init__: the script is ``inner``'s, already built
        self.inner = inner
        self.name = inner.name
        self.scale = inner.scale

    def __call__(self, t: float) -> Intent:
        return self.inner(0.0)


@dataclass(frozen=True)
class _Prepared:
    """A deploy's device-side part, built off the tick: the new model and its script's clocks."""

    model: PlantModel
    script: OperatorScript
    restarted: RestartedScript
    held: HeldScript


class SimDevice(Device):
    """The simulated Haptic Box: the physics model, the operator's hand and scheduled faults."""

    backend = "sim"

    def __init__(self, sim: SimParams | None = None, period: float = C.SAMPLE_PERIOD) -> None:
        super().__init__()
        self._truth = GroundTruth()
        self.model = PlantModel(sim if sim is not None else SimParams())
        self.period = period
        self.counts_per_rev = self.model.counts_per_rev
        self.monitor_counts_per_rev = self.model.monitor_counts_per_rev
        self.timebase_hz = self.model.timebase
        self.torque_per_volt = self.model.torque_per_volt()
        self.transducer_gain = self.model.K_t
        self.reference_limit = self.model.ref_limit
        self.state: SimState = self.model.initial_state()
        #: device time t₀ at which the operator's script last restarted, s (0: never)
        self.script_origin = 0.0
        #: the restarted script's angle offset θ_knob(t₀) − θ_i(0), rad
        self.script_offset = 0.0
        #: the hand is held at τ = 0 until the first START (set by :meth:`open`)
        self.script_held = False
        self._script: OperatorScript = self.model.script
        self._restarted = RestartedScript(self._script)
        self._held = HeldScript(self._script)
        self._reference = 0.0
        self._enable = False
        self._command = SimCommand()
        self._reading = DeviceReading()
        self._fill(self._reading, self.state)

    # --- lifecycle ----------------------------------------------------------
    def open(self) -> None:
        """Opened for a loop: the hand holds the script's first pose until the first START."""
        self.script_held = True
        self._use_script()

    def activate(self) -> None:
        """INACTIVE → ACTIVE (a START), and the operator's script starts again (module doc)."""
        was = self.lifecycle
        super().activate()
        if was is Lifecycle.INACTIVE and (self.script_held or self.state.t > 0.0):
            self.script_held = False
            self.script_origin = self.state.t
            self.script_offset = self.state.theta[2] - self._script(0.0)[0]
            self._use_script()

    def _use_script(self) -> None:
        """The model's script: held, restarted, or the plain one while τ = t (the same calls as
        ever). Reference assignments only (a deploy's reconfigure calls it on the tick)."""
        r = self._restarted
        r.origin = self.script_origin
        r.offset = self.script_offset
        if self.script_held:
            self.model.script = self._held
        elif self.script_origin != 0.0 or self.script_offset != 0.0:
            self.model.script = r
        else:
            self.model.script = self._script

    # --- hooks --------------------------------------------------------------
    def _read(self) -> DeviceReading:
        if self._command.reference != self._reference or self._command.enable != self._enable:
            self._command = SimCommand(self._reference, self._enable)
        self.state = plant.step(self.state, self._command, self.model, self.period)
        self._fill(self._reading, self.state)
        return self._reading

    def _write_reference(self, volts: float) -> None:
        self._reference = volts

    def _write_enable(self, enabled: bool) -> None:
        self._enable = enabled

    def _fault_lines_asserted(self) -> bool:
        return self.state.amp_fault or self.state.estop

    @staticmethod
    def _fill(r: DeviceReading, s: SimState) -> None:
        r.t = s.t
        r.count = s.count
        r.edge_ticks = s.edge_ticks
        r.edge_count = s.edge_count
        r.transducer_v = s.transducer_v
        r.amp_fault = s.amp_fault
        r.estop = s.estop

    # --- optional hooks -----------------------------------------------------
    def prepare(self, pset: ParameterSet, running: ParameterSet) -> _Prepared | None:
        """A new operator script, fault schedule or seed is swapped in at a tick; the plant
        itself is fixed while the target runs."""
        if pset.sim == running.sim:
            return None
        if pset.sim.plant != running.sim.plant:
            raise ParameterError(
                [
                    (
                        "sim.plant",
                        "the simulated plant is fixed while the target runs: "
                        "restart hbox-target with --params to change it",
                    )
                ]
            )
        model = PlantModel(pset.sim)
        return _Prepared(model, model.script, RestartedScript(model.script), HeldScript(model.script))

    def reconfigure(self, prepared: object) -> None:
        """On the tick: the new model and script, on the script clock already running (the hold,
        or t₀ and the offset, kept)."""
        if isinstance(prepared, _Prepared):
            self.model = prepared.model
            self._script = prepared.script
            self._restarted = prepared.restarted
            self._held = prepared.held
            self._use_script()

    def ground_truth(self) -> GroundTruth:
        s, g = self.state, self._truth
        g.theta = s.theta[2]
        g.omega = s.omega[2]
        g.alpha = s.alpha
        return g

    # --- simulation only ----------------------------------------------------
    @property
    def command(self) -> SimCommand:
        """The command the amplifier holds now (reference V, enable)."""
        return SimCommand(self._reference, self._enable)

    def truth(self) -> SimState:
        """Ground truth (evaluation only: never on the control path)."""
        return self.state

    def inject(self, kind: str, active: bool = True, counts: int = 0) -> None:
        """Raise or clear a fault at run time: encoder-glitch (adds ``counts``),
        stuck-encoder, amp-fault, transducer-disconnect, estop."""
        if kind == "encoder-glitch":
            self.state = plant.with_faults(self.state, glitch=counts)
            return
        if kind not in plant.FAULT_BITS:
            raise DeviceError(f"unknown fault {kind!r}: one of {', '.join(plant.FAULT_BITS)}")
        bit = plant.FAULT_BITS[kind]
        self.state = plant.with_faults(
            self.state, set_bits=bit if active else 0, clear_bits=0 if active else bit
        )
        if kind in ("amp-fault", "estop"):
            # the lines follow at once, as the hardware's would
            self.state = replace(
                self.state,
                amp_fault=bool(self.state.faults & plant.AMP_FAULT),
                estop=bool(self.state.faults & plant.ESTOP),
            )
