"""``hbox teleop LEADER FOLLOWER``: couple two running targets for bilateral teleoperation.

The coupling runs target to target, inside their loops (``hbox/<id>/teleop/state``, see
docs/protocol.md "Teleoperation"); this command only prepares and supervises it:

1. reads both targets' sets and refuses the pair, naming both, when their loop rates
   differ, and both devices' figures (``hbox/<id>/device``) and refuses a pair whose
   figures make the coupling meaningless (:func:`check_devices`: a figure the coupling's
   equations need is missing, or the torque each side can apply does not fit the
   architecture; different counts/rev, time bases or N·m per volt are fine);
2. deploys to each its own set with ``controller.mode = teleop-<architecture>``,
   ``teleop.peer`` = the other one and ``teleop.role``, plus ``--set`` (both sides),
   ``--leader-set`` and ``--follower-set`` (one side);
3. starts the follower, then the leader, and feeds both watchdogs (as ``hbox start``);
4. watches both: a fault, an e-stop, a stop by someone else or a target gone on either
   side stops the other (an e-stop of either side e-stops the other: the targets do it
   themselves, and this command too), and it exits 1; Ctrl-C (or SIGTERM, SIGHUP) stops
   both and exits 130; ``--seconds`` stops both after that long and exits 0.

The signals' handler only notes the signal (a list append: no lock, nothing raised) and the
watch loop looks at the note every 0.1 s. A KeyboardInterrupt raised wherever the main thread
happens to be is lost when it lands in a garbage-collector or weakref callback (Python prints
"Exception ignored" and goes on): the coupling then ran on after Ctrl-C.
"""

from __future__ import annotations

import argparse
import math
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping
from types import FrameType

import zenoh
from hapticbox.common.errors import HapticBoxError, NetworkError, ParameterError
from hapticbox.common.messages import CommandKind, DeviceMessage, Event, Status
from hapticbox.common.netconfig import _reason
from hapticbox.common.params import TELEOP_MODE_PREFIX, ParameterSet, parse_assignments
from hapticbox.host.cli.connect import add_network_options, check_positive, network_config
from hapticbox.host.client import HostClient

ARCHITECTURES = ("position-position", "position-force")
#: no status from a running side for this long (s): it is gone
STATUS_SILENCE = 2.0
#: how long both sides may take to show "running", s
START_TIMEOUT = 3.0
#: the signals that stop both sides: Ctrl-C (exit 130), and a supervisor's or a closed
#: terminal's SIGTERM and SIGHUP (exit 0)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "teleop",
        help="couple two targets (leader, follower) for bilateral teleoperation over Zenoh",
        description="Deploy a teleoperation coupling to two running targets, start both and feed "
        "their watchdogs until Ctrl-C (or --seconds); either side faulting, e-stopping or going "
        "stops both. The coupling runs target to target, not through this host.",
    )
    p.add_argument("leader", metavar="LEADER", help="the leader target's id (the operator's side)")
    p.add_argument("follower", metavar="FOLLOWER", help="the follower target's id (the remote side)")
    p.add_argument(
        "--architecture",
        choices=ARCHITECTURES,
        default="position-position",
        help="position-position (virtual spring-damper) or position-force (default: %(default)s)",
    )
    for flag, who in (
        ("--set", "both sides"),
        ("--leader-set", "the leader"),
        ("--follower-set", "the follower"),
    ):
        p.add_argument(
            flag,
            dest=flag.lstrip("-").replace("-", "_"),
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help=f"a field of {who}' set, e.g. teleop.passivity=true (repeatable)",
        )
    p.add_argument("--seconds", type=float, help="run this long, then stop both (default: until Ctrl-C)")
    p.add_argument("--force", action="store_true", help="take the control leases over")
    add_network_options(p, target="none")
    p.set_defaults(func=run_teleop)


def coupled_sets(
    leader: str,
    follower: str,
    lead_set: ParameterSet,
    follow_set: ParameterSet,
    architecture: str,
    both: Mapping[str, object],
    lead_only: Mapping[str, object],
    follow_only: Mapping[str, object],
) -> tuple[ParameterSet, ParameterSet]:
    """The two sets to deploy (each target's own set with the coupling): ParameterError naming
    both targets when their loop rates differ, or a field that is wrong."""
    if architecture not in ARCHITECTURES:
        raise ParameterError([("--architecture", f"{architecture!r}: one of {', '.join(ARCHITECTURES)}")])
    out = []
    for me, peer, role, pset, own in (
        (leader, follower, "leader", lead_set, lead_only),
        (follower, leader, "follower", follow_set, follow_only),
    ):
        updates = {
            "controller.mode": TELEOP_MODE_PREFIX + architecture,
            "teleop.peer": peer,
            "teleop.role": role,
            **both,
            **own,
        }
        try:
            out.append(pset.with_values(updates))
        except ParameterError as e:
            raise ParameterError([(f"{me}: {f}", m) for f, m in e.errors]) from None
    a, b = out
    if a.loop.rate != b.loop.rate:
        raise ParameterError(
            [
                (
                    "loop.rate",
                    f"{leader} runs at {a.loop.rate:g} Hz and {follower} at {b.loop.rate:g} Hz: "
                    "a coupling needs the same loop rate on both targets",
                )
            ]
        )
    return a, b


