"""The steady-state Kalman gain K∞ (kf_cv_ss, kf_ca_ss): this tree against an older revision.

    .venv/bin/python benchmarks/estimators/steady_gain.py REV

REV's ``target/estimation/kalman_fast.py`` is loaded beside the current one. Prints
max |ΔK|/|K| (per component) between the two over a grid of settings — CV q ∈ {1, 100,
3e3 (default), 1e4, 1e6, 1e8}, CA q ∈ {0.01, 1, 20 (default), 1e3, 1e5}, T ∈ {1, 0.1,
4} ms, 14 222, 142 222 and 2 000 counts/rev — and at the registry defaults on the bench's
encoder (14 222 counts/rev, 1 kHz), then the median construction time of each filter
over 9 constructions, the two revisions alternating.
"""

from __future__ import annotations

import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hapticbox.target.estimation import kalman_fast as current
from hapticbox.target.estimation.base import EncoderSpec
from hapticbox.target.estimation.kalman import principled_model

rev = sys.argv[1]
src = subprocess.run(
    ["git", "show", f"{rev}:target/estimation/kalman_fast.py"], check=True, capture_output=True, text=True
).stdout
with tempfile.TemporaryDirectory() as tmp:
    path = Path(tmp) / "kalman_fast_old.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("kalman_fast_old", path)
    assert spec is not None
    assert spec.loader is not None
    old = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = old
    spec.loader.exec_module(old)


def rel(a: list[float], b: list[float]) -> float:
    return max(abs(x - y) / abs(y) for x, y in zip(a, b, strict=True))


worst, where = 0.0, ""
for dim, qs in ((2, (1.0, 1e2, 3e3, 1e4, 1e6, 1e8)), (3, (0.01, 1.0, 20.0, 1e3, 1e5))):
    for period in (1e-3, 1e-4, 4e-3):
        for cpr in (14222.22222222222, 142222.22222222222, 2000.0):
            for q in qs:
                m = principled_model(dim, EncoderSpec(counts_per_rev=cpr, period=period), q)
                r = rel(current.steady_state_gain(m), old.steady_state_gain(m))
                if r > worst:
                    worst, where = r, f"dim {dim}, T {period * 1e3:g} ms, {cpr:.0f} counts/rev, q {q:g}"
print(f"max |ΔK|/|K| over the grid: {worst:.2e} ({where})")
for name, cls in (("kf_cv_ss", "SteadyStateCV"), ("kf_ca_ss", "SteadyStateCA")):
    a, b = getattr(current, cls)(EncoderSpec()).gain, getattr(old, cls)(EncoderSpec()).gain
    print(f"{name} defaults: |ΔK|/|K| = {rel(a, b):.2e}")
times: dict[tuple[str, str], list[float]] = {}
for _ in range(9):
    for label, mod in ((rev, old), ("current", current)):
        for cls in ("SteadyStateCV", "SteadyStateCA"):
            t0 = time.perf_counter()
            getattr(mod, cls)(EncoderSpec())
            times.setdefault((label, cls), []).append(time.perf_counter() - t0)
print(
    "construction, median of 9: "
    + ", ".join(f"{label} {cls} {statistics.median(v) * 1e3:.2f} ms" for (label, cls), v in times.items())
)
