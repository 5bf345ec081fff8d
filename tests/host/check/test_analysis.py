"""The check's criteria on made-up recordings: each can fail."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.host.check import analysis, plan
from hapticbox.host.check.analysis import Held, Take

T = 1e-3


@pytest.mark.parametrize(("misses", "result"), [(0, "PASS"), (30, "PASS"), (31, "FAIL")])
def test_timing_fails_above_the_share_of_missed_ticks(misses: int, result: str) -> None:
    late = np.full(3000, 5e-5)
    late[:misses] = 0.6 * T  # later than T/2: a miss
    row = analysis.timing(np.random.default_rng(1).permutation(late), [], T, max_fraction=0.01)
    assert row.result == result
    assert row.measured.startswith(f"{misses} misses in 3000 ticks")


def test_an_overrun_fault_fails_the_timing() -> None:
    assert analysis.timing(np.zeros(100), ["overrun"], T).result == "FAIL"


def test_the_device_watchdog_time_is_read_from_the_serial_backends_event_text() -> None:
    text = "device watchdog: outputs zeroed 50.125 ms after the last command (device clock), at sample 9"
    assert analysis.watchdog_event(text) == 50.125
    assert analysis.watchdog_event("device re-armed (ARM acknowledged)") is None


@pytest.mark.parametrize(
    ("gain", "sign"), [(-1.0, "normal"), (0.9, "reversed"), (0.05, "none"), (math.nan, "none")]
)
def test_the_held_transducer_sign(gain: float, sign: str) -> None:
    assert Held(gain, 0.0, 0.01).sign == sign


def _direction_take(counts_per_newton_metre: float) -> Take:
    """A knob that moves counts ∝ the torque written (a made-up plant), on the direction table."""
    play = plan.direction(ParameterSet.default())
    tt = np.arange(0.0, play.duration, T)
    tau = np.interp(tt, play.t, play.torque)
    count = np.round(np.cumsum(tau) * counts_per_newton_metre)
    zeros = np.zeros_like(tt)
    ch = {"count": count, "tau_out": tau, "velocity": zeros, "safety_state": zeros + 1, "fault": zeros}
    return Take(play, ch, tt, T)


@pytest.mark.parametrize(
    ("k", "held", "result", "words"),
    [
        (50.0, Held(-1.0, 0.0, 0.01), "PASS", ""),
        (-50.0, Held(-1.0, 0.0, 0.01), "FAIL", "flip sim.plant.encoder_sign"),
        (-50.0, Held(1.0, 0.0, 0.01), "FAIL", "flip sim.plant.amplifier_sign"),
        (0.0, Held(-1.0, 0.0, 0.01), "FAIL", "stuck encoder"),
        (0.0, Held(0.0, 0.0, 0.01), "FAIL", "stuck encoder or no torque"),
    ],
)
def test_the_direction_diagnosis(k: float, held: Held, result: str, words: str) -> None:
    row = analysis.direction(_direction_take(k), held, analysis.Device("sim", 14222.2))
    assert row.result == result
    assert words in row.expected


def test_a_serial_device_is_told_what_to_rewire() -> None:
    row = analysis.direction(_direction_take(-50.0), Held(-1.0, 0.0, 0.01), analysis.Device("serial", None))
    assert "swap the encoder's A and B channels" in row.expected
    assert "sim.plant" not in row.expected


def test_the_targets_fault_event_gives_the_device_watchdog_time() -> None:
    text = (
        "device: the device watchdog tripped (no valid command in time): outputs zeroed in the device "
        "200.125 ms after the last valid command (device clock; watchdog 200 ms), at sample 4711"
    )
    assert analysis.watchdog_event(text) == 200.125
    assert analysis.watchdog_event("device: the device stopped streaming: no sample for 3 periods") is None


def _free_knob_take(c_dev: float, inertia: float = 1e-3) -> Take:
    """A free knob (inertia J, no friction) on the direction table, counted at ``c_dev`` counts/rev
    and estimated by a loop that uses the same figure."""
    play = plan.direction(ParameterSet.default())
    tt = np.arange(0.0, play.duration, T)
    tau = np.interp(tt, play.t, play.torque)
    theta = np.cumsum(np.cumsum(tau / inertia) * T) * T
    count = np.round(theta * c_dev / (2 * np.pi))
    zeros = np.zeros_like(tt)
    ch = {
        "count": count,
        "position": count * 2 * np.pi / c_dev,
        "tau_out": tau,
        "velocity": zeros,
        "safety_state": zeros + 1,
        "fault": zeros,
    }
    return Take(play, ch, tt, T)


@pytest.mark.parametrize(
    ("set_cpr", "dev_cpr", "set_tpv", "result", "words"),
    [
        (None, 14222.2, None, "PASS", "the device's 14222.2"),
        (14222.2, 14222.2, None, "PASS", "and the set's 14222.2"),
        (10000.0, 14222.2, None, "FAIL", "the set says 10000 counts/rev, the device says 14222.2"),
        (14222.2, None, None, "PASS", "the set's 14222.2 (the device's own figure was not available)"),
        (None, 14222.2, 0.2, "FAIL", "the set says 0.2 N·m/V, the device says -0.273789"),
    ],
)
def test_counts_per_rev_compares_the_sets_figures_with_the_devices(
    set_cpr: float | None, dev_cpr: float | None, set_tpv: float | None, result: str, words: str
) -> None:
    device = analysis.Device(
        "serial",
        set_cpr,
        device_counts_per_rev=dev_cpr,
        torque_per_volt=-0.273789,
        set_torque_per_volt=set_tpv,
    )
    row = analysis.counts_per_rev(_free_knob_take(14222.2), device)
    assert row.result == result, row
    assert words in row.expected


def test_the_device_watchdog_row() -> None:
    sim = analysis.Device("sim", 14222.2)
    assert analysis.watchdog(sim, None, T) == analysis.Result(
        "device watchdog", "SKIP", "—", "not applicable (no device watchdog)"
    )
    serial = analysis.Device("serial", None, watchdog_ms=200.0)
    row = analysis.watchdog(serial, None, T)
    assert (row.result, row.measured) == ("SKIP", "configured: 200 ms")
    assert "no trip seen" in row.expected
    assert analysis.watchdog(serial, 200.5, T).result == "PASS"
    late = analysis.watchdog(serial, 203.0, T)
    assert late.result == "FAIL"
    assert "≤ the watchdog 200 ms + one period (201 ms)" in late.expected
    before = analysis.watchdog(
        analysis.Device("serial", None, watchdog_ms=200.0, last_watchdog_ms=200.0), None, T
    )
    assert before.result == "PASS"
    assert "last trip, before the check" in before.measured
    default = analysis.watchdog(analysis.Device("serial", None), 3.0, T)
    assert default.result == "PASS"
    assert "3 periods" in default.expected


def test_the_drill_decides_the_device_watchdog_row() -> None:
    serial = analysis.Device("serial", None, watchdog_ms=200.0, last_watchdog_ms=150.0)
    drilled = analysis.watchdog(serial, None, T, analysis.Drill(periods=205, seen_ms=200.4, waited=10.4))
    assert drilled.result == "PASS"
    assert drilled.measured == (
        "outputs zeroed 200.4 ms after the last valid command (device clock; drill: 205 commands withheld)"
    )
    late = analysis.watchdog(serial, None, T, analysis.Drill(periods=205, seen_ms=201.2, waited=10.4))
    assert late.result == "FAIL"
    assert "the device zeroes late" in late.expected
    # a drill that saw no trip fails, whatever an earlier trip said
    none = analysis.watchdog(serial, 200.0, T, analysis.Drill(periods=205, seen_ms=None, waited=10.4))
    assert none.result == "FAIL"
    assert none.measured == "no trip: 205 commands withheld, nothing zeroed within 10.4 s"
    assert "its watchdog does not work" in none.expected
    # a refused drill: SKIP with the reason; an earlier trip is shown, never passed as a drill
    refused = analysis.Drill(refused="drill refused: the target is idle")
    shown = analysis.watchdog(serial, None, T, refused)
    assert (shown.result, shown.expected) == ("SKIP", "not drilled: drill refused: the target is idle")
    assert "an earlier trip zeroed the outputs 150 ms" in shown.measured
    bare = analysis.Device("serial", None, watchdog_ms=200.0)
    row = analysis.watchdog(bare, None, T, refused)
    assert (row.result, row.expected) == ("SKIP", "not drilled: drill refused: the target is idle")
    # a backend the target says has no device watchdog
    plugin = analysis.Device("plugin", None)
    no_wd = analysis.Drill(refused="not applicable (no device watchdog): the plugin backend has none")
    assert analysis.watchdog(plugin, None, T, no_wd).expected == "not applicable (no device watchdog)"