#: how far the torque ranges may differ (relative) and still count as the same, 1
RANGE_TOLERANCE = 0.01


def torque_range(pset: ParameterSet, device: DeviceMessage) -> float:
    """The largest knob torque a side can apply, N·m: τ_max = min(safety.torque_limit,
    |K_τ|·V_max) with K_τ the device's N·m/V and V_max its reference range."""
    return min(pset.safety.torque_limit, abs(device.torque_per_volt) * device.reference_limit)


def check_devices(
    leader: str,
    follower: str,
    lead_set: ParameterSet,
    follow_set: ParameterSet,
    lead_dev: DeviceMessage,
    follow_dev: DeviceMessage,
) -> None:
    """ParameterError, naming both targets and the figure, when the two devices' figures make
    the coupling (the sets as they will be deployed) meaningless.

    The couplings work in knob units on both sides: θ in rad, ω in rad/s, τ in N·m
    (target/teleop/coupling.py). Each device turns those into its own counts and volts with
    its own figures, so figures that differ are fine as long as each side has them:

    * counts/rev N (θ = 2π·count/N): it may differ (positions cross in rad), but N = 0
      (unknown) leaves θ unknown in rad, and θ − θ_peer meaningless: refused;
    * N·m/V K_τ and the reference range ±V_max (τ = K_τ·V): they may differ, but K_τ = 0 (or
      not finite) or V_max = 0 leaves the side unable to apply a torque in N·m: refused;
    * the edge time base (Hz): the estimator's business; the coupling never sees it;
    * the torque range τ_max = min(safety.torque_limit, |K_τ|·V_max) (:func:`torque_range`):

      - position-position, τ_L = −K_c·x − …, τ_F = +K_c·x + … (x = θ_L − θ_F): the spring's
        two ends clip at τ_max,L and τ_max,F. With the same clip the spring stays lossless,
        ∮(τ_L·dθ_L + τ_F·dθ_F) = −∮sat(K_c·x)·dx = 0; with different ones the work per cycle
        is ∮(sat_F − sat_L)(K_c·x)·dθ_L, which need not be ≤ 0: the channel can generate
        energy. Refused unless |τ_max,L − τ_max,F| ≤ 1 % of the larger (set
        safety.torque_limit to the smaller on both);
      - position-force, τ_L = K_f·F_F: in a steady contact |F_F| reaches τ_max,F (the
        follower's PD pushes the wall with all it has), and a leader that clips below
        K_f·τ_max,F lets the operator push the remote wall harder than she feels. Refused
        unless τ_max,L ≥ K_f·τ_max,F (within 1 %);
    * the transducer gain K_t: position-force with ``teleop.force_source = "transducer"``
      feeds the follower's transducer torque K_t·V back, so a follower with K_t = 0 (no
      transducer) is refused (``force_source = "coupling"`` needs none); otherwise unused.
    """
    errors: list[tuple[str, str]] = []
    for t, dev in ((leader, lead_dev), (follower, follow_dev)):
        if not (dev.counts_per_rev > 0 and math.isfinite(dev.counts_per_rev)):
            errors.append(
                (
                    "device.counts_per_rev",
                    f"{t}'s device gives no counts per revolution ({dev.counts_per_rev:g}): its position "
                    f"is not known in rad, and coupling {leader} and {follower} compares positions in rad",
                )
            )
        if not (dev.torque_per_volt != 0 and math.isfinite(dev.torque_per_volt)):
            errors.append(
                (
                    "device.torque_per_volt",
                    f"{t}'s device gives no torque per volt ({dev.torque_per_volt:g} N·m/V): it cannot "
                    f"apply the coupling's torque in N·m (coupling {leader} and {follower})",
                )
            )
        if not dev.reference_limit > 0:
            errors.append(
                (
                    "device.reference_limit",
                    f"{t}'s device has no reference range (±{dev.reference_limit:g} V): it cannot apply "
                    f"the coupling's torque (coupling {leader} and {follower})",
                )
            )
    if errors:
        raise ParameterError(errors)
    r_l, r_f = torque_range(lead_set, lead_dev), torque_range(follow_set, follow_dev)
    ranges = (
        f"{leader} can apply ±{r_l:.3g} N·m and {follower} ±{r_f:.3g} N·m (the smaller of "
        "safety.torque_limit and the device's N·m/V × reference range)"
    )
    mode = lead_set.controller.mode
    if mode == TELEOP_MODE_PREFIX + "position-position":
        if abs(r_l - r_f) > RANGE_TOLERANCE * max(r_l, r_f):
            errors.append(
                (
                    "device.torque_range",
                    f"{ranges}: position-position's spring would clip at a different torque on each "
                    f"side and could generate energy; set safety.torque_limit={min(r_l, r_f):.3g} "
                    "on both (--set)",
                )
            )
    elif mode == TELEOP_MODE_PREFIX + "position-force":
        kf = lead_set.teleop.force_gain
        if r_l < (1.0 - RANGE_TOLERANCE) * kf * r_f:
            errors.append(
                (
                    "device.torque_range",
                    f"{ranges}: position-force's leader renders teleop.force_gain ({kf:g}) × "
                    f"{follower}'s contact torque, up to ±{kf * r_f:.3g} N·m, and would clip it; set "
                    f"{follower}'s safety.torque_limit={r_l / kf:.3g} (--follower-set) or a smaller "
                    "teleop.force_gain",
                )
            )
        if follow_set.teleop.force_source == "transducer" and not (
            follow_dev.transducer_gain != 0 and math.isfinite(follow_dev.transducer_gain)
        ):
            errors.append(
                (
                    "device.transducer_gain",
                    f"{follower}'s device has no transducer (K_t = {follow_dev.transducer_gain:g} N·m/V), "
                    f"and position-force feeds its measured interaction torque back to {leader}; "
                    "use teleop.force_source=coupling (--set)",
                )
            )
    if errors:
        raise ParameterError(errors)


