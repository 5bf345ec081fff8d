"""The target daemon's core: a loop process, its parameter sets, and what the network asks of it.

:class:`TargetDaemon` implements :class:`~hapticbox.target.net.node.TargetService`
for a :class:`~hapticbox.target.net.node.TargetNode`:

* ``params()``: the set in force, its revision and hash;
* ``deploy(toml)``: validated here (field errors come back in the reply),
  compiled in the loop process off the tick, swapped in at a tick boundary;
  the reply carries the new revision. The running set is untouched by a
  refused one;
* ``command(cmd)``: start, stop, e-stop, reset and heartbeat become counter
  bumps in the loop's shared control block (no wait on the loop);
* ``status()``: safety state, revision, hash, faults and loop statistics;
* ``host_gone(host)``: the last session of ``host`` went (the node watches the host
  tokens): the control lease is released at once if ``host`` holds it, and that host's
  deploys and commands (all but an e-stop) are refused until a new session of it shows its
  token (the daemon watches the tokens' arrivals itself, see :meth:`TargetDaemon.attach_teleop`).
  A host whose token was never seen is not refused: a new host's first query may arrive
  before its token, and a schema-2 host without tokens still works (it then loses the lease
  by silence only).

What the service decides from, and what it asks the loop: a START is refused from the loop's
own newest telemetry row (never the pump's view, which lags by up to a batch and more under
load), unless a RESET was sent that the loop has not taken yet (it takes a reset before a start
in the same tick). Nothing on the pump asks the loop process through its pipe (a deploy may hold
it for seconds): a device fault's event is worded at once from the device's event ring
(shared memory: the cause the device reported, e.g. its watchdog's zeroing time on the device
clock), and a helper thread asks the loop for the device's own words (the event waits for
them only when the ring held no cause); a deploy that timed out (the loop may still apply it)
is settled by another one, which re-reads the loop's revision once the loop answers again;
until then ``status.faults`` says so. The device-watchdog drill (``drill``, :meth:`TargetDaemon._drill`)
is the one command that goes through the pipe, bounded by :data:`DRILL_TIMEOUT`.

Identity: the node passes on a deploy or command only when its key's sender is
the payload's ``host_id`` (under TLS, the certificate's name), so the lease holder,
``status.owner`` and the events name who really sent it.

The loop runs in its own process by default (``in_process=True`` puts it
on a thread, for tests and notebooks). A pump thread (never the loop's) drains the loop's
telemetry ring every ``batch_period`` seconds into
:class:`~hapticbox.common.messages.TelemetryBatch` messages, watches the
safety state for transitions and publishes them as events.

Teleoperation (issue 17): once the node has a session it calls :meth:`attach_teleop`,
and a :class:`~hapticbox.target.teleop.link.TeleopLink` carries this side's state to the
peer named by the set's ``teleop.peer`` and the peer's back, through the loop's
teleoperation port (shared memory); each deploy reconfigures it. A set naming this target
as its own peer is refused; a peer that e-stops while this side runs e-stops it too.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zenoh
from hapticbox.common import __version__
from hapticbox.common.errors import FieldError, HapticBoxError, LoopProcessError, ParameterError
from hapticbox.common.keys import DeviceKeys, host_of_token
from hapticbox.common.messages import (
    Command,
    CommandKind,
    DeviceMessage,
    Event,
    LoopStats,
    ParamsMessage,
    Reply,
    Status,
    TelemetryBatch,
)
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import FAULT_TEXT
from hapticbox.target.device.serial_device import fault_reason
from hapticbox.target.loop.process import LoopProcess, drill_watchdog
from hapticbox.target.loop.telemetry import (
    CHANNELS,
    INDEX,
    MAX_LATENESS,
    MISSES,
    TICKS,
    WATCHDOG_TRIPS,
    TelemetryRing,
)
from hapticbox.target.loop.thread import LoopThread
from hapticbox.target.safety.layer import Fault, SafetyState
from hapticbox.target.teleop.link import TeleopLink

#: telemetry channels published (all of them).
PUBLISHED = CHANNELS
_STATS_WINDOW = 10_000  # ticks kept for the status percentiles
#: no telemetry row for this long (s) while the loop process lives: it is stuck, and killed
STALL_TIMEOUT = 1.5
#: the control lease lapses this long (s) after its holder's last command or heartbeat (or
#: safety.heartbeat_timeout + 0.5 s, if longer: always after the watchdog), so a holder that
#: goes silent releases it by silence; one whose sessions are all gone (their liveliness
#: tokens, see host_gone) releases it at once
LEASE_TERM = 2.0
#: how long a loop-process deploy may take before its reply says it timed out, s (the loop may
#: still apply it: see ``TargetDaemon._settle_deploys``)
DEPLOY_TIMEOUT = 10.0
#: how long the helper thread keeps asking the loop why its device faulted, s (the pipe may be
#: held by a deploy for up to DEPLOY_TIMEOUT); the fault's event waits for the answer or this
ASK_BOUND = DEPLOY_TIMEOUT + 2.0
#: the device-watchdog drill runs only while the set in force plays a table (``controller.mode =
#: "excitation"``) of at most this share of ``safety.torque_limit``, hbox check's bound
DRILL_TORQUE_FRACTION = 0.1
#: how long the drill's request may wait for the loop process's pipe, s
DRILL_TIMEOUT = 2.0


class TargetDaemon:
    """A simulated-device target: the loop in its own process, served to the network."""

    def __init__(
        self,
        device_id: str,
        pset: ParameterSet,
        *,
        realtime: bool = True,
        batch_period: float = 0.01,
        capacity: int = 1 << 15,
        in_process: bool = False,
        stall_timeout: float = STALL_TIMEOUT,
        data_dir: Path | None = None,
        cpu: int | None = None,
        deploy_timeout: float = DEPLOY_TIMEOUT,
    ) -> None:
        self.device_id = device_id
        #: the only folder a deployed set may name files in (an operator script's CSV); None: none
        self.data_dir = data_dir
        self.version = __version__
        # Two locks, so that nothing slow stands in front of an e-stop. A deploy (validated
        # here, compiled in the loop process: seconds, for a big set) holds only _deploy_lock;
        # commands hold _control_lock just for a counter bump in shared memory (microseconds),
        # and no other code takes it. params() and status() read one immutable snapshot.
        self._deploy_lock = threading.Lock()
        self._control_lock = threading.Lock()
        self._current: tuple[ParameterSet, int] = (pset, 1)  # (set in force, revision), swapped whole
        # the control lease: (holder, monotonic time it lapses); under _control_lock
        self._lease: tuple[str, float] = ("", 0.0)
        self.loop: LoopProcess | LoopThread = (
            LoopThread(pset, revision=1, realtime=realtime, capacity=capacity)
            if in_process
            else LoopProcess(pset, revision=1, realtime=realtime, capacity=capacity, cpu=cpu)
        )
        self.batch_period = batch_period
        self.deploy_timeout = deploy_timeout
        self.stall_timeout = stall_timeout
        self.stalled = False
        self.publish_telemetry: Callable[[TelemetryBatch], object] = lambda batch: None
        self.publish_event: Callable[[Event], object] = lambda event: None
        self._late = np.zeros(_STATS_WINDOW)
        self._body = np.zeros(_STATS_WINDOW)
        self._n_stats = 0
        self._state = SafetyState.IDLE
        self._fault = Fault.NONE
        #: why and when the loop last left RUNNING (Status.stopped; written by the pump only)
        self._last_stop = ""
        #: the host whose STOP was taken last (a str store, read by the pump)
        self._stop_from = ""
        self._device_reason = ""  # what the device said of its last fault
        self._watchdog_trips = 0  # as last published
        self._dev_seq = 0  # the device event ring's next record to publish
        # ring rows committed when the last reset was sent: rows from seq + 1 on were written by
        # ticks that had read it (under _control_lock)
        self._reset_seq = -2
        # device faults whose event waits for the device's reason: (event kind, t); the asking
        # thread runs while this is not empty (both under _ask_lock)
        self._reasons: list[tuple[str, float, bool]] = []
        #: the reason of the device fault the device's event ring announced (pump only)
        self._cause = ""
        self._reason_thread: threading.Thread | None = None
        # deploys that timed out, by revision: the loop may still apply them; the settling
        # thread runs while this is not empty (both under _ask_lock)
        self._unknown: dict[int, ParameterSet] = {}
        self._settle_thread: threading.Thread | None = None
        self._ask_lock = threading.Lock()
        # hosts whose sessions are all gone (host_gone), refused until a new token of theirs
        # shows (under _control_lock); the liveliness subscriber that sees those arrive
        self._gone: set[str] = set()
        self._hosts_sub: object | None = None
        self._t = 0.0
        self._stop = threading.Event()
        self._pump = threading.Thread(target=self._pump_loop, name="hbox-telemetry-pump", daemon=True)
        self.batches = 0
        self.rows = 0
        #: the teleoperation link, once the network is attached (attach_teleop)
        self.teleop: TeleopLink | None = None

    # --- lifecycle ---------------------------------------------------------------
    def start(self, timeout: float = 120.0) -> None:
        """Start the loop (waiting up to ``timeout`` s for it: a loaded machine takes long to
        spawn an interpreter and import the stack), then the pump."""
        self.loop.start(timeout)
        self._pump.start()

    def close(self) -> None:
        """Stop the loop (zero torque at its next tick, before anything else), the pump, the rest."""
        control = self.loop.control
        if control is not None and self.loop.alive():
            control.exit()
        if self.teleop is not None:
            self.teleop.close()
        sub, self._hosts_sub = self._hosts_sub, None
        undeclare = getattr(sub, "undeclare", None)
        if callable(undeclare):
            with contextlib.suppress(Exception):  # the session may be closed already
                undeclare()
        self._stop.set()
        if self._pump.is_alive():
            self._pump.join(2.0)
        for helper in (self._reason_thread, self._settle_thread):
            if helper is not None and helper.is_alive():
                helper.join(2.0)
        self.loop.close()

    def attach_teleop(self, session: zenoh.Session) -> None:
        """The network is up (called by the node with its zenoh session): watch the host
        tokens' arrivals (see :meth:`host_gone`), start the teleoperation link over the loop's
        port and configure it for the set in force."""
        if self._hosts_sub is None:
            self._hosts_sub = session.liveliness().declare_subscriber(
                DeviceKeys(self.device_id).hosts, self._on_host_token, history=True
            )
        loop = self.loop
        # the loop process's port over its segment, or (a loop thread) the loop's own
        port = loop.teleop if isinstance(loop, LoopProcess) else loop.loop.teleop
        if port is None or self.teleop is not None:
            return
        self.teleop = TeleopLink(
            session,
            self.device_id,
            port,
            on_event=lambda text: self.publish_event(Event(self.device_id, "teleop", text, self._t)),
            on_peer_estop=self._peer_estop,
        )
        self.teleop.configure(self._current[0])

    def _peer_estop(self, peer: str) -> None:
        """The teleoperation peer went to e-stop: this side too, if it runs (zenoh's thread; the
        control lock is held for a counter bump only)."""
        c = self.loop.control if self.loop.alive() else None
        if c is None or self._state not in (SafetyState.RUNNING, SafetyState.STOPPING):
            return
        with self._control_lock:
            c.estop()
        self.publish_event(
            Event(
                self.device_id,
                "teleop",
                f"teleop: peer {peer} e-stopped: e-stopping {self.device_id}",
                self._t,
            )
        )

    @property
    def report(self) -> list[str]:
        """What the real-time clock could and could not set up."""
        return self.loop.report

    # --- TargetService -------------------------------------------------------------
    @property
    def _revision(self) -> int:
        return self._current[1]

    def params(self) -> ParamsMessage | None:
        pset, rev = self._current
        return ParamsMessage(pset.to_toml(), rev, pset.hash)

    def device(self) -> DeviceMessage | None:
        """What the device said of itself when the loop connected it (None before that)."""
        info = self.loop.device_info
        if info is None:
            return None
        return DeviceMessage(
            info.backend,
            info.description[:1024],
            info.counts_per_rev,
            info.timebase_hz,
            info.torque_per_volt,
            info.transducer_gain,
            info.reference_limit,
            info.paced,
            info.simulated,
            tuple((str(k)[:256], str(v)[:1024]) for k, v in info.extra[:64]),
        )

    # --- the control lease ---------------------------------------------------------------
    def _lease_term(self) -> float:
        # longer than the watchdog's timeout (plus a margin for the tick that sees a heartbeat):
        # a holder that goes silent is stopped by the watchdog before another host may take over
        return max(LEASE_TERM, self._current[0].safety.heartbeat_timeout + 0.5)

    def owner(self, now: float | None = None) -> str:
        """The host holding the control lease ("" when none does or it lapsed)."""
        holder, until = self._lease
        return holder if holder and (time.monotonic() if now is None else now) < until else ""

    def _refusal(self, host: str, force: bool, what: str, now: float) -> str:
        """Why ``host`` may not act now ("" if it may); hold _control_lock. A host whose
        sessions are all gone is refused even with ``force``."""
        gone = self._gone_refusal(host, what)
        if gone:
            return gone
        holder = self.owner(now)
        if holder and holder != host and not force:
            left = self._lease[1] - now
            return (
                f"{what} refused: {holder} holds the control lease (it lapses {left:.1f} s after "
                f"their last command or heartbeat); --force takes it over"
            )
        return ""

    def _claim(self, host: str, force: bool, what: str) -> tuple[str, str]:
        """Take or renew the lease for ``host`` (hold _control_lock): ``(refusal, event)``,
        each "" when there is none."""
        now = time.monotonic()
        holder = self.owner(now)
        refusal = self._refusal(host, force, what, now)
        if refusal:
            return refusal, ""
        self._lease = (host, now + self._lease_term())
        if holder == host:
            return "", ""
        if holder:
            return "", f"{host} took the control lease from {holder} (forced)"
        return "", f"{host} took the control lease"

    def host_gone(self, host: str) -> None:
        """The last zenoh session of ``host`` is gone (its liveliness token went away: the
        process died, was killed or closed): if it holds the control lease, release it now,
        with a ``lease`` event, instead of waiting for the lease to lapse by silence.

        A loop that is running under the watchdog (``safety.watchdog`` on) is stopped too
        (the stop ramp, as a ``stop`` command): nobody feeds its watchdog any more, which would
        stop it within ``safety.heartbeat_timeout``, and a host that takes the freed lease must
        not inherit a motor it did not start. With the watchdog off (stand-alone use, ``hbox
        start --detach``) the run goes on. The watchdog itself is untouched.

        Called on zenoh's thread (:class:`~hapticbox.target.net.node.TargetNode`). It takes
        only ``_control_lock``, which is held for counter bumps and never by the loop's tick
        (the loop runs in its own process).
        """
        c = self.loop.control if self.loop.alive() else None
        stopping = False
        with self._control_lock:
            if host:
                self._gone.add(host)  # refused from now on, until a new token of it shows
            if not host or self.owner() != host:
                return
            self._lease = ("", 0.0)
            # not judged by self._state, the pump's view (up to a batch old): a START taken just
            # before the holder died would be missed. A stop of a loop that is not running is
            # nothing (the safety layer ignores it).
            if c is not None and self._current[0].safety.watchdog:
                c.stop()
                stopping = self._state is not SafetyState.IDLE
        why = ": stopping the loop (nobody feeds its watchdog)" if stopping else ""
        self._lease_event(f"{host} lost the control lease: its session is gone{why}")

    def _on_host_token(self, sample: zenoh.Sample) -> None:
        """A host session's token came (or went): one that came makes its host welcome again
        (zenoh's thread; takes _control_lock for a set update only). Its departures are the
        node's to report (:meth:`host_gone`, when the last one goes)."""
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            host, _ = host_of_token(sample.key_expr, self.device_id)
        except HapticBoxError:
            return
        with self._control_lock:
            self._gone.discard(host)

    def _gone_refusal(self, host: str, what: str) -> str:
        """Why ``host`` may not act because its sessions are gone ("" if it may); hold
        _control_lock."""
        if host not in self._gone:
            return ""
        return (
            f"{what} refused: every session of {host} is gone (its liveliness token went away): "
            f"a request sent as {host} now comes from a dead host or an impostor; a host that "
            f"comes back is taken once its new session's token is seen here"
        )

    def _lease_event(self, detail: str) -> None:
        if detail:
            self.publish_event(Event(self.device_id, "lease", detail, self._t))

    def deploy(self, toml_text: str, host_id: str = "", force: bool = False) -> Reply:
        """Validate and apply a set; takes or needs the control lease (``force`` takes it over)."""
        with self._control_lock:  # a refused set must not take the lease: only check it here
            refusal = self._refusal(host_id, force, "deploy", time.monotonic())
        if refusal:
            return Reply.failure(refusal, revision=self._revision)
        with self._deploy_lock:  # one deploy at a time; commands never wait for it
            old, rev = self._current
            with self._ask_lock:  # a revision a timed-out deploy may still take is not reused
                new_rev = max([rev, *self._unknown]) + 1
            try:
                # a set file that names no device is deployed to this target's own
                pset = ParameterSet.from_toml(toml_text, device=old.device, data_dir=self.data_dir)
                if pset.teleop.peer == self.device_id:
                    raise ParameterError(
                        [("teleop.peer", f"{pset.teleop.peer!r} is this target itself: name the other one")]
                    )
                if isinstance(self.loop, LoopProcess):
                    self.loop.deploy_unknown = False  # set again if this one times out
                self.loop.deploy(pset, new_rev, self.deploy_timeout)
            except FieldError as e:  # the (field, message) pairs travel as pairs
                return Reply.from_parameter_error(e, revision=rev)
            except LoopProcessError as e:
                if not getattr(self.loop, "deploy_unknown", False):
                    return Reply.failure(str(e), revision=rev)
                self._unknown_deploy(pset, new_rev)
                return Reply.failure(
                    f"{e}: the loop may still apply it as revision {new_rev}; `hbox status` says "
                    f"when that is known",
                    revision=rev,
                )
            except HapticBoxError as e:
                return Reply.failure(str(e), revision=rev)
            with self._control_lock:  # accepted: now it takes (or renews) the lease
                refusal, taken = self._claim(host_id, force, "deploy")
            if refusal:  # another host took the lease while this set compiled: it still applies
                taken = ""
            rev = new_rev
            self._current = (pset, rev)
            with self._ask_lock:  # the loop answered this one: the earlier ones are settled too
                for r in [r for r in self._unknown if r < rev]:
                    del self._unknown[r]
            if self.teleop is not None:
                self.teleop.configure(pset)
        self._lease_event(taken)
        self.publish_event(
            Event(
                self.device_id,
                "deploy",
                f"revision {rev} {pset.name} {pset.hash[:12]} from {host_id or '(local)'}",
                self._t,
            )
        )
        return Reply.success(rev, f"deployed revision {rev}")

    def command(self, command: Command) -> Reply:
        """A counter bump in the loop's control block, behind nothing slower than another bump:
        an e-stop is taken at the loop's next tick whatever a deploy is doing. An e-stop is
        taken from any host, always; every other command takes or needs the control lease, and
        a heartbeat from a host that does not hold it feeds no watchdog."""
        kind = command.kind
        c = self.loop.control
        if c is None or not self.loop.alive():
            return Reply.failure("the loop process is not running", revision=self._revision)
        taken = ""
        if kind is CommandKind.START:  # a start the loop would drop is refused, said why
            refused = self._start_refusal()
            if refused:
                return Reply.failure(refused, revision=self._revision)
        if kind is CommandKind.DRILL:
            return self._drill(command)
        with self._control_lock:
            if kind is CommandKind.ESTOP:
                c.estop()
            elif kind is CommandKind.STOP and command.host_id in self._gone:
                # a stop only lowers the torque: taken from a host marked gone too (its token
                # may be late after a blip, and with the watchdog off nothing else stops the
                # run), but it takes no lease: a dead host is never leased again
                self._stop_from = command.host_id
                c.stop()
                taken = ""
            elif kind is CommandKind.RELEASE:
                if self.owner() == command.host_id:
                    self._lease = ("", 0.0)
                    taken = f"{command.host_id} released the control lease"
            else:
                refusal, taken = self._claim(command.host_id, command.force, str(kind))
                if refusal:
                    return Reply.failure(refusal, revision=self._revision)
                if kind is CommandKind.HEARTBEAT:
                    c.heartbeat()
                elif kind is CommandKind.START:
                    c.heartbeat()
                    c.start()
                elif kind is CommandKind.STOP:
                    self._stop_from = command.host_id
                    c.stop()
                elif kind is CommandKind.RESET:
                    c.reset()
                    ring = self.loop.ring
                    self._reset_seq = ring.seq if ring is not None else -2
        rev = self._revision
        self._lease_event(taken)
        if kind is not CommandKind.HEARTBEAT and kind is not CommandKind.RELEASE:
            self.publish_event(Event(self.device_id, str(kind), f"from {command.host_id}", self._t))
        return Reply.success(rev, f"{kind} sent")

    def _drill(self, command: Command) -> Reply:
        """The device-watchdog drill (``hbox check``): refused without the lease, unless the loop
        runs a small table (:meth:`_drill_refusal`), and by a device that has no watchdog; else
        the loop process's device withholds its commands (through the pipe, off the tick: a
        count its commit reads) and its own watchdog trips: a device fault whose event carries
        the zeroing time on the device clock."""
        host = command.host_id
        with self._control_lock:
            refusal = self._refusal(host, command.force, "drill", time.monotonic())
        if refusal:
            return Reply.failure(refusal, revision=self._revision)
        # no deploy may land between the check of the set in force and the drill's start (the
        # device holds the last command until its watchdog trips): the drill holds the deploy
        # lock, and never waits for it (a deploy under way refuses the drill instead)
        if not self._deploy_lock.acquire(blocking=False):
            return Reply.failure("drill refused: a deploy is under way", revision=self._revision)
        try:
            refusal = self._drill_refusal()
            if refusal:
                return Reply.failure(refusal, revision=self._revision)
            with self._control_lock:
                refusal, taken = self._claim(host, command.force, "drill")
            if refusal:
                return Reply.failure(refusal, revision=self._revision)
            self._lease_event(taken)
            loop = self.loop
            try:
                periods, why = (
                    loop.drill_watchdog(DRILL_TIMEOUT)
                    if isinstance(loop, LoopProcess)
                    else drill_watchdog(loop.device)
                )
            except HapticBoxError as e:  # the pipe is busy or the loop is gone
                return Reply.failure(f"drill refused: {e}", revision=self._revision)
        finally:
            self._deploy_lock.release()
        if why:
            return Reply.failure(why, revision=self._revision)
        detail = f"from {host}: commands withheld for {periods} periods"
        self.publish_event(Event(self.device_id, "drill", detail, self._t))
        return Reply.success(self._revision, f"drill sent: commands withheld for {periods} periods")

    def _drill_refusal(self) -> str:
        """Why a drill may not run now ("" if it may): the loop's newest row must be RUNNING
        with |τ_out| ≤ :data:`DRILL_TORQUE_FRACTION`·``safety.torque_limit``, and the set in force
        an excitation table within that bound (the device holds the last command until its
        watchdog zeroes it, so nothing bigger may be in force)."""
        ring: TelemetryRing | None = self.loop.ring
        if ring is None or ring.seq == 0:
            return "drill refused: the loop has written no telemetry yet"
        row = ring.latest(1)[0]
        code = row[INDEX["safety_state"]]
        state = SafetyState(int(code)) if math.isfinite(code) else SafetyState.IDLE
        if state is not SafetyState.RUNNING:
            return (
                f"drill refused: the target is {state.name.lower()}: the device-watchdog drill runs only "
                "while RUNNING a small table (hbox check plays one)"
            )
        with self._ask_lock:
            unknown = sorted(self._unknown)
        if unknown:  # a timed-out deploy may still be applied: the set in force is not known
            return f"drill refused: deploy revision {unknown[-1]} is unknown (`hbox status`)"
        pset = self._current[0]
        if pset.controller.lag_compensation > 0:  # the lead raises what is written above the table
            return (
                "drill refused: controller.lag_compensation is on (the lead writes more than the "
                "table's torque): deploy the check's table without it"
            )
        bound = DRILL_TORQUE_FRACTION * pset.safety.torque_limit
        peak = max((abs(x) for x in pset.controller.excitation.torque), default=0.0)
        if pset.controller.mode != "excitation" or peak > bound:
            return (
                f"drill refused: the set in force must play a table of at most "
                f"{DRILL_TORQUE_FRACTION:.0%} of safety.torque_limit ({bound:g} N·m; controller.mode "
                f"{pset.controller.mode!r}, table peak {peak:g} N·m): the device holds the last "
                "command until its watchdog trips"
            )
        out = row[INDEX["tau_out"]]
        if not abs(out) <= bound:
            return f"drill refused: the torque written is {out:g} N·m, above {bound:g} N·m"
        return ""

    def _start_refusal(self) -> str:
        """Why a START now would be dropped by the loop ("" if it would be taken), judged from
        the loop's own newest telemetry row, not the pump's view (a batch old, or more when
        the pump lags).

        The ring's row count ``s`` read right after a reset was sent: a tick that was already
        running may have read the commands before it, so row ``s`` may not show the reset, but
        every row from ``s + 1`` on was written by a tick that started after it. Until one of
        those is committed (``seq ≥ s + 2``) the reset is in flight, and the loop takes it
        before a start that comes with or after it: such a start is not refused.
        """
        ring: TelemetryRing | None = self.loop.ring  # None once the loop is closed
        if ring is None:
            return ""
        seq = ring.seq
        if seq == 0 or seq < self._reset_seq + 2:
            return ""
        row = ring.latest(1)[0]
        code, fault_code = row[INDEX["safety_state"]], row[INDEX["fault"]]
        if not math.isfinite(code) or int(code) not in (SafetyState.FAULT, SafetyState.ESTOP):
            return ""
        state = SafetyState(int(code))
        fault = Fault(int(fault_code)) if math.isfinite(fault_code) else Fault.NONE
        why = fault.name.lower() if fault is not Fault.NONE else state.name.lower()
        if fault is Fault.DEVICE and self._device_reason:
            why = f"device: {self._device_reason}"
        return f"start refused: the target is in {state.name.lower()} ({why}); reset it first"

    def status(self) -> Status:
        n = min(self._n_stats, _STATS_WINDOW)
        late = self._late[:n]
        body = self._body[:n]
        h = self.loop.ring.header if self.loop.ring is not None else np.zeros(8)
        stats = LoopStats(
            ticks=int(h[TICKS]),
            misses=int(h[MISSES]),
            lateness_p50=float(np.percentile(late, 50)) if n else 0.0,
            lateness_p99=float(np.percentile(late, 99)) if n else 0.0,
            lateness_max=float(h[MAX_LATENESS]),
            body_p50=float(np.percentile(body, 50)) if n else 0.0,
            body_max=float(body.max()) if n else 0.0,
        )
        faults: tuple[str, ...] = ()
        if self._fault is Fault.DEVICE and self._device_reason:
            faults = (f"device: {self._device_reason}",)
        elif self._fault is not Fault.NONE:
            faults = (self._fault.name.lower(),)
        if self.stalled:
            faults += ("loop process stalled",)
        if not self.loop.alive():
            faults += ("loop process not running",)
        with self._ask_lock:
            unknown = sorted(self._unknown)
        if unknown:
            revs = ", ".join(map(str, unknown))
            faults += (
                f"deploy unknown: revision {revs} timed out; not yet known whether the loop applied it",
            )
        pset, rev = self._current
        digest = pset.hash
        return Status(
            self.device_id,
            self._state.name.lower(),
            rev,
            digest,
            faults,
            stats,
            self._t,
            self.owner(),
            self._last_stop,
        )

    # --- telemetry pump ----------------------------------------------------------------
    def _pump_loop(self) -> None:
        ring = self.loop.ring
        i_state, i_fault, i_t = INDEX["safety_state"], INDEX["fault"], INDEX["t"]
        i_late, i_body = INDEX["lateness"], INDEX["body"]
        next_t = time.monotonic()
        last_rows = next_t
        while not self._stop.is_set():
            next_t += self.batch_period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()
            start, rows = ring.drain(max_rows=4096)
            n = len(rows)
            if n == 0:
                # the loop writes a row every tick, running or not: none for stall_timeout
                # means a stuck tick; kill it (the daemon then exits, its supervisor restarts)
                if (
                    not self.stalled
                    and time.monotonic() - last_rows > self.stall_timeout
                    and self.loop.alive()
                ):
                    self.stalled = True
                    self.loop.kill()
                    self.publish_event(Event(self.device_id, "fault", "loop process stalled", self._t))
                continue
            last_rows = time.monotonic()
            recent = rows[-_STATS_WINDOW:]
            idx = (np.arange(len(recent)) + self._n_stats) % _STATS_WINDOW
            self._late[idx] = recent[:, i_late]
            self._body[idx] = recent[:, i_body]
            self._n_stats += len(recent)
            self._t = float(rows[-1, i_t])
            self._device_events()  # first: a device fault in these rows is worded from the ring
            self._events(rows[:, i_state], rows[:, i_fault], rows[:, i_t])
            trips = int(ring.header[WATCHDOG_TRIPS])
            if trips > self._watchdog_trips:  # the loop stopped itself: say so, and whose beats
                self._watchdog_trips = trips
                holder = self.owner() or "no host"
                timeout = self._current[0].safety.heartbeat_timeout
                self._last_stop = (
                    f"watchdog: no heartbeat for {timeout:g} s ({holder} held control) at t = {self._t:.3f} s"
                )
                self.publish_event(
                    Event(
                        self.device_id,
                        "watchdog",
                        f"no heartbeat for {timeout:g} s while running ({holder} held control): stopping",
                        self._t,
                    )
                )
            batch = TelemetryBatch.from_arrays(
                self.device_id, start, {name: rows[:, j] for j, name in enumerate(PUBLISHED)}
            )
            self.publish_telemetry(batch)
            self.batches += 1
            self.rows += n

    def _device_events(self) -> None:
        """Publish what the device told the loop since the last batch (the serial backend's
        ring: connect, device watchdog trips with the zeroing time on the device clock, re-arm,
        errors, stream lost and back) as events of kind ``device-<name>``; records the ring
        overwrote before this read are counted in one ``device-lost`` event."""
        events, self._dev_seq, lost = self.loop.device_events(self._dev_seq)
        for e in events:
            self.publish_event(Event(self.device_id, f"device-{e.name}", e.text, self._t))
            cause = fault_reason(e)
            if cause:  # the reason of the device fault it causes (in these rows or the next)
                self._cause = cause
        if lost:
            self.publish_event(
                Event(self.device_id, "device-lost", f"{lost} device events overwritten before read", self._t)
            )

    # --- what is asked of the loop process, off the pump ----------------------------------
    def _start_helper(self, attr: str, target: Callable[[], None], name: str) -> None:
        """Start the helper thread kept in ``attr`` unless it runs (hold _ask_lock: a helper
        decides to end under it, so a job added here is never left without one)."""
        helper: threading.Thread | None = getattr(self, attr)
        if helper is not None and helper.is_alive():
            return
        helper = threading.Thread(target=target, name=name, daemon=True)
        setattr(self, attr, helper)
        helper.start()

    def _ask_reason(self, kind: str, t: float, published: bool = False) -> None:
        """A device fault at device time ``t``: a helper thread asks the loop for the device's
        own words (the pump never waits on the loop's pipe); its event waits for them unless
        it was ``published`` already, worded from the device's event ring (then the answer only
        refines ``status.faults``)."""
        with self._ask_lock:
            self._reasons.append((kind, t, published))
            self._start_helper("_reason_thread", self._reason_worker, "hbox-device-reason")

    def _reason_worker(self) -> None:
        """Ask the loop why its device faulted (through the pipe, which a deploy may hold for
        up to ``deploy_timeout``): try for at most :data:`ASK_BOUND` s, then publish each waiting
        fault's event, with the reason if it came."""
        while True:
            with self._ask_lock:
                if not self._reasons:
                    self._reason_thread = None
                    return
            deadline = time.monotonic() + ASK_BOUND
            reason = ""
            while not self._stop.is_set() and self.loop.alive() and time.monotonic() < deadline:
                try:
                    reason = self.loop.device_fault_reason(timeout=1.0)
                    break
                except HapticBoxError:  # the pipe is busy (a deploy) or slow: ask again
                    continue
            with self._ask_lock:
                waiting, self._reasons = self._reasons, []
            if reason:
                self._device_reason = reason
            for kind, t, published in waiting:
                if not published:
                    detail = f"device: {reason}" if reason else "device"
                    self.publish_event(Event(self.device_id, kind, detail, t))

    def _unknown_deploy(self, pset: ParameterSet, revision: int) -> None:
        """The loop did not answer the deploy of ``pset`` as ``revision`` in time: it may still
        apply it. Until a helper thread settles it, ``status.faults`` says so."""
        with self._ask_lock:
            self._unknown[revision] = pset
            self._start_helper("_settle_thread", self._settle_deploys, "hbox-deploy-settle")

    def _settle_deploys(self) -> None:
        """Settle the deploys that timed out: once the loop answers a request sent after them
        (its pipe is served in order by one thread, so it is done with them), wait for two more
        ticks (an accepted set is swapped in at the next one) and read the revision in force from
        the loop's newest telemetry row. A timed-out set it shows is now the daemon's set in
        force (with an event); the others were refused by the loop."""
        ring = self.loop.ring
        i_rev = INDEX["revision"]
        while not self._stop.is_set():
            with self._ask_lock:
                asked = set(self._unknown)
                if not asked:
                    self._settle_thread = None
                    return
            if not self.loop.alive() or ring is None:
                with self._ask_lock:
                    self._settle_thread = None
                return  # status says the loop process is not running; nothing more to learn
            try:
                self.loop.stats(timeout=1.0)
            except HapticBoxError:
                continue  # still busy with them (or slow): ask again
            seq0 = ring.seq
            while ring.seq < seq0 + 2 and self.loop.alive() and not self._stop.wait(0.001):
                pass
            row = ring.latest(1)
            loop_rev = int(row[0, i_rev]) if len(row) and math.isfinite(row[0, i_rev]) else -1
            applied: tuple[ParameterSet, int] | None = None
            with self._deploy_lock:  # against a deploy swapping _current at the same time
                with self._ask_lock:
                    pset = self._unknown.get(loop_rev) if loop_rev in asked else None
                    for r in asked:
                        self._unknown.pop(r, None)
                    if not self._unknown and isinstance(self.loop, LoopProcess):
                        self.loop.deploy_unknown = False
                if pset is not None and loop_rev > self._current[1]:
                    self._current = applied = (pset, loop_rev)
                    if self.teleop is not None:
                        self.teleop.configure(pset)
            for r in sorted(asked):
                if applied is not None and r == applied[1]:
                    detail = (
                        f"revision {r} {applied[0].name} {applied[0].hash[:12]} applied by the loop "
                        f"after its deploy timed out"
                    )
                elif loop_rev > r and loop_rev not in asked:
                    # a later deploy was swapped in before the row was read: revision r may have
                    # been in force for a while, or never; the row cannot tell
                    detail = (
                        f"revision {r} (its deploy timed out) was superseded by revision {loop_rev} "
                        "before it could be settled"
                    )
                else:
                    detail = f"revision {r} (its deploy timed out) was not applied by the loop"
                self.publish_event(Event(self.device_id, "deploy", detail, self._t))

    def _stop_why(self, state: SafetyState, fault: Fault) -> str:
        """Why a running loop left RUNNING for ``state`` (Status.stopped, before its time); a
        STOP's sender is used once, whatever ended the run, so it never names a later stop."""
        who, self._stop_from = self._stop_from, ""
        if state is SafetyState.ESTOP:
            return "e-stop"
        if state is SafetyState.FAULT:
            return f"fault: {FAULT_TEXT.get(fault, fault.name.lower())}"
        return f"stop (from {who})" if who else "stop"

    def _events(self, states: np.ndarray, faults: np.ndarray, ts: np.ndarray) -> None:
        changes = np.flatnonzero(np.diff(np.concatenate([[float(self._state)], states])) != 0)
        for j in changes:
            state = SafetyState(int(states[j]))
            fault = Fault(int(faults[j])) if math.isfinite(faults[j]) else Fault.NONE
            if self._state is SafetyState.RUNNING and state is not SafetyState.RUNNING:
                self._last_stop = f"{self._stop_why(state, fault)} at t = {float(ts[j]):.3f} s"
            if state in (SafetyState.FAULT, SafetyState.ESTOP):
                kind = "estop" if state is SafetyState.ESTOP else "fault"
                detail = fault.name.lower()
                if fault is Fault.DEVICE:  # the device says why (its watchdog, a lost link, a
                    # line): from the device's event ring when it holds the cause (at once, whatever
                    # holds the loop's pipe), and asked off the pump in the device's own words
                    cause, self._cause = self._cause, ""
                    self._device_reason = cause
                    if cause:
                        self.publish_event(Event(self.device_id, kind, f"device: {cause}", float(ts[j])))
                    self._ask_reason(kind, float(ts[j]), published=bool(cause))
                else:
                    self.publish_event(Event(self.device_id, kind, detail, float(ts[j])))
            if state is SafetyState.IDLE:  # reset: a cause not followed by its fault is stale
                self._cause = ""
            self._state = state
            self._fault = fault
        if len(states):
            self._state = SafetyState(int(states[-1]))
            self._fault = Fault(int(faults[-1])) if math.isfinite(faults[-1]) else Fault.NONE
