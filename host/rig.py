"""The in-process rig: a simulated target and a host in one Python process, on loopback.

For experiments, notebooks and tests::

    from hapticbox.host.rig import Rig

    if __name__ == "__main__":               # required: see "Scripts" below
        with Rig() as rig:                   # target "rig" on a free loopback port
            rig.set(environment__stiffness=2.0, sim__operator__script="demo")
            rig.start()                      # START, and heartbeats while the rig lives
            rec = rig.record(2.0)            # 2 s of every tick, as named arrays with units
            print(rec.velocity.max(), rec.units["velocity"], rec.lost)
            rec = rig.run([(1.0, {"environment.stiffness": 5.0})], seconds=3.0)
            rec.save("run.h5")               # hbox plot run.h5 marks the change at 1 s

Each end has its own Zenoh session (the real stack, multicast scouting off):
the target's :class:`~hapticbox.target.net.node.TargetNode` listens on
``tcp/127.0.0.1:<port>``, the host's :class:`~hapticbox.host.client.HostClient`
(:attr:`Rig.client`, for anything the methods below do not cover) connects to it.

**Experiment methods.**

* :meth:`Rig.set` changes fields of the set in force as ``hbox set`` does
  (:meth:`~hapticbox.host.client.HostClient.set_fields`: the target's current set, the
  fields replaced, the whole set revalidated, a deploy). Field names are the set's
  dotted names; as keyword arguments a double underscore stands for the dot
  (``environment__stiffness=2``), or pass them as they are
  (``rig.set(**{"environment.stiffness": 2})`` or ``rig.set({"environment.stiffness": 2})``).
  A bad value raises a ParameterError naming the field before anything is sent; a set the
  target refuses, :class:`~hapticbox.common.errors.DeployRefusedError`.
* :meth:`Rig.record` returns the next ``seconds`` of telemetry (``seconds × loop rate``
  sequence numbers) as a :class:`~hapticbox.host.recorded.Recorded`: one numpy array
  per channel, its unit, sequence gaps counted.
* :meth:`Rig.run` is :meth:`record` with a **script**: a list of ``(t, fields)`` steps,
  each applied by :meth:`set` once the recording's device time from its first sample
  reaches ``t`` s (in increasing t). It starts the target if it is idle, once the
  recording has begun (so it holds the START), and stops it at the end if it started
  it. What each step asked for, and the revision it became, is in
  :attr:`Recorded.changes`; the ``revision`` channel says from which tick.
* :meth:`Rig.start` / :meth:`Rig.stop`: START plus a heartbeat (the watchdog is fed), and
  STOP. On the simulator a START restarts the operator's script
  (:mod:`hapticbox.target.device.sim`).

**Scripts.** The loop runs in its own process (``loop_in_process=False``, the
default: the real-time arrangement of ``hbox-target``), started with
``multiprocessing``'s *spawn*, which imports the main module again in the new
process. A script that makes a Rig must therefore do it under ``if __name__ ==
"__main__":`` (a notebook needs nothing). Without it the loop process fails at its
start; the Rig then raises a LoopProcessError that says so. ``loop_in_process=True``
runs the loop on a thread of this process instead.

**A failure during start** (a bad device, a set the loop refuses, a port in use, a
script without the guard) releases everything already made: the loop process is
ended and its shared memory (``/dev/shm/hbox-<pid>-*``) unlinked, so nothing leaks.

``clock`` is ``"realtime"`` or ``"virtual"`` (as fast as possible: the watchdog then
counts loop time, so disable it or heartbeat often). ``device="NAME[:ARG]"`` picks
the backend as ``hbox-target --device`` does (default: the set's ``[device]`` table,
the simulator unless it says otherwise).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping, Sequence
from types import TracebackType

from hapticbox.common.errors import (
    HapticBoxError,
    LoopProcessDiedError,
    LoopProcessError,
    ParameterError,
    RecordingError,
)
from hapticbox.common.messages import CommandKind, Status, TelemetryBatch
from hapticbox.common.netconfig import host_config, target_config
from hapticbox.common.params import ParameterSet
from hapticbox.host.client import HostClient
from hapticbox.host.launch import free_port as free_port
from hapticbox.host.recorded import Recorded, SetChange
from hapticbox.target.net.node import TargetNode
from hapticbox.target.service import TargetDaemon

#: a script step: (s of device time from the recording's first sample, fields to set)
Step = tuple[float, Mapping[str, object]]

_SPAWN_HINT = (
    "the loop process ended before it was ready; a script that makes a Rig must do so under "
    '`if __name__ == "__main__":` (the loop process is spawned and imports the main module again)'
)


def field_names(changes: Mapping[str, object] | None, fields: Mapping[str, object]) -> dict[str, object]:
    """``changes`` and ``fields`` as one mapping of dotted names (``a__b`` → ``a.b`` in either:
    no field's name has a double underscore)."""
    out: dict[str, object] = {}
    for k, v in (*(changes or {}).items(), *fields.items()):
        out[k.replace("__", ".")] = v
    if not out:
        raise ParameterError([("set", "no field given: e.g. rig.set(environment__stiffness=2.0)")])
    return out


def check_script(script: Sequence[Step]) -> list[Step]:
    """The script's steps, checked: each a (t, fields) with t finite, ≥ 0 and increasing."""
    out: list[Step] = []
    last = -math.inf
    for i, step in enumerate(script):
        where = f"script[{i}]"
        if not (isinstance(step, tuple | list) and len(step) == 2):
            raise ParameterError([(where, f"{step!r}: must be a pair (t in s, {{field: value}})")])
        t, fields = step
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t) or t < 0:
            raise ParameterError([(f"{where}.t", f"{t!r}: must be a finite number of seconds ≥ 0")])
        if t < last:
            raise ParameterError([(f"{where}.t", f"{t!r} s comes before the step before it ({last!r} s)")])
        if not isinstance(fields, Mapping) or not fields:
            raise ParameterError([(f"{where}.fields", f"{fields!r}: must be a non-empty {{field: value}}")])
        last = float(t)
        out.append((float(t), dict(fields)))
    return out


