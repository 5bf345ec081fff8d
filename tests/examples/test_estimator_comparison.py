"""examples/estimator_comparison.py, run as a user runs it: the CSV it writes, numbers in range."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "estimator_comparison.py"


def test_estimator_comparison(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), "--seconds", "8", "--estimators", "lpp,edge_fit", "-o", "out"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "operator 'regions'" in proc.stdout  # it says what produced the numbers
    with open(tmp_path / "out" / "velocity-rms.csv", newline="") as f:
        rows = {r["estimator"]: r for r in csv.DictReader(f)}
    assert set(rows) == {"lpp", "edge_fit", "kf_ca_thesis"}  # the reference is always there
    for r in rows.values():
        for key in ("low_vel_rms_rad_s", "high_vel_rms_rad_s", "low_x_ref", "high_x_ref"):
            v = float(r[key])
            assert math.isfinite(v), (r, key)
            assert 0 < v < 10, (r, key)
    assert float(rows["kf_ca_thesis"]["low_x_ref"]) == 1.0
    # the thesis' ordering: the edge-time-stamp fit beats KF-CA at low velocity, LPP is worse
    assert float(rows["edge_fit"]["low_x_ref"]) < 0.5
    assert float(rows["lpp"]["low_x_ref"]) > 1.0
