"""MCAP recordings: the same samples as the HDF5 recording, read back with the ``mcap`` library.

A real target (the in-process rig, real Zenoh on loopback) feeds one subscription into the HDF5
recorder and the MCAP recorder at once; the files are compared sample by sample, bit for bit
(a NaN is a field left out of the JSON message). ``hbox record --format mcap`` and
``hbox export --mcap`` are run as a user runs them. Waits are on sample counts, bounded.
"""

from __future__ import annotations

import io
import json
import math
import os
import queue
import subprocess
import sys
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt
import pytest
from hapticbox.common.errors import RecordingError
from hapticbox.common.messages import CommandKind, TelemetryBatch
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import CHANNELS, NAMES
from hapticbox.host.cli.main import main
from hapticbox.host.mcap_export import FORMAT, McapRecorder, export_mcap
from hapticbox.host.recording import Recorder, Recording, RunInfo, load
from hapticbox.host.rig import Rig
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader

REPO = Path(__file__).resolve().parents[2]
SET = REPO / "deploy" / "params" / "thesis-disk-impedance.toml"
WAIT = 30.0  # s: bound of every wait on samples (CI is loaded)


class McapRun:
    """What an MCAP file holds, read with the ``mcap`` library (file order)."""

    def __init__(self, path: Path) -> None:
        self.messages: dict[str, list[dict[str, Any]]] = {}
        self.sequences: list[int] = []
        self.log_times: list[int] = []
        self.schemas: dict[str, tuple[str, str, dict[str, Any]]] = {}
        self.encodings: dict[str, str] = {}
        with path.open("rb") as f:
            reader = make_reader(f)
            self.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            summary = reader.get_summary()
            assert summary is not None
            self.message_count = summary.statistics.message_count if summary.statistics else -1
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                assert schema is not None
                self.schemas[channel.topic] = (schema.name, schema.encoding, json.loads(schema.data))
                self.encodings[channel.topic] = channel.message_encoding
                self.messages.setdefault(channel.topic, []).append(json.loads(message.data))
                if channel.topic == "/telemetry":
                    self.sequences.append(message.sequence)
                    self.log_times.append(message.log_time)

    @property
    def telemetry(self) -> list[dict[str, Any]]:
        return self.messages.get("/telemetry", [])

    def column(self, name: str) -> npt.NDArray[np.float64]:
        """A channel as float64, NaN where the message leaves it out."""
        return np.array([m.get(name, math.nan) for m in self.telemetry], dtype=np.float64)


def _same_samples(rec: Recording, run: McapRun) -> None:
    """Sample by sample, bit for bit: seq, every channel of the HDF5 file, NaN where it is NaN."""
    assert len(run.telemetry) == rec.n
    seq = np.array([m["seq"] for m in run.telemetry], dtype=np.int64)
    assert np.array_equal(seq, rec.seq)
    assert run.sequences == [int(s) % 2**32 for s in rec.seq]
    for name, col in rec.channels.items():
        got = run.column(name)
        assert np.array_equal(got, col, equal_nan=True), name
        assert got.tobytes() == np.where(np.isnan(col), math.nan, col).tobytes(), name  # bit for bit
    assert set(rec.channels) == set(NAMES) - {"seq"}


def _check_schemas(run: McapRun) -> None:
    name, encoding, schema = run.schemas["/telemetry"]
    assert (name, encoding, run.encodings["/telemetry"]) == ("hapticbox.Telemetry", "jsonschema", "json")
    for c in CHANNELS:
        prop = schema["properties"][c.name]
        assert prop["unit"] == c.unit
        assert prop["type"] == ("integer" if c.dtype == "int64" else "number")
    for m in run.telemetry[:50]:
        for key, value in m.items():
            kind = schema["properties"][key]["type"]
            assert isinstance(value, int) if kind == "integer" else isinstance(value, (int, float)), key


@pytest.fixture(scope="module")
def rig() -> Any:
    with Rig(ParameterSet.load(SET), device_id="mc") as r:
        yield r


