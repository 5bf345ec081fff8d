"""The firmware core's C unit tests, compiled natively (with -Werror) and run."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_core_unit_tests_build_clean_and_pass(tmp_path: Path) -> None:
    make = shutil.which("make")
    assert make, "GNU make is needed to build the firmware tests (apt-get install make)"
    proc = subprocess.run(
        [make, "-C", str(REPO / "firmware"), "test", f"BUILD={tmp_path}"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "warning" not in out.lower(), out
    last = [line for line in proc.stdout.splitlines() if "checks" in line][-1]
    checks = int(last.split()[0])
    assert checks > 1000, last  # every test function ran
    assert last.endswith(" 0 failures"), out
