"""``hbox record``: a target's telemetry into an HDF5 file (SWMR, flushed every 100 ms).

A write that fails (a full disk, a file-size limit) stops the recording at once: the target is
stopped if ``--start`` started it, and the command ends with a one-line error naming the file,
the reason and how many samples are safe in it (those of the last flush, which the file reads
back), exit code 2. Nothing more is written to the file after the failure.

Every new parameter-set revision the telemetry shows (a deploy or a live ``hbox set`` during
the recording) has its set fetched from the target on a thread of its own
(:class:`~hapticbox.host.revisions.SetFetcher`) and stored with the recording
(``params_toml_r<N>``, as a :class:`~hapticbox.host.rig.Rig` recording stores it; a fetch that
fails is stored as unknown, with why), so ``hbox plot``'s caption says what each one changed.

``hbox record LEADER FOLLOWER`` records two targets (a teleoperation's sides) into one HDF5 file,
a group per target (:data:`~hapticbox.host.recording.GROUPS_FORMAT`), which ``hbox plot``
draws together; ``--start`` and MCAP are for one target.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable

import numpy as np
from hapticbox.common.errors import HapticBoxError, ParameterError, RecordingError
from hapticbox.common.messages import CommandKind, TelemetryBatch
from hapticbox.common.netconfig import config_source, host_config
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import NAMES
from hapticbox.host.cli import output
from hapticbox.host.cli.connect import add_network_options, check_positive, client, target_of
from hapticbox.host.client import HostClient, Subscription
from hapticbox.host.mcap_export import McapRecorder
from hapticbox.host.recording import HOST_TIME_OFFSET, Recorder, RunInfo
from hapticbox.host.revisions import SetFetcher, Store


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
    p.add_argument(
        "follower",
        nargs="?",
        metavar="FOLLOWER",
        help="a second target (a teleoperation's follower, ID its leader): both go into one HDF5 "
        "file, a group per target, which hbox plot draws together",
    )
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


def _recorder(args: argparse.Namespace, infos: dict[str, RunInfo]) -> Recorder | McapRecorder:
    """The file's writer: MCAP or HDF5 for one target, HDF5 with a group per target for two."""
    mcap = (args.format or ("mcap" if args.output.endswith(".mcap") else "hdf5")) == "mcap"
    if len(infos) > 1:
        return Recorder(args.output, NAMES, groups=infos)
    (info,) = infos.values()
    return McapRecorder(args.output, info) if mcap else Recorder(args.output, NAMES, info)