def test_one_run_recorded_to_hdf5_and_mcap_holds_the_same_samples(rig: Rig, tmp_path: Path) -> None:
    target = rig.device_id
    params = rig.client.get_params(target)
    info = RunInfo.from_params(
        ParameterSet.from_toml(params.toml), device_id=target, revision=params.revision
    )
    h5 = Recorder(tmp_path / "run.h5", NAMES, info)
    mc = McapRecorder(tmp_path / "run.mcap", info)
    batches: queue.SimpleQueue[TelemetryBatch] = queue.SimpleQueue()
    subs = [
        rig.client.subscribe_telemetry(target, batches.put),
        rig.client.subscribe_status(target, mc.add_status),
        rig.client.subscribe_events(target, mc.add_event),
    ]
    rig.client.command(target, CommandKind.START)
    rig.client.start_heartbeat(target)
    try:
        while mc.n < 1500:  # one batch to both recorders, as hbox record feeds its one
            batch = batches.get(timeout=WAIT)
            h5.append_batch(batch)
            mc.append_batch(batch)
    finally:
        for s in subs:
            s.close()
        rig.client.stop_heartbeat()
        rig.client.command(target, CommandKind.STOP, check=False)
        h5.close()
        mc.close()
    rec = load(tmp_path / "run.h5")
    run = McapRun(tmp_path / "run.mcap")
    _same_samples(rec, run)
    _check_schemas(run)
    assert (rec.channels["safety_state"] == 1).any()  # it ran
    meta = run.metadata["hapticbox.run"]
    assert meta["format"] == FORMAT
    for key in ("device_id", "params_toml", "params_hash", "params_name", "revision", "loop_rate"):
        assert meta[key] == str(rec.attrs[key]), key
    assert run.metadata["hapticbox.summary"] == {
        "complete": "true",
        "samples": str(rec.n),
        "lost": str(rec.lost),
        "n_gaps": str(len(rec.gaps)),
    }
    assert {e["kind"] for e in run.messages["/events"]} >= {"start"}
    assert {s["state"] for s in run.messages["/status"]} & {"running", "idle"}
    # log times follow the device time: T = T0 + t
    t = rec.channels["t"]
    assert np.array_equal(np.diff(run.log_times), np.diff(np.round(t * 1e9).astype(np.int64)))


def _synthetic(seq0: int, n: int) -> dict[str, npt.NDArray[np.float64]]:
    """Columns of every channel for ticks seq0 … seq0 + n − 1 at 1 kHz, NaN in theta_ref."""
    k = np.arange(seq0, seq0 + n, dtype=np.float64)
    cols = {c.name: np.sin(k * (i + 1) * 1e-3) * 10 ** (i % 5) for i, c in enumerate(CHANNELS)}
    cols.update({c.name: np.round(cols[c.name] * 1000) for c in CHANNELS if c.dtype == "int64"})
    cols["t"] = k * 1e-3
    cols["count"] = np.floor(k / 7)
    cols["theta_ref"] = np.full(n, math.nan)
    return cols


def test_export_of_a_recording_with_gaps_keeps_samples_and_gaps(tmp_path: Path) -> None:
    h5 = tmp_path / "gaps.h5"
    with Recorder(h5, NAMES, RunInfo(device_id="syn", loop_rate=1000.0)) as rec:
        for seq0, n in ((0, 300), (300, 200), (520, 100), (620, 80), (5, 50)):  # lost 20, then a restart
            rec.append(seq0, _synthetic(seq0, n))
    source = load(h5)
    assert len(source.gaps) == 2
    code = main(["export", str(h5), "--mcap"])  # default output: gaps.mcap beside it
    assert code == 0
    run = McapRun(tmp_path / "gaps.mcap")
    _same_samples(source, run)
    gaps = [[g["index"], g["expected_seq"], g["got_seq"], g["lost"]] for g in run.messages["/gaps"]]
    assert gaps == source.gaps.tolist()
    assert run.metadata["hapticbox.summary"]["lost"] == str(source.lost) == "20"
    assert run.metadata["hapticbox.run"]["source"] == "gaps.h5"
    assert run.metadata["hapticbox.run"]["device_id"] == "syn"


