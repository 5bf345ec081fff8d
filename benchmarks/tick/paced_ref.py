"""The machine's own slowdown after a wait: 64 float multiply-adds (the tick bench's *ref*)
timed back to back and paced at 1 and 10 kHz, sleeping to ``spin`` before each deadline and
spinning the rest, SCHED_FIFO 80, gc frozen. p50 / p99 µs per variant.

    .venv/bin/python benchmarks/tick/paced_ref.py

If the reference work slows down paced as the tick does, the paced tick's figures are the
machine's (a vCPU that has waited, even spinning), not the tick code's.
"""

from __future__ import annotations

import gc
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench import _ref_work, machine_line, wait_until

VARIANTS = (
    ("back to back", 0, 0),
    ("1 kHz, spin the last 200 µs (the real-time clock)", 1_000_000, 200_000),
    ("1 kHz, spin the last 900 µs", 1_000_000, 900_000),
    ("10 kHz, spin the last 50 µs (the real-time clock)", 100_000, 50_000),
    ("10 kHz, spin the whole period", 100_000, 100_000),
    ("back to back, again", 0, 0),
)


def run(period: int, spin: int, n: int = 3000) -> tuple[float, float]:
    c = time.perf_counter_ns
    out = []
    deadline = c() + period
    for _ in range(n):
        if period:
            wait_until(deadline, spin)
            deadline += period
        t0 = c()
        _ref_work()
        out.append(c() - t0)
    out.sort()
    return out[len(out) // 2] / 1e3, out[int(len(out) * 0.99)] / 1e3


def main() -> int:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    gc.freeze()
    gc.disable()
    print(machine_line())
    print("| variant | ref p50 µs | ref p99 µs |\n|---|---|---|")
    for label, period, spin in VARIANTS:
        p50, p99 = run(period, spin)
        print(f"| {label} | {p50:.2f} | {p99:.2f} |")
    print("after:", machine_line())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