class _Collector:
    """Telemetry batches as they arrive, with the first sample's seq and t; wait on counts."""

    def __init__(self) -> None:
        self.batches: list[TelemetryBatch] = []
        self.first_seq = -1
        self.last_seq = -1
        self.t0 = math.nan
        self.t_last = math.nan
        self._cond = threading.Condition()

    def __call__(self, b: TelemetryBatch) -> None:
        if not b.n:
            return
        with self._cond:
            if self.first_seq < 0:
                self.first_seq = b.seq
                self.t0 = float(b.channels["t"][0])
            self.batches.append(b)
            self.last_seq = b.seq + b.n - 1
            self.t_last = float(b.channels["t"][-1])
            self._cond.notify_all()

    def wait_samples(self, n: int, timeout: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self.last_seq - self.first_seq + 1 >= n >= 0, timeout)

    def wait_time(self, t: float, timeout: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self.t_last - self.t0 >= t, timeout)

    def snapshot(self, n: int) -> list[TelemetryBatch]:
        """The batches up to the first ``n`` sequence numbers (the last one cut there)."""
        with self._cond:
            out: list[TelemetryBatch] = []
            end = self.first_seq + n
            for b in self.batches:
                if b.seq >= end:
                    break
                if b.seq + b.n > end:
                    k = end - b.seq
                    b = TelemetryBatch.from_arrays(
                        b.device_id, b.seq, {c: v[:k] for c, v in b.channels.items()}
                    )
                out.append(b)
            return out