def run_teleop(args: argparse.Namespace) -> int:
    check_positive("--seconds", args.seconds)
    leader, follower = args.leader, args.follower
    if leader == follower:
        raise ParameterError([("FOLLOWER", f"{follower!r} is the leader too: name two targets")])
    config = network_config(args)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        raise NetworkError(f"cannot open the zenoh session: {_reason(exc)}") from None
    identity = getattr(args, "identity", None) or ""
    host_id = identity.partition(":")[2] or None
    lc = HostClient(session, host_id=host_id, timeout=args.timeout)
    fc = HostClient(session, host_id=lc.host_id, timeout=args.timeout)
    try:
        return _run(args, lc, fc, leader, follower)
    finally:
        lc.close()
        fc.close()
        session.close()  # type: ignore[no-untyped-call]


def _run(args: argparse.Namespace, lc: HostClient, fc: HostClient, leader: str, follower: str) -> int:
    for t in (leader, follower):
        lc.resolve(t, timeout=min(args.timeout, 2.0))
    lead_set = ParameterSet.from_toml(lc.get_params(leader).toml)
    follow_set = ParameterSet.from_toml(fc.get_params(follower).toml)
    a, b = coupled_sets(
        leader,
        follower,
        lead_set,
        follow_set,
        args.architecture,
        parse_assignments(args.set),
        parse_assignments(args.leader_set),
        parse_assignments(args.follower_set),
    )
    check_devices(leader, follower, a, b, lc.get_device(leader), fc.get_device(follower))
    fc.deploy(follower, b.to_toml(), force=args.force)
    lc.deploy(leader, a.to_toml(), force=args.force)
    print(
        f"{leader} → {follower}: {args.architecture} deployed (revision hashes {a.hash[:12]}, {b.hash[:12]})"
    )
    notices: queue.SimpleQueue[tuple[str, str, object]] = queue.SimpleQueue()
    for c, t in ((lc, leader), (fc, follower)):
        _notify(c, t, notices)
    started: list[tuple[HostClient, str]] = []
    signals: list[int] = []  # the stop signals seen: the handler appends, the main thread reads
    restore = _note_signals(signals)
    rc = 1
    try:
        for c, t in ((fc, follower), (lc, leader)):
            if signals:
                break  # stopped while starting: stop what started
            c.command(t, CommandKind.START, force=args.force)
            started.append((c, t))
            c.start_heartbeat(t)
        if signals:
            rc = 0 if started else 1
        else:
            print(f"{leader}, {follower}: started; heartbeats every 0.1 s; Ctrl-C to stop both", flush=True)
            rc = _watch(lc, fc, leader, follower, notices, args.seconds, signals)
    except KeyboardInterrupt:  # Ctrl-C before the handler was set, or where another left it
        rc = 0 if started else 1
        signals.append(signal.SIGINT)
    finally:
        restore()
        for c, _ in started:
            c.stop_heartbeat()
        for c, t in started:
            try:
                if rc == 0:
                    c.command(t, CommandKind.STOP, check=False)
                    print(f"{t}: stopped")
                c.command(t, CommandKind.RELEASE, check=False)
            except HapticBoxError as e:
                print(f"{t}: error: could not stop: {e}", file=sys.stderr)
                rc = 1
    return 130 if signals and signals[0] == signal.SIGINT and rc == 0 else rc


