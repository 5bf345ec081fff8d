"""``hbox trace`` writes the documented format, and refuses bad input cleanly."""

from __future__ import annotations

import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common import constants as C
from hapticbox.common import trace as tr
from hapticbox.host.cli.main import main


def test_trace_writes_the_public_format(tmp_path: Path) -> None:
    out = tmp_path / "t.csv"
    assert main(["trace", "--profile", "fast-sweep", "--seconds", "0.5", "--seed", "3", "-o", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "# hapticbox trace v1"
    header = next(line for line in lines if not line.startswith("#"))
    assert header == "t,count,edge_time,edge_count,monitor_count,theta_true,omega_true,alpha_true"
    t = tr.read(out)
    assert len(t) == 500
    assert t.counts_per_rev == pytest.approx(C.ENCODER_COUNTS_PER_REV)
    assert t.meta["script"] == "fast-sweep"
    assert t.meta["seed"] == "3"
    assert t.has_truth
    assert t.has_edges
    np.testing.assert_allclose(t.t, np.arange(1, 501) * 1e-3)
    # the count is the true angle quantized (rigid plant: encoder and knob agree)
    assert t.theta_true is not None
    q = np.floor(t.theta_true / C.ENCODER_STEP + C.ENCODER_PHASE)
    np.testing.assert_array_equal(t.count, q)
    # the knob moved, edges were stamped before their sample
    assert t.count.max() > 100
    assert t.edge_time is not None
    ok = np.isfinite(t.edge_time)
    assert np.count_nonzero(ok) > 100  # edges were stamped at all
    assert np.all(t.edge_time[ok] <= t.t[ok])


def test_same_seed_same_file(tmp_path: Path) -> None:
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    for f in (a, b):
        assert main(["trace", "--profile", "flick-release", "--seconds", "0.3", "-o", str(f)]) == 0
    assert a.read_bytes() == b.read_bytes()


def test_params_file_and_overrides_reach_the_plant(tmp_path: Path) -> None:
    pset = tmp_path / "p.toml"
    pset.write_text("[loop]\nrate = 2000.0\n[sim.plant]\nchain_compliance = true\n")
    out = tmp_path / "t.csv"
    assert (
        main(
            [
                "trace",
                "--params",
                str(pset),
                "--set",
                "sim.plant.encoder_counts=4000",
                "--seconds",
                "0.1",
                "--profile",
                "hold",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    t = tr.read(out)
    assert len(t) == 200
    assert t.period == 0.0005
    assert t.counts_per_rev == pytest.approx(4000 * C.GEAR_RATIO)
    assert t.meta["plant.chain_compliance"] == "True"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--seconds", "0"], "seconds: 0.0 is out of range"),
        (["--set", "sim.plant.knob_inertia=-1"], "sim.plant.knob_inertia: -1.0 is negative inertia"),
        (["--set", "sim.plant.nope=1"], "sim.plant.nope: unknown key"),
    ],
)
def test_bad_input_is_refused_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    out = tmp_path / "t.csv"
    assert main(["trace", *args, "-o", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def _run_limited(args: list[str], limit: int) -> subprocess.CompletedProcess[str]:
    """``hbox ARGS`` under a real file-size limit (EFBIG once a file passes ``limit`` bytes)."""

    def limited() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    exe = str(Path(sys.executable).parent / "hbox")
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=120, preexec_fn=limited)


def test_a_failed_write_is_one_line_and_leaves_no_partial_file(tmp_path: Path) -> None:
    out = tmp_path / "t.csv"
    r = _run_limited(["trace", "--seconds", "2", "-o", str(out)], 20_000)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == f"hbox trace: error: cannot write {str(out)!r}: File too large"
    assert not out.exists()
    if Path("/dev/full").exists():
        r = _run_limited(["trace", "--seconds", "0.2", "-o", "/dev/full"], 10**9)
        assert r.returncode == 2
        assert r.stderr.strip() == "hbox trace: error: cannot write '/dev/full': No space left on device"
