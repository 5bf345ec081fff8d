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


def test_empty_edge_cells_before_the_first_edge_are_accepted(tmp_path: Path) -> None:
    """A user's recorder that writes nothing in either edge column before the first edge."""
    trace = tmp_path / "t.csv"
    assert _hbox("trace", "--seconds", "0.5", "--profile", "slow-sweep", "-o", str(trace)).returncode == 0
    lines = trace.read_text().splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("t,"))
    cols = lines[head].split(",")
    et, ec = cols.index("edge_time"), cols.index("edge_count")
    blanked = 0
    for i in range(head + 1, len(lines)):
        cells = lines[i].split(",")
        if cells[et] == "":
            cells[ec] = ""
            blanked += 1
            lines[i] = ",".join(cells)
    assert blanked > 0, "the trace has no row before its first edge"
    user = tmp_path / "user.csv"
    user.write_text("\n".join(lines) + "\n")
    outs = []
    for src in (trace, user):
        out = tmp_path / f"est-{src.stem}.csv"
        r = _hbox("estimate", str(src), "-e", "kf_edge", "-o", str(out))
        assert r.returncode == 0, r.stderr
        outs.append(out.read_text())
    assert outs[0] == outs[1]  # an empty edge_count before the first edge means the row's count
