"""Recordings: round trip, attributes, sequence gaps, kill -9 survival, CSV export, CLI errors."""

from __future__ import annotations

import contextlib
import csv
import math
import os
import selectors
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hapticbox.common import trace
from hapticbox.common.errors import RecordingError
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main as hbox
from hapticbox.host.recording import Recorder, RunInfo, export_csv, load
from hapticbox.target.device.sim import SimDevice
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.replay import replay, spec_of
from hapticbox.target.loop.loop import Loop
from hapticbox.target.loop.telemetry import CHANNELS

THESIS_SET = Path(__file__).resolve().parents[2] / "deploy" / "params" / "thesis-disk-impedance.toml"


def _loop_recording(
    path: Path,
    *,
    drop: tuple[int, int] | None = None,
    kept: list[np.ndarray] | None = None,
    values: dict[str, object] | None = None,
) -> tuple[ParameterSet, int]:
    """Record 1.5 s of the simulated loop (virtual clock); ``drop`` = (batch, rows) loses rows;
    ``kept`` receives every batch of ring rows that was stored; ``values`` change the set."""
    pset = ParameterSet.load(THESIS_SET).with_values({"safety.watchdog": False, **(values or {})})
    loop = Loop(SimDevice(pset.sim, 1.0 / pset.loop.rate), pset)
    loop.start()
    stored = 0
    with Recorder(
        path, CHANNELS, RunInfo.from_params(pset, device_id="sim-1", zenoh_config='{mode:"peer"}')
    ) as r:
        for k in range(6):
            loop.run(ticks=250)
            first, rows = loop.ring.drain()
            if drop is not None and k == drop[0]:
                first, rows = first + drop[1], rows[drop[1] :]
            stored += r.append_rows(first, rows, CHANNELS)
            if kept is not None:
                kept.append(rows)
    return pset, stored


def test_round_trip_keeps_every_channel_and_the_run_attributes(tmp_path: Path) -> None:
    path = tmp_path / "run.h5"
    kept: list[np.ndarray] = []
    pset, stored = _loop_recording(path, kept=kept)
    rec = load(path)
    assert rec.n == stored == 1500
    assert list(rec.channels) == [c for c in CHANNELS if c != "seq"]
    np.testing.assert_array_equal(rec.seq, np.arange(1500))
    ring = np.concatenate(kept)  # what the loop wrote, bit for bit, channel by channel
    for name, values in rec.channels.items():
        np.testing.assert_array_equal(values, ring[:, CHANNELS.index(name)], err_msg=name)
    assert np.ptp(rec.channels["tau_out"]) > 0  # a real run, not a constant
    assert rec.units["velocity"] == "rad/s"
    assert rec.units["tau_out"] == "N·m"
    assert rec.complete
    assert rec.lost == 0
    assert len(rec.gaps) == 0
    a = rec.attrs
    assert a["device_id"] == "sim-1"
    assert a["params_hash"] == pset.hash
    assert a["params_name"] == "thesis-disk-impedance"
    assert a["revision"] == 1
    assert a["loop_rate"] == 1000.0
    assert a["telemetry_rate"] == 1000.0
    assert a["zenoh_config"] == '{mode:"peer"}'
    assert a["samples"] == 1500
    for name in ("hapticbox", "numpy", "h5py", "zenoh", "python"):
        assert a[f"version_{name}"]
    assert rec.params is not None
    assert rec.params.hash == pset.hash  # the stored TOML is the set itself
    assert "thesis-disk-impedance" in rec.title
    assert pset.hash[:8] in rec.title


def test_values_survive_exactly(tmp_path: Path) -> None:
    path = tmp_path / "v.h5"
    x = np.array([0.1, -2.5e-300, np.nan, np.inf, 3.0])
    with Recorder(path, ["x", "y"]) as r:
        r.append(10, {"x": x, "y": x * 2, "ignored": x})
    rec = load(path)
    np.testing.assert_array_equal(rec.channels["x"], x)
    np.testing.assert_array_equal(rec.channels["y"], x * 2)
    np.testing.assert_array_equal(rec.seq, np.arange(10, 15))
    assert "ignored" not in rec.channels


def test_gaps_between_and_inside_batches_are_counted_and_located(tmp_path: Path) -> None:
    path = tmp_path / "g.h5"
    with Recorder(path, ["x"]) as r:
        r.append(0, {"x": np.zeros(10)})  # 0..9
        r.append(15, {"x": np.zeros(5)})  # 5 lost: 10..14
        r.append([20, 21, 25], {"x": np.zeros(3)})  # 20: 0 lost? no, 20 follows 19 -> ok; 22..24 lost
        r.append(3, {"x": np.zeros(2)})  # sequence reset: listed with a negative count
        assert r.lost == 5 + 3
        assert r.n_gaps == 3
    rec = load(path)
    assert rec.gaps.tolist() == [[10, 10, 15, 5], [17, 22, 25, 3], [18, 26, 3, -23]]
    assert rec.lost == 8
    assert rec.attrs["lost"] == 8
    assert rec.attrs["n_gaps"] == 3


