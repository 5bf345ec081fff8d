"""The plant's wiring faults: ``amplifier_sign`` turns the knob against the command,
``encoder_sign`` makes the count run against the knob; the device describes itself the same."""

from __future__ import annotations

from hapticbox.common.params import ParameterSet
from hapticbox.target.device.plant import PlantModel, SimCommand, SimState, step


def _run(**plant: int) -> tuple[PlantModel, SimState]:
    fields = {"sim.operator.script": "release", **{f"sim.plant.{k}": v for k, v in plant.items()}}
    m = PlantModel(ParameterSet.default().with_values(fields).sim)
    s = m.initial_state()
    volts = 0.5 / m.torque_per_volt()  # +0.5 N·m at the knob, by what the device says of itself
    for _ in range(40):
        s = step(s, SimCommand(volts, True), m, 1e-3)
    return m, s


def test_a_positive_torque_turns_and_counts_up_on_a_well_wired_plant() -> None:
    _, s = _run()
    assert s.theta[2] > 0.05
    assert s.count > 100


def test_a_swapped_motor_lead_turns_the_knob_against_the_command() -> None:
    good, s_good = _run()
    m, s = _run(amplifier_sign=-1)
    assert m.torque_per_volt() == good.torque_per_volt()  # what the device says is unchanged
    assert s.theta[2] == -s_good.theta[2]
    assert s.count < -100
    assert s.tau_motor == -s_good.tau_motor


def test_a_swapped_encoder_counts_down_while_the_knob_turns_up() -> None:
    _, s_good = _run()
    m, s = _run(encoder_sign=-1)
    assert s.theta == s_good.theta  # the physics is untouched
    assert s.count < -100
    assert abs(s.count + s_good.count) <= 1  # the same edges, counted the other way
    assert m.counts_per_rev > 0
    assert s.monitor_count == s_good.monitor_count  # the validation encoder is wired apart
