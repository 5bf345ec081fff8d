"""Deploys straight into a TargetDaemon (its loop in its own process; no zenoh, no hypothesis):
the daemon process's RSS per kind of set, to tell a leak in the deploy path from the fuzz run's
transport and allocator memory.

    .venv/bin/python benchmarks/fuzz/deploy_direct.py N [TRACEMALLOC_FRAMES]

Phases, N deploys each (``refused-huge``: 100, of 50 distinct 1 MB texts): a refused value
(torque_limit < 0), an unknown field, a 1 MB refused text, text that is no TOML, accepted sets
(1 of 997 stiffnesses). Prints the RSS (VmRSS, KiB) after each quarter and each phase, after a
``gc.collect()``; with frames > 0 also the Python heap's growth (tracemalloc) and its top sites.
"""

from __future__ import annotations

import gc
import os
import sys
import time
import tracemalloc
from collections.abc import Callable

from hapticbox.common.params import ParameterSet
from hapticbox.target.service import TargetDaemon


def rss() -> int:
    with open(f"/proc/{os.getpid()}/status", encoding="ascii") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS"))


def main() -> None:
    n = int(sys.argv[1])
    frames = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    base = ParameterSet.default()
    daemon = TargetDaemon("direct", base, realtime=False, stall_timeout=600.0)
    daemon.start(timeout=300)
    good = base.to_toml()
    phases: dict[str, Callable[[int], str]] = {
        "refused-value": lambda i: good.replace("torque_limit = 2.5", f"torque_limit = -{i + 1}.0", 1),
        "refused-unknown-field": lambda i: good + f"\n[environment]\nfield_{i} = {i}\n",
        "refused-huge": lambda i: good + "\n# " + ("x" * 1_000_000) + f"{i}\n[safety]\nbogus_{i} = 1\n",
        "garbage": lambda i: f"name = [[[{i}",
        "accepted": lambda i: base.with_values({"environment.stiffness": 1.0 + (i % 997) * 0.01}).to_toml(),
    }
    if frames:
        tracemalloc.start(frames)
    try:
        for name, make in phases.items():
            count = 100 if name == "refused-huge" else n
            texts = [make(i) for i in range(min(count, 50 if name == "refused-huge" else count))]
            gc.collect()
            snap0 = tracemalloc.take_snapshot() if frames else None
            r0, t0 = rss(), time.monotonic()
            oks = 0
            for k, text in enumerate(texts * max(1, count // len(texts))):
                oks += daemon.deploy(text, "alice", force=True).ok
                if k and k % max(1, count // 4) == 0:
                    print(f"  {name}: {k}: rss {rss() - r0:+d} KiB", flush=True)
            del texts
            gc.collect()
            r1 = rss()
            line = (
                f"{name}: {count} deploys ({oks} ok) in {time.monotonic() - t0:.0f} s: "
                f"RSS {r0} -> {r1} ({r1 - r0:+d} KiB)"
            )
            if snap0 is not None:
                stats = tracemalloc.take_snapshot().compare_to(snap0, "traceback")
                stats.sort(key=lambda s: s.size_diff, reverse=True)
                line += f"; py heap {sum(s.size_diff for s in stats) // 1024:+d} KiB"
                for s in stats[:6]:
                    where = " <- ".join(f"{f.filename.rsplit('/', 2)[-1]}:{f.lineno}" for f in s.traceback)
                    line += f"\n    {s.size_diff / 1024:+.1f} KiB {s.count_diff:+d} blocks {where}"
            print(line, flush=True)
    finally:
        daemon.close()


if __name__ == "__main__":
    main()