def test_lost_ring_rows_show_as_a_gap(tmp_path: Path) -> None:
    path = tmp_path / "drop.h5"
    _, stored = _loop_recording(path, drop=(2, 100))
    rec = load(path)
    assert stored == 1400
    assert rec.gaps.tolist() == [[500, 500, 600, 100]]
    assert rec.lost == 100


def test_refusals(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="duplicate"):
        Recorder(tmp_path / "d.h5", ["x", "x"])
    with Recorder(tmp_path / "m.h5", ["x", "y"]) as r:
        with pytest.raises(RecordingError, match="lacks channel 'y'"):
            r.append(0, {"x": [1.0]})
        with pytest.raises(RecordingError, match="expected 2"):
            r.append(0, {"x": [1.0, 2.0], "y": [1.0]})
    with pytest.raises(RecordingError, match="cannot create"):
        Recorder(tmp_path / "no" / "such" / "dir.h5", ["x"])


_WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from hapticbox.host.recording import Recorder, RunInfo
    mode = sys.argv[2]
    r = Recorder(sys.argv[1], ["t", "x"], RunInfo(device_id="k"), flush_interval=0.1)
    seq = 0
    while True:
        r.append(seq, {"t": np.arange(seq, seq + 100) * 1e-3, "x": np.arange(seq, seq + 100, dtype=float)})
        seq += 100
        if mode == "idle" and seq == 2000:
            print("appended", seq, flush=True)   # no explicit flush: the background flusher must do it
            time.sleep(3600)
        if mode == "busy" and seq % 1000 == 0:
            r.flush()
            print("flushed", seq, flush=True)
    """
)


def _writer_until(tmp_path: Path, mode: str, until: int) -> tuple[Path, int, subprocess.Popen[str]]:
    path = tmp_path / f"{mode}.h5"
    script = tmp_path / "writer.py"
    script.write_text(_WRITER)
    proc = subprocess.Popen([sys.executable, str(script), str(path), mode], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    last = 0
    deadline = time.monotonic() + 30
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while last < until:
            if time.monotonic() > deadline or not sel.select(timeout=deadline - time.monotonic()):
                proc.kill()
                raise AssertionError("the writer did not report in time")
            line = proc.stdout.readline()
            if not line:
                raise AssertionError(f"the writer exited: {proc.wait()}")
            last = int(line.split()[1])
    return path, last, proc


def test_a_writer_killed_mid_write_leaves_a_file_readable_to_its_last_flush(tmp_path: Path) -> None:
    path, flushed, proc = _writer_until(tmp_path, "busy", 5000)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    rec = load(path)
    assert rec.n >= flushed
    assert not rec.complete
    np.testing.assert_array_equal(rec.channels["x"], rec.seq.astype(float))
    np.testing.assert_array_equal(rec.seq, np.arange(rec.n))


def test_data_left_waiting_is_flushed_within_the_interval(tmp_path: Path) -> None:
    path, appended, proc = _writer_until(tmp_path, "idle", 2000)
    # the writer appends nothing more and never calls flush(): only its background flusher
    # (interval 0.1 s) can make the last rows visible; wait for that (bounded: 10× the interval)
    deadline = time.monotonic() + 1.0
    seen = 0
    while seen < appended and time.monotonic() < deadline:
        with contextlib.suppress(RecordingError, OSError):
            seen = load(path).n
        threading.Event().wait(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    rec = load(path)
    assert rec.n == appended == 2000
    assert not rec.complete


def test_load_refuses_what_is_not_a_recording(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="does not exist"):
        load(tmp_path / "missing.h5")
    text = tmp_path / "text.h5"
    text.write_text("not hdf5\n")
    with pytest.raises(RecordingError, match="not a readable HDF5"):
        load(text)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w", libver="latest") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(RecordingError, match="is not a 'hapticbox recording v1' file"):
        load(other)


def test_export_csv_round_trips_with_gaps_and_nan_as_empty(tmp_path: Path) -> None:
    path = tmp_path / "e.h5"
    with Recorder(path, ["t", "x"], RunInfo(device_id="dev", params_name="p", params_hash="ab" * 32)) as r:
        r.append(0, {"t": [0.0, 0.001], "x": [1.5, math.nan]})
        r.append(7, {"t": [0.007], "x": [-2.0]})
    out = export_csv(path, tmp_path / "e.csv")
    lines = out.read_text().splitlines()
    comments = [ln for ln in lines if ln.startswith("#")]
    assert "# device_id=dev" in comments
    assert "# gap index=2 expected_seq=2 got_seq=7 lost=5" in comments
    assert "# lost=5" in comments
    rows = list(csv.reader([ln for ln in lines if not ln.startswith("#")]))
    assert rows[0] == ["seq", "t", "x"]
    assert rows[1:] == [["0", "0.0", "1.5"], ["1", "0.001", ""], ["7", "0.007", "-2.0"]]


def test_a_recording_exports_as_a_trace_that_replays_the_loops_own_estimate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "run.h5"
    # the loop estimates with edge_fit, from the edge time stamps it also records
    _loop_recording(path, values={"estimator.name": "edge_fit", "sim.operator.script": "fast-sweep"})
    out = tmp_path / "run-trace.csv"
    assert hbox(["export", str(path), "--trace", "-o", str(out)]) == 0
    tr = trace.read(out)
    rec = load(path)
    assert len(tr) == rec.n
    assert tr.has_edges
    assert tr.has_truth
    np.testing.assert_array_equal(tr.edge_ticks(), rec.channels["edge_ticks"].astype(np.int64))
    # the same estimator over the exported trace gives the loop's estimates, bit for bit
    again = replay(registry.make("edge_fit", spec_of(tr)), tr)
    np.testing.assert_array_equal(again.velocity, rec.channels["velocity"])
    assert np.ptp(rec.channels["velocity"]) > 0.1  # it moved
    # a simulated plant with another encoder: the trace takes the plant's resolution
    other = tmp_path / "fine.h5"
    _loop_recording(other, values={"sim.plant.encoder_counts": 4000, "sim.operator.script": "fast-sweep"})
    fine = tmp_path / "fine.csv"
    assert hbox(["export", str(other), "--trace", "-o", str(fine)]) == 0
    ft = trace.read(fine)
    assert ft.counts_per_rev == pytest.approx(4000 * 128 / 18)
    assert ft.theta_true is not None
    assert np.max(np.abs(ft.count * ft.step - ft.theta_true)) < 2 * ft.step
    # and `hbox estimate` takes it
    est = tmp_path / "est.csv"
    assert hbox(["estimate", str(out), "--estimator", "kf_ca", "-o", str(est)]) == 0
    assert est.read_text().count("\n") > rec.n


def test_a_recording_with_gaps_is_not_a_trace(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "gaps.h5"
    _loop_recording(path, drop=(2, 100))
    assert hbox(["export", str(path), "--trace", "-o", str(tmp_path / "t.csv")]) == 2
    assert "1 sequence gap(s), 100 sample(s) lost: a trace must have every tick" in capsys.readouterr().err
    assert not (tmp_path / "t.csv").exists()
    with pytest.raises(SystemExit):
        hbox(["export", str(path), "--trace", "--counts-per-rev", "nan"])
    assert "argument --counts-per-rev: 'nan' is not a finite number" in capsys.readouterr().err


def test_hbox_export_writes_csv_beside_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.h5"
    with Recorder(path, ["x"]) as r:
        r.append(0, {"x": [1.0, 2.0]})
    assert hbox(["export", str(path), "--csv"]) == 0
    assert (tmp_path / "run.csv").read_text().splitlines()[-1] == "1,2.0"
    assert hbox(["export", str(path), "--csv", "-o", str(tmp_path / "o.csv")]) == 0
    assert (tmp_path / "o.csv").exists()
    capsys.readouterr()
    assert hbox(["export", str(path), "--csv", "-o", "-"]) == 0  # '-' is stdout, as in every command
    cap = capsys.readouterr()
    assert cap.out == (tmp_path / "o.csv").read_text()
    assert "wrote stdout" in cap.err
    assert not (Path.cwd() / "-").exists()


def test_hbox_export_refuses_a_bad_output_before_reading(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "run.h5"
    with Recorder(path, ["x"]) as r:
        r.append(0, {"x": [1.0, 2.0]})
    assert hbox(["export", str(path), "--csv", "-o", str(tmp_path / "nope" / "o.csv")]) == 2
    assert "-o: " in capsys.readouterr().err
    assert hbox(["export", str(path), "--mcap", "-o", "-"]) == 2
    assert "MCAP is binary" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["export", "{missing}", "--csv"], "does not exist"),
        (["export", "{text}", "--csv"], "not a readable HDF5"),
        (["export", "{text}"], "choose a format: --csv or --trace"),
    ],
)
def test_hbox_export_errors_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    text = tmp_path / "t.h5"
    text.write_text("x")
    args = [a.format(missing=tmp_path / "nope.h5", text=text) for a in argv]
    assert hbox(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("hbox export: error: ")
    assert message in err


def test_a_trace_takes_the_devices_own_counts_and_time_base(tmp_path: Path) -> None:
    """A recording made by ``hbox record`` carries the device's figures (``device_*``, from the
    target's ``device`` answer); the exported trace uses them, not the Haptic Box's constants."""
    path = tmp_path / "run.h5"
    info = RunInfo(device_id="board", extra={"device_counts_per_rev": 2000.0, "device_timebase_hz": 1e6})
    with Recorder(path, ["t", "count", "edge_ticks"], info) as r:
        r.append(
            0, {"t": [0.001, 0.002, 0.003], "count": [0.0, 1.0, 3.0], "edge_ticks": [-1.0, 1500.0, 2900.0]}
        )
    from hapticbox.host.recording import to_trace

    tr = to_trace(load(path))
    assert (tr.counts_per_rev, tr.timebase_hz) == (2000.0, 1e6)
    assert tr.edge_time is not None
    assert tr.edge_time[1] == pytest.approx(1.5e-3)
    assert to_trace(load(path), counts_per_rev=500.0).counts_per_rev == 500.0  # as given wins
