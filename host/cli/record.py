"""``hbox record``: a target's telemetry into an HDF5 file (SWMR, flushed every 100 ms).

A write that fails (a full disk, a file-size limit) stops the recording at once: the target is
stopped if ``--start`` started it, and the command ends with a one-line error naming the file,
the reason and how many samples are safe in it (those of the last flush, which the file reads
back), exit code 2. Nothing more is written to the file after the failure.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import time

from hapticbox.common.errors import HapticBoxError, RecordingError
from hapticbox.common.messages import CommandKind, TelemetryBatch
from hapticbox.common.netconfig import config_source, host_config
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import NAMES
from hapticbox.host.cli.connect import add_network_options, check_positive, client, target_of
from hapticbox.host.client import HostClient
from hapticbox.host.mcap_export import McapRecorder
from hapticbox.host.recording import Recorder, RunInfo


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "record",
        help="record a target's telemetry to HDF5 or MCAP (every tick; gaps counted and stored)",
        description="Subscribe to a target's telemetry and write every sample to an HDF5 file in "
        "SWMR mode, flushed at least every 100 ms, so a killed recording stays readable up to "
        "its last flush. Sequence gaps are counted, stored and reported. If the disk fills up (or "
        "another write fails) the recording stops with a one-line error naming the file and how many "
        "samples are safe in it, exit code 2; the file stays readable up to them.",
    )
    add_network_options(p)
    p.add_argument("--seconds", type=float, help="how long to record, s (default: until Ctrl-C)")
    p.add_argument("-o", "--output", required=True, metavar="RUN.h5")
    p.add_argument(
        "--format",
        choices=("hdf5", "mcap"),
        default=None,
        help="hdf5 (the default) or mcap: the same samples, one JSON message per tick with its schema, "
        "plus status and events, for Foxglove (default: mcap if the output ends in .mcap)",
    )
    p.add_argument(
        "--start",
        action="store_true",
        help="also start the target and send heartbeats while recording; stop at the end",
    )
    p.set_defaults(func=run)


def _zenoh_text(args: argparse.Namespace) -> str:
    src = config_source(args.zenoh)
    if src is not None:
        return src.read_text(encoding="utf-8", errors="replace")
    return json.dumps({"defaults": "hapticbox host_config", "connect": args.connect or []})


def device_attrs(c: HostClient, target: str) -> dict[str, str | float | int | bool]:
    """The device's own figures as recording attributes (``device_*``): a trace exported from the
    file then has the device's counts/rev and time base. A target too old to say: none (noted)."""
    try:
        d = c.get_device(target)
    except HapticBoxError as e:
        print(f"hbox record: the target gives no device information ({e}); the recording carries "
              "none", file=sys.stderr)  # fmt: skip
        return {}
    return {
        "device_backend": d.backend,
        "device_counts_per_rev": d.counts_per_rev,
        "device_timebase_hz": d.timebase_hz,
        "device_torque_per_volt": d.torque_per_volt,
        "device_transducer_gain": d.transducer_gain,
        "device_reference_limit": d.reference_limit,
        "device_simulated": d.simulated,
    }


def run(args: argparse.Namespace) -> int:
    check_positive("--seconds", args.seconds)
    host_config(args.zenoh, connect=args.connect)  # a bad config fails before the file is created
    with client(args) as c:
        target = target_of(c, args)
        params = c.get_params(target)
        pset = ParameterSet.from_toml(params.toml)
        info = RunInfo.from_params(
            pset,
            device_id=target,
            revision=params.revision,
            zenoh_config=_zenoh_text(args),
            extra=device_attrs(c, target),
        )
        batches: queue.SimpleQueue[TelemetryBatch] = queue.SimpleQueue()
        interrupted = False
        mcap = (args.format or ("mcap" if args.output.endswith(".mcap") else "hdf5")) == "mcap"
        rec = McapRecorder(args.output, info) if mcap else Recorder(args.output, NAMES, info)
        try:
            sub = c.subscribe_telemetry(target, batches.put)
            extra = (
                [c.subscribe_status(target, rec.add_status), c.subscribe_events(target, rec.add_event)]
                if isinstance(rec, McapRecorder)
                else []
            )
            if args.start:
                c.command(target, CommandKind.START)
                c.start_heartbeat(target)
            how_long = "until Ctrl-C" if args.seconds is None else f"for {args.seconds:g} s"
            print(f"recording {target} to {args.output} {how_long}", file=sys.stderr)
            end = math.inf if args.seconds is None else time.monotonic() + args.seconds
            try:
                while (left := end - time.monotonic()) > 0:
                    sub.raise_identity_error()  # a second source for this id: stop, say so
                    try:
                        rec.append_batch(batches.get(timeout=min(left, 0.1)))
                    except queue.Empty:
                        continue
            except KeyboardInterrupt:
                interrupted = True
            except RecordingError:
                if rec.failure is None:
                    raise
                # a write error: kept in rec.failure, raised once the target is stopped
            finally:
                sub.close()
                for s in extra:
                    s.close()
                if args.start:
                    c.stop_heartbeat()
                    c.command(target, CommandKind.STOP, check=False)
                while not batches.empty():  # (after a write error the first append raises it)
                    try:
                        rec.append_batch(batches.get_nowait())
                    except RecordingError:
                        if rec.failure is None:
                            raise
                        break
        finally:
            try:
                rec.close()  # raises the write error, if there was one
            except RecordingError:
                if rec.failure is None:
                    raise
        rec.raise_failure()
        n, lost, gaps = rec.n, rec.lost, rec.n_gaps
    print(
        f"{args.output}: {n} samples, {lost} lost in {gaps} gaps"
        + ("" if n else " (no telemetry arrived: is the target running?)")
    )
    if interrupted:
        return 130  # Ctrl-C, as every hbox command: the file is closed and complete up to here
    return 0 if n else 1
