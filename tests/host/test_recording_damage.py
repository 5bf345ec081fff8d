"""Damaged recordings: cut short or with bytes changed, they are refused with one line or salvaged,
always within a bound (the CLI runs in a subprocess with a timeout, so a hang fails the test);
a write that fails (a real file-size limit, a real full tmpfs) stops the recorder cleanly."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.errors import RecordingError
from hapticbox.host.recording import load

HBOX = str(Path(sys.executable).parent / "hbox")
BOUND = 60.0  # s per command, generous for a loaded 2-core machine (measured: under 1 s)

_WRITE = textwrap.dedent(
    """
    import os, sys, numpy as np
    from hapticbox.host.recording import Recorder, RunInfo
    from hapticbox.target.loop.telemetry import CHANNELS
    r = Recorder(sys.argv[1], CHANNELS, RunInfo(device_id="k", zenoh_config="x" * 3000))
    for s in range(0, 10000, 100):
        r.append(s, {c: np.arange(s, s + 100, dtype=float) * (i + 1) for i, c in enumerate(CHANNELS)})
    if sys.argv[2] == "kill":
        r.flush()
        os.kill(os.getpid(), 9)
    r.close()
    """
)


def _make(tmp_path: Path, mode: str) -> Path:
    path = tmp_path / f"{mode}.h5"
    script = tmp_path / "write.py"
    script.write_text(_WRITE)
    subprocess.run([sys.executable, str(script), str(path), mode], timeout=BOUND, check=False)
    return path


@pytest.fixture(scope="module")
def originals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("orig")
    return {mode: _make(d, mode) for mode in ("kill", "close")}


def _hbox(*args: str) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run([HBOX, *args], capture_output=True, text=True, timeout=BOUND)
    except subprocess.TimeoutExpired:
        pytest.fail(f"hbox {' '.join(args)} did not finish within {BOUND:g} s (a hang)")


def _check(damaged: Path, original: Path, tmp_path: Path) -> None:
    """plot and export refuse with one line (or read it all, equal to the original); --salvage
    recovers a prefix equal to the original, or refuses with one line."""
    want = load(original)
    for args in (["plot", str(damaged), "-o", str(tmp_path / "fig")], ["export", str(damaged), "--csv"]):
        r = _hbox(*args)
        err = r.stderr.strip().splitlines()
        if r.returncode != 0:
            assert r.returncode == 2, r.stderr
            assert len(err) == 1, r.stderr
            assert err[0].startswith(f"hbox {args[0]}: error: "), err
            assert str(damaged) in err[0], err
            assert "Traceback" not in r.stderr
        else:
            got = load(damaged)
            np.testing.assert_array_equal(got.seq, want.seq[: got.n])
    out = tmp_path / "salvaged.csv"
    r = _hbox("export", str(damaged), "--csv", "--salvage", "-o", str(out))
    assert "Traceback" not in r.stderr
    if r.returncode != 0:
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not out.exists()
        return
    assert "salvaged" in r.stderr
    got = load(damaged, salvage=True)
    assert got.n > 0
    np.testing.assert_array_equal(got.seq, want.seq[: got.n])
    for name, col in got.channels.items():
        np.testing.assert_array_equal(col, want.channels[name][: got.n], err_msg=name)
    rows = [ln for ln in out.read_text().splitlines() if ln and not ln.startswith("#")]
    assert len(rows) == got.n + 1


@pytest.mark.parametrize("mode", ["kill", "close"])
@pytest.mark.parametrize("fraction", [0.01, 0.05, 0.1, 0.3, 0.5, 0.7, 0.9, 0.99, 0.999])
def test_a_cut_short_recording_is_refused_or_salvaged_never_hangs(
    originals: dict[str, Path], tmp_path: Path, mode: str, fraction: float
) -> None:
    data = originals[mode].read_bytes()
    damaged = tmp_path / "cut.h5"
    damaged.write_bytes(data[: int(len(data) * fraction)])
    _check(damaged, originals[mode], tmp_path)
    # the old code read chunks past the end as zeros, or hung in HDF5's retries
    if mode == "kill" and 0.05 <= fraction <= 0.9:
        problem = ""
        try:
            rec = load(damaged)
        except RecordingError as e:
            problem = str(e)
        if problem:
            assert "is cut short" in problem
        else:  # only the writer's last chunk missing: read up to it, and say so
            assert rec.n < 10000
            assert "never written" in rec.damage
        assert 0 < load(damaged, salvage=True).n < 10000


@pytest.mark.parametrize("mode", ["kill", "close"])
@pytest.mark.parametrize("where", [0, 8, 40, 48, 100, 300, 1500, 3000, 10000, 1 / 3, 1 / 2, -2000, -50])
def test_a_recording_with_changed_bytes_is_refused_or_salvaged_never_hangs(
    originals: dict[str, Path], tmp_path: Path, mode: str, where: float
) -> None:
    data = bytearray(originals[mode].read_bytes())
    at = int(len(data) * where) if isinstance(where, float) else (where if where >= 0 else len(data) + where)
    for k in range(16):
        data[at + k] ^= 0xA5
    damaged = tmp_path / "changed.h5"
    damaged.write_bytes(bytes(data))
    _check(damaged, originals[mode], tmp_path)


def test_changed_sample_bytes_fail_the_chunk_checksum(originals: dict[str, Path], tmp_path: Path) -> None:
    data = bytearray(originals["close"].read_bytes())
    at = len(data) // 2  # inside the chunks of samples
    for k in range(16):
        data[at + k] ^= 0xA5
    damaged = tmp_path / "c.h5"
    damaged.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="damaged"):
        load(damaged)  # without Fletcher-32 it read the changed numbers as data


_FILL = textwrap.dedent(
    """
    import resource, signal, sys, numpy as np
    from hapticbox.common.errors import RecordingError
    from hapticbox.host.recording import Recorder, RunInfo
    from hapticbox.target.loop.telemetry import CHANNELS
    if sys.argv[2] != "0":
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), int(sys.argv[2])))
    r = Recorder(sys.argv[1], CHANNELS, RunInfo(device_id="k"))
    s = 0
    try:
        while s < 10**6:
            r.append(s, {c: np.arange(s, s + 50, dtype=float) * (i + 1) for i, c in enumerate(CHANNELS)})
            s += 50
            if s % 500 == 0:
                r.flush()
        print("never failed", flush=True)
    except RecordingError as e:
        print("FAILED", r.flushed, e, flush=True)
    try:
        r.close()
    except RecordingError as e:
        print("CLOSE", e, flush=True)
    """
)


def _fill(tmp_path: Path, path: Path, limit: int) -> tuple[int, str]:
    script = tmp_path / "fill.py"
    script.write_text(_FILL)
    r = subprocess.run(
        [sys.executable, str(script), str(path), str(limit)], capture_output=True, text=True, timeout=BOUND
    )
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])  # was a segfault (-11)
    assert r.stderr == "", r.stderr[-2000:]  # not one line of h5py's deallocator errors
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("FAILED"))
    return int(line.split()[1]), line


def _readable(path: Path, safe: int) -> None:
    rec = load(path)
    assert rec.n >= safe > 0
    assert not rec.complete
    np.testing.assert_array_equal(rec.seq, np.arange(rec.n))
    np.testing.assert_array_equal(rec.channels["t"], rec.seq * 2.0)


@pytest.mark.parametrize("limit", [1_500_000, 2_000_000, 3_000_000])
def test_a_file_size_limit_stops_the_recorder_with_the_safe_count(tmp_path: Path, limit: int) -> None:
    path = tmp_path / "big.h5"
    safe, line = _fill(tmp_path, path, limit)  # a real EFBIG from the kernel
    assert "File too large" in line
    assert str(path) in line
    assert f"at least {safe} sample(s) are safe" in line
    _readable(path, safe)


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a small tmpfs needs root")
def test_a_full_disk_stops_the_recorder_with_the_safe_count(tmp_path: Path) -> None:
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], check=False).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        path = mnt / "full.h5"
        safe, line = _fill(tmp_path, path, 0)  # a real ENOSPC
        assert "No space left on device" in line
        assert f"at least {safe} sample(s) are safe" in line
        _readable(path, safe)
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def _limited() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1_500_000, 1_500_000))


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
@pytest.mark.parametrize("fmt", ["--csv", "--trace"])
def test_export_to_a_full_device_is_one_line(originals: dict[str, Path], fmt: str) -> None:
    r = _hbox("export", str(originals["close"]), fmt, "-o", "/dev/full")
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == "hbox export: error: cannot write '/dev/full': No space left on device"


def test_export_under_a_file_size_limit_leaves_no_partial_csv(
    originals: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "o.csv"
    exe = HBOX
    r = subprocess.run(
        [exe, "export", str(originals["close"]), "--csv", "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=BOUND,
        preexec_fn=_limited,
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == f"hbox export: error: cannot write {str(out)!r}: File too large"
    assert not out.exists()