def _note_signals(signals: list[int]) -> Callable[[], None]:
    """:data:`STOP_SIGNALS` appended to ``signals`` (and nothing else: no lock taken, nothing
    raised); the function returned puts the old handlers back. Main thread only (elsewhere
    nothing is set)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def on_signal(signum: int, frame: FrameType | None) -> None:
        signals.append(signum)  # see the module's docstring

    old = {sig: signal.signal(sig, on_signal) for sig in STOP_SIGNALS}

    def restore() -> None:
        for sig, handler in old.items():
            signal.signal(sig, handler)

    return restore


def _notify(c: HostClient, target: str, notices: queue.SimpleQueue[tuple[str, str, object]]) -> None:
    """``target``'s status, events and liveliness into ``notices``, tagged with its id."""

    def on_status(s: Status) -> None:
        notices.put((target, "status", s))

    def on_event(e: Event) -> None:
        notices.put((target, "event", e))

    def on_gone(_id: str) -> None:
        notices.put((target, "gone", None))

    c.subscribe_status(target, on_status)
    c.subscribe_events(target, on_event)
    c.watch_liveliness(target, on_gone)


def _watch(
    lc: HostClient,
    fc: HostClient,
    leader: str,
    follower: str,
    notices: queue.SimpleQueue[tuple[str, str, object]],
    seconds: float | None,
    signals: list[int],
) -> int:
    """Until ``seconds`` pass or a stop signal is noted in ``signals`` (0), or either side
    leaves the running state (1, both stopped)."""
    t0 = time.monotonic()
    end = None if seconds is None else t0 + seconds
    last = {leader: t0, follower: t0}
    state = {leader: "", follower: ""}
    running = {leader: False, follower: False}
    clients = {leader: lc, follower: fc}
    while True:
        if signals:
            return 0  # the caller stops both
        now = time.monotonic()
        if end is not None and now >= end and notices.empty():
            return 0
        for t in (leader, follower):
            if now - last[t] > STATUS_SILENCE:
                return _stop_other(clients, t, f"no status for {STATUS_SILENCE:g} s: the target is gone")
            if not running[t] and now - t0 > START_TIMEOUT:
                return _stop_other(clients, t, f"did not start within {START_TIMEOUT:g} s")
        try:
            t, kind, item = notices.get(timeout=0.1)
        except queue.Empty:
            continue
        if kind == "gone":
            return _stop_other(clients, t, "the target is gone (its liveliness token was withdrawn)")
        if isinstance(item, Event):
            if not item.detail.startswith(f"from {lc.host_id}"):
                print(f"{t}: event {item.kind}: {item.detail}", flush=True)
            continue
        if not isinstance(item, Status):
            continue
        last[t] = time.monotonic()
        if item.state != state[t]:
            faults = f" (faults: {', '.join(item.faults)})" if item.faults else ""
            print(f"{t}: {item.state}{faults}", flush=True)
            state[t] = item.state
        if item.state == "running":
            running[t] = True
        elif item.state in ("fault", "estop"):
            why = ", ".join(item.faults) or item.state
            return _stop_other(clients, t, f"in {item.state}: {why}", estop=item.state == "estop")
        elif running[t] and item.state in ("idle", "stopping"):
            return _stop_other(clients, t, "stopped, not by this command (another host, or its watchdog)")


def _stop_other(clients: dict[str, HostClient], t: str, why: str, *, estop: bool = False) -> int:
    """Say why ``t`` ended the run; stop (e-stop, if ``t`` e-stopped) the other side. 1."""
    print(f"{t}: error: {why}; stopping both", file=sys.stderr)
    for other, c in clients.items():
        if other == t:
            continue
        try:
            c.command(other, CommandKind.ESTOP if estop else CommandKind.STOP, check=False)
            print(f"{other}: {'e-stopped' if estop else 'stopped'}", file=sys.stderr)
        except HapticBoxError as e:
            print(f"{other}: error: could not stop: {e}", file=sys.stderr)
    return 1