def _check_args(args: argparse.Namespace) -> None:
    check_positive("--seconds", args.seconds)
    output.check_file(args.output)  # before connecting; '-' is refused: a recording is binary
    if args.follower is None:
        return
    if args.start:
        raise ParameterError(
            [("--start", "records one target; start a coupled pair with hbox teleop LEADER FOLLOWER")]
        )
    if (args.format or ("mcap" if args.output.endswith(".mcap") else "hdf5")) == "mcap":
        raise ParameterError(
            [("--format", "mcap records one target; two are recorded as HDF5 (one group each)")]
        )


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    host_config(args.zenoh, connect=args.connect)  # a bad config fails before the file is created
    with client(args) as c:
        targets = [target_of(c, args)]
        if args.follower is not None:
            targets.append(c.resolve(args.follower, timeout=min(args.timeout, 2.0)))
            if targets[1] == targets[0]:
                raise ParameterError([("FOLLOWER", f"{targets[1]!r} is the first target again")])
        infos: dict[str, RunInfo] = {}
        revisions: dict[str, int] = {}
        for target in targets:
            params = c.get_params(target)
            revisions[target] = params.revision
            infos[target] = RunInfo.from_params(
                ParameterSet.from_toml(params.toml),
                device_id=target,
                revision=params.revision,
                zenoh_config=_zenoh_text(args),
                extra=device_attrs(c, target),
            )
        # (target, host monotonic time of arrival, batch): the callback only stamps and queues
        batches: queue.SimpleQueue[tuple[str, float, TelemetryBatch]] = queue.SimpleQueue()
        interrupted = False
        rec = _recorder(args, infos)
        groups = len(targets) > 1

        def store(target: str) -> Store:
            def put(revision: int, toml: str | None, why: str) -> None:
                if isinstance(rec, McapRecorder):
                    rec.add_set(revision, toml, unknown=why)
                else:
                    rec.add_set(revision, toml, unknown=why, group=target if groups else "")
                what = "set stored" if toml is not None else f"set unknown: {why}"
                print(f"{target}: revision {revision}: {what}", file=sys.stderr, flush=True)

            return put

        fetchers = {
            t: SetFetcher(functools.partial(c.get_params, t), store(t), known=[revisions[t]]) for t in targets
        }
        #: host clock − device clock, s, per target: the least (arrival − last sample's t)
        offsets = dict.fromkeys(targets, math.inf)

        def append(target: str, arrived: float, batch: TelemetryBatch) -> None:
            if isinstance(rec, McapRecorder):
                rec.append_batch(batch)
            else:
                rec.append_batch(batch, group=target if groups else "")
            if batch.n:
                if "revision" in batch.channels:
                    fetchers[target].saw(batch.channels["revision"])
                t_last = float(np.asarray(batch.channels.get("t", [math.nan]))[-1])
                if math.isfinite(t_last):
                    offsets[target] = min(offsets[target], arrived - t_last)

        def arrived(target: str) -> Callable[[TelemetryBatch], None]:
            def put(batch: TelemetryBatch) -> None:  # on a zenoh thread: stamp and queue, no more
                batches.put((target, time.monotonic(), batch))

            return put

        subs: list[Subscription] = []
        try:
            for t in targets:
                subs.append(c.subscribe_telemetry(t, arrived(t)))
            if isinstance(rec, McapRecorder):
                subs += [c.subscribe_status(targets[0], rec.add_status)]
                subs += [c.subscribe_events(targets[0], rec.add_event)]
            if args.start:
                c.command(targets[0], CommandKind.START)
                c.start_heartbeat(targets[0])
            how_long = "until Ctrl-C" if args.seconds is None else f"for {args.seconds:g} s"
            print(f"recording {' and '.join(targets)} to {args.output} {how_long}", file=sys.stderr)
            end = math.inf if args.seconds is None else time.monotonic() + args.seconds
            # Ctrl-C sets an event the loop checks, rather than raising KeyboardInterrupt
            # wherever the main thread happens to be: one that lands in a finalizer or a weakref
            # callback is "ignored" by Python, and the recording then never ended (seen in a test)
            ctrl_c = threading.Event()
            main_thread = threading.current_thread() is threading.main_thread()
            previous = signal.signal(signal.SIGINT, lambda *_: ctrl_c.set()) if main_thread else None
            try:
                while (left := end - time.monotonic()) > 0 and not ctrl_c.is_set():
                    for sub in subs:
                        sub.raise_identity_error()  # a second source for this id: stop, say so
                    try:
                        append(*batches.get(timeout=min(left, 0.1)))
                    except queue.Empty:
                        continue
            except KeyboardInterrupt:
                interrupted = True
            except RecordingError:
                if rec.failure is None:
                    raise
                # a write error: kept in rec.failure, raised once the target is stopped
            finally:
                if main_thread:
                    signal.signal(signal.SIGINT, previous)
                interrupted = interrupted or ctrl_c.is_set()
                for sub in subs:
                    sub.close()
                if args.start:
                    c.stop_heartbeat()
                    c.command(targets[0], CommandKind.STOP, check=False)
                while not batches.empty():  # (after a write error the first append raises it)
                    try:
                        append(*batches.get_nowait())
                    except RecordingError:
                        if rec.failure is None:
                            raise
                        break
                for f in fetchers.values():  # the sets of the last revisions, before the file closes
                    f.close(timeout=args.timeout + 1.0)
                if groups and isinstance(rec, Recorder):
                    for t, off in offsets.items():
                        if math.isfinite(off):
                            rec.add_attrs({HOST_TIME_OFFSET: off}, group=t)
        finally:
            try:
                rec.close()  # raises the write error, if there was one
            except RecordingError:
                if rec.failure is None:
                    raise
        rec.raise_failure()
        if isinstance(rec, Recorder) and groups:
            counts = {t: rec.counts(t) for t in targets}
        else:
            counts = {targets[0]: (rec.n, rec.lost, rec.n_gaps)}
    for t, (n, lost, gaps) in counts.items():
        who = f" {t}:" if groups else ""
        print(
            f"{args.output}:{who} {n} samples, {lost} lost in {gaps} gaps"
            + ("" if n else " (no telemetry arrived: is the target running?)")
        )
    if interrupted:
        return 130  # Ctrl-C, as every hbox command: the file is closed and complete up to here
    return 0 if all(n for n, _, _ in counts.values()) else 1
