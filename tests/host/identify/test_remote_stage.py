"""How a designed play becomes the target's excitation tables, and the figures the wire does not
carry (the edge stamps' clock, the loop's counts per revolution), on made-up data: no target."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys

import numpy as np
import pytest
from hapticbox.common.errors import IdentificationError
from hapticbox.common.params import MAX_EXCITATION_ROWS, ParameterSet
from hapticbox.host.identify import remote, session, signals


def _played(tb: remote.Table, period: float) -> np.ndarray:
    """What the excitation mode plays at its ticks: the rows interpolated at k·T, 0 outside."""
    t = np.arange(tb.n) * period
    return np.interp(t, np.asarray(tb.t), np.asarray(tb.torque), left=0.0, right=0.0)


@pytest.mark.parametrize("held", [False, True])
def test_the_tables_play_the_designed_torque_at_every_tick(held: bool) -> None:
    pset = ParameterSet.default()
    free, held_x = session.plays(pset, periods=remote.multisine_periods(pset.loop.rate))
    x = held_x if held else free
    T = 1.0 / pset.loop.rate
    staged, tables = remote.stage(x, pset.loop.rate)
    assert [tb.kind for tb in tables] == (["multisine"] if held else ["multisine", "ramp", "ramp", "kick"])
    # contiguous on the staged time axis, which is the design plus a lead rest per table
    assert tables[0].k0 == 0
    for a, b in itertools.pairwise(tables):
        assert b.k0 == a.k0 + a.n
    assert sum(tb.n for tb in tables) * T == pytest.approx(x.duration + len(tables) * remote.LEAD)
    for tb in tables:
        want = staged.torque((tb.k0 + np.arange(tb.n)) * T)
        want[-1] = 0.0
        np.testing.assert_allclose(_played(tb, T), want, rtol=0, atol=1e-8)
        assert np.all(np.abs(tb.torque) <= pset.safety.torque_limit)
        assert len(tb.t) <= MAX_EXCITATION_ROWS
        assert tb.torque[0] == 0.0
        assert tb.torque[-1] == 0.0
        assert np.all(_played(tb, T)[: round(0.99 * remote.LEAD / T)] == 0.0)  # the lead is at rest
        guard = remote.RAMP_GUARD if tb.kind == "ramp" else signals.TRIP_FRACTION * x.velocity_limit
        assert tb.velocity_guard == pytest.approx(guard)
    # a ramp or a kick needs a few rows (at most 5 per segment), the multisine one per tick
    for tb in tables:
        if tb.kind == "multisine":
            assert len(tb.t) == pytest.approx(staged.multisine.duration / T, abs=5)
        else:
            segs = sum(1 for s in staged.segments if tb.k0 * T <= s.start < (tb.k0 + tb.n) * T)
            assert len(tb.t) <= 5 * segs
    # the staged excitation keeps every designed segment, shifted, in order
    kinds = [s.kind for s in staged.segments if not (s.kind == "rest" and s.duration == remote.LEAD)]
    assert kinds == [s.kind for s in x.segments]


def test_a_table_longer_than_the_mode_takes_is_refused_with_its_size() -> None:
    pset = ParameterSet.default()
    free, _ = session.plays(pset, periods=8)
    with pytest.raises(IdentificationError, match=r"multisine table needs 10\d{3} rows, more than the 10000"):
        remote.stage(free, pset.loop.rate)


def test_multisine_periods_fit_one_table() -> None:
    assert remote.multisine_periods(1000.0) == 6
    assert remote.multisine_periods(500.0) == 8
    with pytest.raises(IdentificationError, match="loop.rate: 4000 Hz leaves room for no multisine period"):
        remote.multisine_periods(4000.0)


def test_the_edge_clock_comes_back_from_the_samples() -> None:
    """Edges at random instants, read at t_k = t₀ + k·T: max(e/t) gives f_tb within 2e-8 (its
    edge times within 1 µs at 40 s of device time)."""
    rng = np.random.default_rng(4)
    hz = 80e6 * (1.0 + rng.uniform(-0.01, 0.01))
    T = 1e-3
    t = 20.0 + np.arange(20000) * T
    edge_t = t - rng.uniform(0.0, T, t.size)  # the latest edge within the last period
    ticks = np.floor(edge_t * hz)
    ticks[::7] = -1.0  # no edge yet / none
    est = remote.estimate_timebase(t, ticks)
    assert est == pytest.approx(hz, rel=2e-8)
    ok = ticks >= 0
    assert np.max(np.abs(ticks[ok] / est - ticks[ok] / hz)) < 1e-6
    assert np.all(ticks[ticks >= 0] / est <= t[ticks >= 0])
    with pytest.raises(IdentificationError, match="fewer than 10 encoder edges"):
        remote.estimate_timebase(t[:5], ticks[:5])


def test_the_loop_counts_per_rev_from_its_angle_at_rest() -> None:
    cpr = 14222.0 * 1.03
    count = np.repeat([0.0, 300.0, -450.0, 1200.0], 80)
    count[200:210] += np.arange(10)  # a moving stretch: not a rest
    position = count * 2.0 * math.pi / cpr + 1e-4  # an offset is fine
    assert remote.loop_counts_per_rev(count, position) == pytest.approx(cpr, rel=1e-9)
    with pytest.raises(IdentificationError, match="counts_per_rev: the loop's figure needs the knob at rest"):
        remote.loop_counts_per_rev(np.zeros(500), np.zeros(500))


def test_the_target_player_loads_no_target_code() -> None:
    """The target player talks over the wire only: importing it (and the fit) in a fresh
    interpreter loads no hapticbox.target module."""
    code = (
        "import sys, hapticbox.host.identify.remote, hapticbox.host.identify.fit\n"
        "print(','.join(m for m in sorted(sys.modules) if m.startswith('hapticbox.target')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == ""


def test_skipped_samples_are_filled_on_the_device_clock_and_long_gaps_spoil_the_table() -> None:
    """A paced device skipped period 3 (in the lead) and periods 7..8 (after it): the series comes
    back on the device clock, as long as it was, aligned from the last gap on; the lead's gap
    repeats the sample before it, the later one interpolates the count and has no edge; a gap of
    more than 3 periods after the lead is a reason, not a record."""
    T = 1e-3
    dev_k = np.array([0, 1, 2, 4, 5, 6, 9, 10, 11, 12, 13, 14], dtype=np.float64)  # device periods
    part = {
        "t": 5.0 + dev_k * T,
        "count": 100.0 + 2.0 * dev_k,  # the knob turning at 2 counts per period
        "edge_ticks": 1000.0 * dev_k,
        "tau_out": dev_k / 10.0,
        "seq": np.arange(dev_k.size, dtype=np.float64),
    }
    out = remote.fill_skips(part, T, lead_ticks=4)
    assert isinstance(out, dict)
    assert out["t"].size == dev_k.size
    np.testing.assert_allclose(np.diff(out["t"]), T)
    # from the last gap on, sample k is the same loop tick as before (table time k·T)
    np.testing.assert_array_equal(out["seq"][-6:], part["seq"][-6:])
    np.testing.assert_allclose(out["t"][-1], part["t"][-1])
    # three samples filled, three dropped at the start: device periods 3..14 remain
    assert list(out["count"][:6]) == [104.0, 108.0, 110.0, 112.0, 114.0, 116.0]  # 3 repeats 2
    assert list(out["edge_ticks"][:6]) == [2000.0, 4000.0, 5000.0, 6000.0, -1.0, -1.0]
    assert list(out["tau_out"][:6]) == [0.2, 0.4, 0.5, 0.6, 0.6, 0.6]  # the command held
    long_gap = dict(part, t=part["t"] + np.where(dev_k >= 9, 2 * T, 0.0))  # 7..10 skipped
    spoiled = remote.fill_skips(long_gap, T, lead_ticks=4, kind="multisine")
    assert isinstance(spoiled, str)
    assert "the multisine table: the device clock stepped 5.000 ms at sample 6" in spoiled
    steady = {k: v[6:] for k, v in part.items()}  # no skip: the samples as they are
    assert remote.fill_skips(steady, T, lead_ticks=3) is steady


def test_every_table_plays_with_the_host_watchdog_on() -> None:
    """An open-loop table must end with its host, whatever the active set says (review finding:
    a stand-alone set with the watchdog off kept playing after the host was killed)."""
    pset = ParameterSet.default().with_values({"safety.watchdog": False})
    free, _ = session.plays(pset, periods=remote.multisine_periods(pset.loop.rate))
    _, tables = remote.stage(free, pset.loop.rate)
    player = remote.TargetPlayer.__new__(remote.TargetPlayer)  # the set builder only: no target
    player.base, player.sim = pset, True
    for tb in tables:
        played = player.table_set(tb, held=False)
        assert played.safety.watchdog
        assert played.controller.mode == "excitation"