class Rig:
    """A target and a host, started together, closed together (see the module docstring)."""

    def __init__(
        self,
        pset: ParameterSet | None = None,
        *,
        device_id: str = "rig",
        clock: str = "realtime",
        loop_in_process: bool = False,
        port: int | None = None,
        device: str | None = None,
    ) -> None:
        if clock not in ("realtime", "virtual"):
            raise ParameterError([("clock", f"{clock!r}: must be 'realtime' or 'virtual'")])
        self.device_id = device_id
        self.pset = pset or ParameterSet.default()
        if device is not None:  # NAME[:ARG], as hbox-target --device
            from hapticbox.target.device import registry

            self.pset = registry.apply(self.pset, device)
        self.endpoint = f"tcp/127.0.0.1:{port or free_port()}"
        #: revision → the set's TOML, for every set this rig deployed (and the first)
        self.sets: dict[int, str] = {1: self.pset.to_toml()}
        self._started = False
        self.daemon = TargetDaemon(
            device_id, self.pset, realtime=clock == "realtime", in_process=loop_in_process
        )
        self.node: TargetNode | None = None
        self.client: HostClient
        try:
            try:
                self.daemon.start()
            except (EOFError, LoopProcessDiedError) as e:  # the spawned loop process died, e.g.
                # while importing the main module
                raise LoopProcessError(f"{e}: {_SPAWN_HINT}" if str(e) else _SPAWN_HINT) from None
            self.node = TargetNode(target_config(listen=[self.endpoint]), device_id, self.daemon)
            self.daemon.publish_telemetry = self.node.publish_telemetry
            self.daemon.publish_event = self.node.publish_event
            self.client = HostClient(host_config(connect=[self.endpoint]))
        except BaseException:  # release what was made: the node, the loop process, its memory
            if self.node is not None:
                self.node.close()
            self.daemon.close()
            raise

    # --- experiment ---------------------------------------------------------------
    def params(self) -> ParameterSet:
        """The set in force on the target."""
        return ParameterSet.from_toml(self.client.get_params(self.device_id).toml)

    def set(self, changes: Mapping[str, object] | None = None, /, **fields: object) -> int:
        """Change fields of the set in force (module docstring); the new revision."""
        updates = field_names(changes, fields)
        pset, reply = self.client.set_fields(self.device_id, updates)  # hbox set's own path
        rev = int(reply.revision or 0)
        self.sets[rev] = pset.to_toml()
        return rev

    def start(self) -> None:
        """START, and heartbeats every 0.1 s until :meth:`stop` or :meth:`close`."""
        self.client.command(self.device_id, CommandKind.START)
        self.client.start_heartbeat(self.device_id)
        self._started = True

    def stop(self) -> None:
        """Heartbeats off, STOP (the torque ramps to zero)."""
        self.client.stop_heartbeat()
        self.client.command(self.device_id, CommandKind.STOP, check=False)
        self._started = False

    def state(self, timeout: float = 5.0) -> str:
        """The target's safety state, from its next status message."""
        got: list[Status] = []
        ready = threading.Event()

        def on_status(s: Status) -> None:
            got.append(s)
            ready.set()

        sub = self.client.subscribe_status(self.device_id, on_status)
        try:
            if not ready.wait(timeout):
                raise HapticBoxError(f"target {self.device_id!r} sent no status within {timeout:g} s")
        finally:
            sub.close()
        return got[0].state

    def record(self, seconds: float, *, timeout: float | None = None) -> Recorded:
        """The next ``seconds`` of telemetry: ``round(seconds × loop rate)`` sequence numbers."""
        return self._record(seconds, [], timeout)

    def run(
        self, script: Sequence[Step], seconds: float | None = None, *, timeout: float | None = None
    ) -> Recorded:
        """Record while the script's sets are applied at their times (module docstring).
        ``seconds`` defaults to the last step's t + 1 s."""
        steps = check_script(script)
        if seconds is None:
            seconds = (steps[-1][0] if steps else 0.0) + 1.0
        start = not self._started or self.state() != "running"
        try:
            return self._record(seconds, steps, timeout, start=start)
        finally:
            if start and self._started:
                self.stop()

    def _record(
        self, seconds: float, steps: list[Step], timeout: float | None, *, start: bool = False
    ) -> Recorded:
        if isinstance(seconds, bool) or not isinstance(seconds, int | float) or not 0 < seconds <= 3600:
            raise ParameterError([("seconds", f"{seconds!r}: must be > 0 and ≤ 3600 s")])
        pset = self.params()
        rate = pset.loop.rate
        n = max(1, round(seconds * rate))
        wait = timeout if timeout is not None else 30.0 + 10.0 * seconds  # a loaded CI machine
        deadline = time.monotonic() + wait
        got = _Collector()
        sub = self.client.subscribe_telemetry(self.device_id, got)
        asked: list[SetChange] = []
        try:
            if start:  # after subscribing: the recording holds the START and what follows it
                self.start()
            for t, fields in steps:
                if not got.wait_time(t, max(0.0, deadline - time.monotonic())):
                    raise RecordingError(f"rig.run: device time never reached the step at {t:g} s")
                rev = self.set(dict(fields))
                asked.append(SetChange(got.t_last - got.t0, rev, dict(fields)))
            if not got.wait_samples(n, max(0.0, deadline - time.monotonic())):
                have = max(0, got.last_seq - got.first_seq + 1)
                raise RecordingError(
                    f"rig.record: {have} of {n} samples ({seconds:g} s at {rate:g} Hz) within {wait:g} s"
                )
        finally:
            sub.close()
        return Recorded.from_batches(
            got.snapshot(n), device_id=self.device_id, loop_rate=rate, sets=dict(self.sets), changes=asked
        )

    # --- lifecycle ----------------------------------------------------------------
    def close(self) -> None:
        self.client.close()
        if self.node is not None:
            self.node.close()
        self.daemon.close()

    def __enter__(self) -> Rig:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