def test_hbox_record_format_mcap_and_hdf5_of_one_target(
    rig: Rig, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "live.mcap"  # the format from the suffix
    code = main(["record", "--seconds", "1", "-o", str(out), "--start", "--connect", rig.endpoint])
    said = capsys.readouterr()
    assert code == 0, said.err
    run = McapRun(out)
    n = int(run.metadata["hapticbox.summary"]["samples"])
    assert f"{out}: {n} samples, 0 lost in 0 gaps" in said.out
    assert n > 500  # every tick at 1 kHz, for about a second
    assert run.metadata["hapticbox.summary"]["n_gaps"] == "0"
    seq = [m["seq"] for m in run.telemetry]
    assert seq == list(range(seq[0], seq[0] + n))
    assert "start" in {e["kind"] for e in run.messages.get("/events", [])}
    assert run.messages["/status"]
    _check_schemas(run)
    # the HDF5 recording of the same target, exported, reads as the same samples
    h5 = tmp_path / "live.h5"
    assert main(["record", "--seconds", "0.5", "-o", str(h5), "--connect", rig.endpoint]) == 0
    capsys.readouterr()
    assert main(["export", str(h5), "--mcap", "-o", str(tmp_path / "again.mcap")]) == 0
    _same_samples(load(h5), McapRun(tmp_path / "again.mcap"))
    # an explicit --format wins over the suffix
    other = tmp_path / "x.dat"
    assert (
        main(["record", "--seconds", "0.3", "-o", str(other), "--format", "mcap", "--connect", rig.endpoint])
        == 0
    )
    assert other.read_bytes()[:8] == b"\x89MCAP0\r\n"


def _stream_telemetry(stream: IO[bytes]) -> list[dict[str, Any]]:
    """The /telemetry messages a streaming reader gets from a file without its footer."""
    got: list[dict[str, Any]] = []

    def read() -> None:
        for _, channel, message in NonSeekingReader(stream).iter_messages(log_time_order=False):
            if channel.topic == "/telemetry":
                got.append(json.loads(message.data))

    with pytest.raises(EndOfFile):  # the stream ends where the writer stopped
        read()
    return got


def test_flushed_chunks_of_an_unclosed_recording_are_readable(tmp_path: Path) -> None:
    path = tmp_path / "cut.mcap"
    rec = McapRecorder(path, RunInfo(device_id="syn"))
    rec.append(0, _synthetic(0, 400))
    rec.flush()
    rec.append(400, _synthetic(400, 100))  # not flushed: not in the file yet
    snapshot = path.read_bytes()  # what a killed writer leaves
    rec.close()
    got = _stream_telemetry(io.BytesIO(snapshot))
    assert [m["seq"] for m in got] == list(range(400))
    assert rec.flushed == rec.n == 500


def test_write_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"cannot create .*nosuch.*No such file or directory"):
        McapRecorder(tmp_path / "nosuch" / "run.mcap")
    if os.path.exists("/dev/full"):
        with pytest.raises(RecordingError, match=r"cannot create '/dev/full': No space left on device"):
            McapRecorder("/dev/full")
    with pytest.raises(RecordingError, match=r"flush_interval: nan s must be a finite number > 0"):
        McapRecorder(tmp_path / "x.mcap", flush_interval=math.nan)


_FILL_UNTIL_EFBIG = """
import resource, signal, sys
import numpy as np
from hapticbox.common.errors import RecordingError
from hapticbox.common.telemetry import CHANNELS
from hapticbox.host.mcap_export import McapRecorder
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (256 * 1024, 256 * 1024))
rec = McapRecorder(sys.argv[1], flush_interval=1e-9)
rng = np.random.default_rng(0)
try:
    for i in range(10_000):
        rec.append(100 * i, {c.name: rng.standard_normal(100) for c in CHANNELS})
except RecordingError as e:
    print("ERROR", e, flush=True)
    print("FLUSHED", rec.flushed, flush=True)
try:
    rec.close()
except RecordingError as e:
    print("CLOSE", e)
"""


def test_a_write_that_fails_stops_with_the_file_and_the_safe_samples(tmp_path: Path) -> None:
    path = tmp_path / "big.mcap"
    proc = subprocess.run(
        [sys.executable, "-c", _FILL_UNTIL_EFBIG, str(path)], capture_output=True, text=True, timeout=120
    )
    lines = dict(line.split(" ", 1) for line in proc.stdout.splitlines() if " " in line)
    assert proc.returncode == 0, proc.stderr
    assert f"writing {str(path)!r} failed: File too large; at least" in lines["ERROR"]
    flushed = int(lines["FLUSHED"])
    assert flushed > 0
    assert lines["CLOSE"] == lines["ERROR"]  # close says it again, and adds nothing to the file
    with path.open("rb") as f:
        got = _stream_telemetry(f)
    assert len(got) >= flushed


def test_export_refuses_what_it_cannot_write_and_leaves_nothing(tmp_path: Path) -> None:
    h5 = tmp_path / "r.h5"
    with Recorder(h5, NAMES, RunInfo()) as rec:
        rec.append(0, _synthetic(0, 10))
    with pytest.raises(RecordingError, match=r"cannot create .*nodir"):
        export_mcap(h5, tmp_path / "nodir" / "r.mcap")
    assert not (tmp_path / "nodir").exists()
