"""The delay line: releases after half the round trip plus at most the jitter; drops at its rate; seeded."""

from __future__ import annotations

from hapticbox.target.teleop.delay import DelayLine


def test_transparent_line() -> None:
    assert DelayLine().transparent
    assert not DelayLine(delay=0.01).transparent


def test_half_the_round_trip_each_way() -> None:
    line: DelayLine[int] = DelayLine(delay=0.05)
    line.push(1.0, 1)
    assert line.due(1.0249) == []
    assert line.due(1.0251) == [1]


def test_jitter_is_bounded_and_seeded() -> None:
    def releases(seed: int) -> list[float]:
        line: DelayLine[int] = DelayLine(delay=0.02, jitter=0.004, seed=seed)
        for i in range(200):
            line.push(float(i), i)
        return [t for t, _, _ in sorted(line._heap)]

    a, b, c = releases(1), releases(1), releases(2)
    assert a == b
    assert a != c
    extra = [t - float(i) - 0.01 for i, t in enumerate(a)]
    assert min(extra) >= 0.0
    assert max(extra) <= 0.004
    assert max(extra) > 0.003  # it does jitter


def test_loss_rate() -> None:
    line: DelayLine[int] = DelayLine(loss=0.05, seed=3)
    for i in range(20000):
        line.push(0.0, i)
    assert 0.04 < line.dropped / 20000 < 0.06
    assert len(line.due(0.0)) == 20000 - line.dropped
