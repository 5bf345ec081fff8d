"""The loop bench: its statistics on synthetic lateness with known answers, and one short real run.

The end-to-end run checks the files and that the numbers are sane, never a
timing threshold: speed is measured by the bench, not asserted by tests.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hapticbox.host.bench import loop as bl
from hapticbox.host.cli.main import main

T = 1e-3


def test_percentiles_of_a_known_ramp() -> None:
    late = np.arange(1001) * 1e-6  # 0 .. 1000 µs
    p = bl.percentiles(late)
    assert p["p50"] == pytest.approx(500e-6)
    assert p["p99"] == pytest.approx(990e-6)
    assert p["p99.9"] == pytest.approx(999e-6)
    assert set(p) == {"p50", "p99", "p99.9"}


def test_percentiles_skip_nan_and_of_nothing_are_nan() -> None:
    assert bl.percentiles([1.0, math.nan, 3.0])["p50"] == pytest.approx(2.0)
    assert all(math.isnan(v) for v in bl.percentiles([]).values())


def test_misses_are_ticks_later_than_half_a_period() -> None:
    late = np.array([0.0, 10e-6, 0.5e-3, 0.5001e-3, 2e-3, 20e-3])
    assert bl.count_misses(late, T) == 3  # exactly T/2 is not a miss
    assert bl.count_misses(late, 2 * T) == 2  # at 500 Hz, T/2 = 1 ms
    assert bl.count_misses([], T) == 0


def test_stalls_and_their_episodes() -> None:
    late = np.zeros(100)
    late[10] = 0.6e-3
    late[11] = 2.5e-3  # one episode of two ticks
    late[50] = 5e-3  # and one of one
    late[70] = 0.4e-3  # not a stall
    assert bl.count_stalls(late) == 3
    assert bl.count_stalls(late, 1e-3) == 2
    assert bl.stall_episodes(late) == [(10, 2, 2.5e-3), (50, 1, 5e-3)]
    assert bl.stall_episodes(np.zeros(5)) == []
    edge = np.array([1e-3, 1e-3, 0.0, 1e-3])  # stalls at both ends
    assert bl.stall_episodes(edge) == [(0, 2, 1e-3), (3, 1, 1e-3)]


def test_lateness_stats_and_the_goal() -> None:
    rng = np.random.default_rng(0)
    late = rng.uniform(0, 20e-6, 20_000)
    s = bl.lateness_stats(late, T)
    assert s["ticks"] == 20_000
    assert s["misses"] == 0
    assert s["stalls"] == 0
    assert 0 < s["p50"] < s["p99"] < s["p99.9"] <= s["max"] <= 20e-6
    assert bl.goal_met(s)
    late[123] = 3e-3
    s = bl.lateness_stats(late, T)
    assert (s["misses"], s["stalls"], s["stall_episodes"]) == (1, 1, 1)
    assert s["max"] == pytest.approx(3e-3)
    assert s["worst_stalls"] == [pytest.approx(3e-3)]
    assert s["over"]["50us"] == 1
    assert not bl.goal_met(s)  # one miss
    slow = bl.lateness_stats(np.full(1000, 60e-6), T)
    assert slow["misses"] == 0
    assert not bl.goal_met(slow)  # p99.9 above 50 µs


def test_body_stats_ratio_and_lost() -> None:
    b = bl.body_stats([1e-4, 2e-4, 3e-4, math.nan])
    assert b["p50"] == pytest.approx(2e-4)
    assert b["max"] == pytest.approx(3e-4)
    assert bl.ratio(2.0, 4.0) == 0.5
    assert bl.ratio(0.0, 0.0) == 1.0
    assert math.isinf(bl.ratio(1.0, 0.0))
    assert math.isnan(bl.ratio(math.nan, 1.0))
    assert bl.lost_in([5, 6, 7, 10, 11, 15]) == (5, 2)
    assert bl.lost_in([1]) == (0, 0)


def test_cpu_times_delta() -> None:
    before = {"cpu": {"steal": 1.0, "irq": 2.0, "softirq": 3.0}}
    after = {"cpu": {"steal": 4.0, "irq": 2.0, "softirq": 5.0}, "cpu9": {"steal": 1.0}}
    assert bl.cpu_delta(before, after) == {"cpu": {"steal": 3.0, "irq": 0.0, "softirq": 2.0}}


def test_a_short_real_run_writes_sane_results(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "loop"
    code = main(["bench", "loop", "--seconds", "2", "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "[target]" in err
    assert "[loop]" in err
    assert "[clock]" in err
    assert "[sleep]" in err
    for name in ("results.md", "results.json", "lateness.png", "run.h5", "params.toml"):
        assert (out / name).is_file(), name
    assert (out / "lateness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = json.loads((out / "results.json").read_text())
    assert res["rate_hz"] == 1000
    assert res["machine"]["nproc"] == os.cpu_count()
    phases = {p["name"]: p for p in res["phases"]}
    assert set(phases) == {"target", "loop", "clock", "sleep"}
    for p in phases.values():
        s = p["lateness"]
        assert 1500 <= s["ticks"] <= 2100  # about 2 s at 1 kHz
        assert 0 <= s["p50"] <= s["p99"] <= s["p99.9"] <= s["max"] < 1.0
        assert len(p["load_before"]) == 3
    target = phases["target"]
    assert target["recording"]["samples"] == target["lateness"]["ticks"]
    assert target["body"]["p50"] > 0  # measured (how fast is the benchmark's business, not a test's)
    st = target["status"]
    # the watchdog saw the bench's heartbeats (else it would have stopped: idle); on a loaded
    # machine a stall may trip the overrun storm instead, the intended safety response
    assert st["state"] == "running" or (st["state"] == "fault" and list(st["faults"]) == ["overrun"]), st
    assert target["target_exit"] == 0
    assert any("gc" in line for line in target["clock_report"])
    assert set(res["ratios"]) == {"target/loop", "target/clock", "target/sleep"}
    md = (out / "results.md").read_text()
    assert "| target |" in md
    assert "p99.9" in md
    assert "lateness.png" in md
