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
