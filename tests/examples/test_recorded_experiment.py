"""examples/recorded_experiment.py, run as a user runs it: a Rig run with a live set, saved and
plotted; the file holds every tick, the set's change at half-time, a moving knob."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from hapticbox.common.params import ParameterSet
from hapticbox.host.recorded import revision_sets
from hapticbox.host.recording import load

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "recorded_experiment.py"


def test_recorded_experiment(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), "--seconds", "3", "-o", "exp"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "leaked shared_memory" not in proc.stderr
    rec = load(tmp_path / "exp" / "experiment.h5")
    assert rec.n == 3000  # 3 s at 1 kHz, every tick
    assert rec.lost == 0
    rev = rec.channels["revision"]
    (change,) = np.flatnonzero(np.diff(rev)) + 1
    t = rec.channels["t"] - rec.channels["t"][0]
    assert 1.5 <= t[change] < 2.5  # asked for at 1.5 s, in force a few ticks later
    sets = revision_sets(rec.attrs)
    assert ParameterSet.from_toml(sets[int(rev[-1])]).environment.stiffness == 5.0
    assert ParameterSet.from_toml(sets[int(rev[0])]).environment.stiffness == 2.0
    running = rec.channels["safety_state"] == 1
    assert running[500:].all()  # started before the recording's first half second was out
    assert np.ptp(rec.channels["position"][running]) > 0.2  # the operator turned the knob
    figures = sorted(p.name for p in (tmp_path / "exp").glob("*.png"))
    assert figures == [f"experiment-{k}.png" for k in ("motion", "safety", "timing", "torque")]
    assert "k = 5 N·m/rad" in proc.stdout
