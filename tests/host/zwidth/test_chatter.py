"""The chatter / limit-cycle detector on real simulated runs (batch loop, virtual clock)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hapticbox.host.demo import demo_set
from hapticbox.host.zwidth import chatter, sweep
from hapticbox.target.batch.loop import BatchLoop
from hapticbox.target.device.operator import OperatorScript

Run = tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]


def _demo_run(mode: str, seconds: float = 5.0, limit_cycle: bool = False) -> Run:
    """The demo's set for ``mode`` on the batch loop (the demo script: grasp, turn, flick, let go at
    2.4 s, free until 5 s): t, τ_out, the grasp flag, the torque limit and the streaming chatter ticks.
    The safety layer's limit-cycle fault is off unless ``limit_cycle`` (the detector here is judged
    on what the torque does when nothing stops it)."""
    pset = demo_set(mode).with_values({"safety.limit_cycle": limit_cycle})
    loop = BatchLoop(pset, 1, record=("t", "tau_out"))
    stream = chatter.Streaming(1, loop.limit, loop.period)
    loop.run(round(seconds / loop.period), lambda lp: stream.observe(lp.ticks, lp.tau_out))
    tr = loop.traces()
    t = tr["t"][:, 0]
    script = OperatorScript("demo")
    grasped = np.array([script(float(x))[2] for x in t])
    return t, tr["tau_out"][:, 0], grasped, loop.limit, stream.chatter_ticks * loop.period


@pytest.fixture(scope="module")
def admittance() -> Run:
    return _demo_run("admittance")


def test_admittance_demo_chatters_at_the_limit_only_after_the_hand_lets_go(admittance: Run) -> None:
    t, tau, grasped, limit, _ = admittance
    grasp, free = chatter.analyse(t, tau, limit, {"grasped": grasped, "released": ~grasped})
    assert grasp.stable
    assert grasp.chatter == 0.0
    assert not free.stable
    assert free.chattered
    # the thesis admittance PD on a free knob: ≈ 2.3 s of ±2.5 N·m limit cycle of the 2.6 s free
    assert 1.5 < free.chatter <= free.duration
    a, b = free.chatter_episodes[0]
    assert 2.4 < a < 3.0
    assert b > 4.5
    assert 40 < free.reversal_rate / 2 < 100  # tens of hertz: a limit cycle, not a hand
    assert free.at_limit < free.chatter  # it swings through: only part of the time at the limit
    assert "unstable: chattered at the torque limit for" in free.verdict()
    assert grasp.verdict().startswith("stable")


def test_the_safety_layer_stops_the_admittance_demos_chatter_soon_after_the_release() -> None:
    """With the layer's limit-cycle check on (the default), the same run faults a few cycles after
    the hand lets go (2.4 s) and writes zero torque from then on: the host detector sees no chatter."""
    t, tau, _, limit, _ = _demo_run("admittance", limit_cycle=True)
    zero = np.flatnonzero(np.abs(tau) > 0.0)
    last = t[zero[-1]]
    assert 2.4 < last < 2.8
    assert (tau[t > last] == 0.0).all()
    (whole,) = chatter.analyse(t, tau, limit)
    assert whole.chatter < chatter.CHATTER_UNSTABLE  # stopped before it counts as chatter
    assert np.abs(tau[(t > 2.4) & (t <= last)]).max() >= chatter.SATURATION_LEVEL * limit


def test_streaming_detector_agrees_with_the_offline_one(admittance: Run) -> None:
    t, tau, _, limit, streamed = admittance
    (whole,) = chatter.analyse(t, tau, limit)
    assert streamed[0] == pytest.approx(whole.chatter, abs=1e-9)


def test_impedance_demo_is_stable_in_both_phases() -> None:
    t, tau, grasped, limit, streamed = _demo_run("impedance")
    reports = chatter.analyse(t, tau, limit, {"grasped": grasped, "released": ~grasped})
    assert all(r.stable for r in reports)
    assert np.abs(tau).max() > 0.2  # torque was rendered: the verdict is not about an idle knob
    assert streamed[0] == 0.0


def test_a_hand_reversing_at_the_limit_is_not_chatter() -> None:
    """Saturated pushes one way then the other at 3 Hz (a fast hand) are not a limit cycle; the same
    swings at 60 Hz are; a ring below 10 % of the limit is never oscillation."""
    t = np.arange(0.0, 2.0, 1e-3)
    slow = 2.5 * np.sign(np.sin(2 * np.pi * 3.0 * t))
    fast = 2.5 * np.sign(np.sin(2 * np.pi * 60.0 * t + 0.1))
    small = 0.2 * np.sin(2 * np.pi * 60.0 * t)
    (s,) = chatter.analyse(t, slow, 2.5)
    (f,) = chatter.analyse(t, fast, 2.5)
    (q,) = chatter.analyse(t, small, 2.5)
    assert s.stable
    assert s.chatter == 0.0
    assert s.at_limit > 1.9
    assert not f.stable
    assert f.chatter == pytest.approx(2.0, abs=0.02)
    assert q.stable
    assert q.oscillation == 0.0
    ring = 0.5 * np.sin(2 * np.pi * 60.0 * t)  # ±0.5 N·m at 60 Hz, sustained: oscillation, not chatter
    (r,) = chatter.analyse(t, ring, 2.5)
    assert r.chatter == 0.0
    assert r.oscillated
    assert not r.stable
    decaying = ring * np.exp(-t / 0.05)  # dies within ~0.15 s: a ring, stable
    (d,) = chatter.analyse(t, decaying, 2.5)
    assert d.stable
    assert 0.0 < d.oscillation < chatter.OSCILLATION_UNSTABLE


def test_zwidth_criterion_counts_chatter_at_the_limit() -> None:
    """Admittance k = 2 on the demo's estimator (kf_ca): the released knob's cell limit-cycles at the
    torque limit (the demo's failure) and is unstable, by the chatter rule alone too; the firm hand's
    cell has no chatter."""
    cells = {"k": np.array([2.0]), "b": np.array([0.0]), "I": np.array([0.0])}
    cfg = {"mode": "admittance", "estimator": "kf_ca", "seconds": 2.0}
    off = {"overrides": {"safety.limit_cycle": False}}  # rule 4 judged without the layer's own check
    rel = sweep.run(sweep.Config(case="released", **cfg, **off), cells, workers=1)  # type: ignore[arg-type]
    firm = sweep.run(sweep.Config(case="firm", **cfg, **off), cells, workers=1)  # type: ignore[arg-type]
    on = sweep.run(sweep.Config(case="released", **cfg), cells, workers=1)  # type: ignore[arg-type]
    assert bool(on.metrics.tripped[0])  # by default the layer faults on it: rule 1
    assert not bool(on.stable[0])
    assert rel.metrics.chatter[0] >= 1.0  # most of the 1.85 s after the excitation
    assert not bool(rel.stable[0])
    m = dataclasses.replace(
        rel.metrics, tail_rms=np.zeros(1), saturated=np.zeros(1), tripped=np.zeros(1, dtype=bool)
    )
    assert not bool(m.stable[0])  # rule 4 by itself
    assert firm.metrics.chatter[0] == 0.0  # the firm hand's cell never chatters at the limit
    # (its verdict is the decay rule's: a soft admittance spring hunts under the held pushes,
    # BENCHMARKS.md "The criterion of issue 15")
    assert not bool(firm.metrics.tripped[0])


def test_energy_bounded_pc_with_zero_bound_is_the_stock_controller() -> None:
    """The experiment's controller with E_b = 0 gives the stock motor-port PC's metrics exactly, and
    a bound changes them (the patch is in force)."""
    from hapticbox.host.zwidth import energy_bound

    cells = {"k": np.array([30.0, 60.0]), "b": np.array([0.0, 0.0]), "I": np.array([0.0, 0.0])}
    cfg = energy_bound.best_config("firm", seconds=1.0)
    stock = sweep.run(cfg, cells, workers=1).metrics
    with energy_bound.patched(0.0):
        zero = sweep.run(cfg, cells, workers=1).metrics
    with energy_bound.patched(1e-2):
        bounded = sweep.run(cfg, cells, workers=1).metrics
    for name in ("excitation_rms", "tail_rms", "peak_velocity", "saturated", "chatter"):
        np.testing.assert_array_equal(getattr(zero, name), getattr(stock, name))
    assert not np.array_equal(bounded.tail_rms, stock.tail_rms)
