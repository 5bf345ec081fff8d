"""examples/zwidth_map.py, run as a user runs it: the map's CSV and its boundary."""

from __future__ import annotations

import csv
import re
import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "zwidth_map.py"


def test_zwidth_map(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), "-o", "map"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with open(tmp_path / "map" / "zwidth.csv", newline="") as f:
        cells = {(float(r["k_N_m_per_rad"]), float(r["b_N_m_s_per_rad"])): r for r in csv.DictReader(f)}
    assert len(cells) == 25  # k 0:200:5 × b 0:2:5
    stable = {kb: r["stable"] == "1" for kb, r in cells.items()}
    assert stable[(0.0, 0.0)]  # nothing rendered: the hand alone
    assert stable[(50.0, 1.0)]
    assert not stable[(200.0, 0.0)]  # the stiffness limit (k_max ≈ 130 N·m/rad at b = 0)
    assert not stable[(0.0, 2.0)]  # the damping limit (b_max ≈ 1.45 N·m·s/rad at k = 0)
    m = re.search(r"(\d+) of 25 cells stable", proc.stdout)
    assert m is not None, proc.stdout
    assert int(m.group(1)) == sum(stable.values())
    assert "operator firm" in proc.stdout
