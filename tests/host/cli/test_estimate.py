"""``hbox estimate`` refuses bad input and failed writes with one line naming the file."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

HBOX = str(Path(sys.executable).parent / "hbox")


def _hbox(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([HBOX, *args], capture_output=True, text=True, timeout=120)


def test_a_binary_trace_is_one_line_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "bin.csv"
    path.write_bytes(Path(sys.executable).resolve().read_bytes()[:4096])
    out = tmp_path / "o.csv"
    r = _hbox("estimate", str(path), "-e", "lpp", "-o", str(out))
    assert r.returncode == 2
    assert r.stderr.startswith(f"hbox estimate: error: cannot read trace {str(path)!r}: it is not UTF-8 text")
    assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_output_is_one_line(tmp_path: Path) -> None:
    trace = tmp_path / "t.csv"
    assert _hbox("trace", "--seconds", "0.3", "-o", str(trace)).returncode == 0
    r = _hbox("estimate", str(trace), "-e", "kf_ca", "-o", "/dev/full")
    assert r.returncode == 2
    assert r.stderr.strip() == "hbox estimate: error: cannot write '/dev/full': No space left on device"
