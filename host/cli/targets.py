"""``hbox list|status|params|deploy|set|start|stop|estop|reset``: drive targets over Zenoh."""

from __future__ import annotations

import argparse
import dataclasses
import json
import queue
import signal
import sys
import threading
import time
import tomllib
from collections.abc import Callable

from hapticbox.common.errors import HapticBoxError, ParameterError, RequestTimeoutError
from hapticbox.common.messages import CommandKind, Event, Status
from hapticbox.common.params import ParameterSet, parse_assignments
from hapticbox.host.cli.connect import add_network_options, check_positive, client, target_of
from hapticbox.host.client import HostClient


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "list",
        help="list the targets on the Zenoh network",
        description=(
            "List the ids of the targets whose liveliness tokens this host sees (exit 1 if none). "
            "A target whose token nobody answers for (no session answers its params query: a "
            "forged token, since without TLS anyone on the network can declare one), or for which "
            "two sessions answer, is still listed, with a warning on stderr saying it is suspect. "
            "Without TLS that is all a host can check: there is no identity; the fix is --tls."
        ),
    )
    add_network_options(p, target="none")
    _add_json(p, "a JSON array of target ids")
    p.set_defaults(func=run_list)

    p = sub.add_parser(
        "status",
        help="a target's state, parameter revision and loop statistics",
        description="Print one status of a target: safety state, the revision and hash of the set in "
        "force, active faults, who holds the control lease, and the loop's ticks, misses, lateness "
        "and body time.",
    )
    add_network_options(p)
    _add_json(p, "the status message as JSON (SI units: s)")
    p.set_defaults(func=run_status)

    p = sub.add_parser(
        "params",
        help="print the target's active parameter set as TOML (--describe: every field, offline)",
        description="Print the active parameter set of a target. With --describe, print every field "
        "a parameter set has, with its type, default, unit, rule and meaning (no target needed).",
    )
    add_network_options(p)
    p.add_argument(
        "--describe", action="store_true", help="list every field of a set (type, default, unit, rule)"
    )
    _add_json(p, "JSON: revision, hash, the TOML text and the set as a table (with --describe: the fields)")
    p.set_defaults(func=run_params)

    p = sub.add_parser(
        "deploy",
        help="validate a parameter set (TOML) and deploy it to a target",
        description="Validate FILE here (every field, with its rule), then send it; the target validates "
        "it again and switches at a tick boundary (bumpless), or refuses it and keeps its set. Takes "
        "the target's control lease (--force takes it over from another host).",
    )
    p.add_argument("file", metavar="FILE", help="parameter set, TOML")
    add_network_options(p, target="option")
    _add_force(p)
    p.set_defaults(func=run_deploy)

    p = sub.add_parser(
        "set",
        help="live tuning: change fields of the active set, e.g. environment.stiffness=2",
        description="Fetch the target's active set, replace the fields given, validate the whole set "
        "as a file is validated, and deploy it (see `hbox deploy`). `hbox params --describe` lists "
        "the fields.",
    )
    p.add_argument("assignments", nargs="+", metavar="KEY=VALUE")
    add_network_options(p, target="option")
    _add_force(p)
    p.set_defaults(func=run_set)

    p = sub.add_parser(
        "start",
        help="start rendering and keep the target's watchdog fed until Ctrl-C (or --seconds)",
        description="Send start, then heartbeats every 0.1 s while this command runs; on exit "
        "send stop (torque ramps to zero). With --detach, return at once: the target's "
        "watchdog will then stop it unless its set has safety.watchdog = false.",
    )
    add_network_options(p)
    p.add_argument("--seconds", type=float, help="run this long, then stop (default: until Ctrl-C)")
    p.add_argument("--detach", action="store_true", help="send start and return")
    _add_force(p)
    p.set_defaults(func=run_start)

    for name, text, more in (
        ("stop", "ramp the torque to zero and idle", "Takes the control lease."),
        (
            "estop",
            "e-stop: zero torque now, latched until reset",
            "Accepted from every host, always (no lease); the loop writes zero torque at its next tick.",
        ),
        (
            "reset",
            "clear a latched fault or e-stop (the target stays idle)",
            "The torque restarts from zero in idle; `hbox start` runs it again. Takes the control lease.",
        ),
    ):
        p = sub.add_parser(name, help=text, description=f"{text[0].upper()}{text[1:]}. {more}")
        add_network_options(p)
        if name != "estop":  # an e-stop is taken from any host, always: no lease to force
            _add_force(p)
        p.set_defaults(func=run_command, kind=CommandKind(name))


def _add_json(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--json", action="store_true", help=f"print {what}, for scripts")


def _print_json(value: object) -> None:
    print(json.dumps(value, indent=2, ensure_ascii=False, allow_nan=False))


def status_dict(s: Status) -> dict[str, object]:
    """A status as plain JSON values (the message's own field names; times in s)."""
    d = dataclasses.asdict(s)
    d["faults"] = list(s.faults)
    return d


def _add_force(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--force",
        action="store_true",
        help="take the target's control lease over from the host that holds it (an event says so)",
    )


def run_list(args: argparse.Namespace) -> int:
    with client(args) as c:
        found = c.list_targets(timeout=min(args.timeout, 2.0))
        suspect = c.suspects(found, timeout=min(args.timeout, 2.0))
    for target_id, why in suspect.items():
        print(f"hbox list: WARNING: {target_id} is suspect: {why}", file=sys.stderr)
    if getattr(args, "json", False):
        _print_json(list(found))
        return 0 if found else 1
    if not found:
        print("no target found on the zenoh network", file=sys.stderr)
        return 1
    print("\n".join(found))
    return 0


def format_status(s: Status) -> str:
    lp = s.loop
    faults = ", ".join(s.faults) or "none"
    stopped = f"  last stop: {s.stopped}\n" if s.stopped else ""
    return (
        f"{s.device_id}: {s.state}, revision {s.revision} ({s.param_hash[:12]}), faults: {faults}, "
        f"control: {s.owner or 'free'}\n"
        f"{stopped}"
        f"  loop: {lp.ticks} ticks, {lp.misses} misses (> T/2 late); lateness p50 "
        f"{lp.lateness_p50 * 1e6:.1f} µs, p99 {lp.lateness_p99 * 1e6:.1f} µs, max "
        f"{lp.lateness_max * 1e6:.1f} µs; body p50 {lp.body_p50 * 1e6:.1f} µs, max "
        f"{lp.body_max * 1e6:.1f} µs"
    )


def _one_status(c: HostClient, target: str, timeout: float) -> Status:
    got: list[Status] = []
    done = threading.Event()

    def on(s: Status) -> None:
        got.append(s)
        done.set()

    # who the target is first: the one session that answers its queries (two raise
    # TargetIdentityError); a status from any other session is then never shown
    c.get_params(target, timeout=timeout)
    sub = c.subscribe_status(target, on)
    try:
        deadline = time.monotonic() + timeout
        while not done.wait(min(0.05, max(deadline - time.monotonic(), 0.0))):
            sub.raise_identity_error()  # an impostor publishes for this id: say so, show nothing
            if time.monotonic() >= deadline:
                raise RequestTimeoutError(f"no status from {target!r} within {timeout:g} s")
    finally:
        sub.close()
    return got[0]


def run_status(args: argparse.Namespace) -> int:
    with client(args) as c:
        target = target_of(c, args)
        s = _one_status(c, target, args.timeout)
    if args.json:
        _print_json(status_dict(s))
    else:
        print(format_status(s))
    return 0


def describe_fields(as_json: bool) -> str:
    """``hbox params --describe``: every field of a parameter set, as text or JSON."""
    from hapticbox.common.params import fields_info

    rows = fields_info()
    if as_json:
        return json.dumps([dataclasses.asdict(f) for f in rows], indent=2, ensure_ascii=False)
    out: list[str] = ["# every field of a parameter set: path (type) = default unit: rule. meaning (source)"]
    section = ""
    for f in rows:
        top = f.path.split(".")[0] if "." in f.path else ""
        if top != section:
            section = top
            out.append(f"[{section}]")
        unit = f" {f.unit}" if f.unit and f.unit != "1" else ""
        line = f"  {f.path} ({f.kind}) = {f.default}{unit}"
        if f.rule:
            line += f": {f.rule}"
        if f.meaning:
            line += f". {f.meaning}"
        if f.source:
            line += f" (source: {f.source})"
        out.append(line)
    return "\n".join(out)


def run_params(args: argparse.Namespace) -> int:
    if args.describe:  # offline: what any set may hold, no target asked
        print(describe_fields(args.json))
        return 0
    with client(args) as c:
        msg = c.get_params(target_of(c, args))
    if args.json:
        _print_json(
            {"revision": msg.revision, "hash": msg.hash, "toml": msg.toml, "params": tomllib.loads(msg.toml)}
        )
        return 0
    print(f"# revision {msg.revision}, hash {msg.hash}")
    print(msg.toml, end="" if msg.toml.endswith("\n") else "\n")
    return 0


def _deploy(args: argparse.Namespace, pset: ParameterSet) -> int:
    with client(args) as c:
        target = target_of(c, args)
        reply = c.deploy(target, pset.to_toml(), force=args.force)
    print(f"{target}: deployed revision {reply.revision} ({pset.hash[:12]})")
    return 0


def run_deploy(args: argparse.Namespace) -> int:
    return _deploy(args, ParameterSet.load(args.file))  # validated here first, and again there


def run_set(args: argparse.Namespace) -> int:
    updates = parse_assignments(args.assignments)
    with client(args) as c:
        target = target_of(c, args)
        pset, reply = c.set_fields(target, updates, force=args.force)
    changed = ", ".join(f"{k}={pset.get(k)!r}" for k in updates)
    print(f"{target}: revision {reply.revision}: {changed}")
    return 0


def run_command(args: argparse.Namespace) -> int:
    with client(args) as c:
        target = target_of(c, args)
        reply = c.command(target, args.kind, force=getattr(args, "force", False))
    print(f"{target}: {reply.message or args.kind.value}")
    return 0


#: no status from a running target for this long (s): it is gone (hung, or the network is)
STATUS_SILENCE = 2.0
#: how long a start may take to show in the target's status, s
START_TIMEOUT = 3.0


def run_start(args: argparse.Namespace) -> int:
    """Start, feed the watchdog, and watch: every change of the target's state and every event is
    printed; the command ends non-zero as soon as the target faults, e-stops, stops for another
    reason (another host, its watchdog) or is gone (token withdrawn, no status for
    :data:`STATUS_SILENCE` s)."""
    check_positive("--seconds", args.seconds)  # None: until Ctrl-C
    if args.detach and args.seconds is not None:
        raise ParameterError(
            [("--seconds", "cannot be used with --detach (start returns at once and sends no stop)")]
        )
    with client(args) as c:
        target = target_of(c, args)
        if args.detach:
            c.command(target, CommandKind.START, force=args.force)
            print(f"{target}: started (detached: its watchdog stops it unless disabled)")
            return 0
        notices: queue.SimpleQueue[tuple[str, object]] = queue.SimpleQueue()
        c.subscribe_status(target, lambda s: notices.put(("status", s)))
        c.subscribe_events(target, lambda e: notices.put(("event", e)))
        c.watch_liveliness(target, lambda _id: notices.put(("gone", None)))
        rc = 1
        started = False
        ctrl_c = False
        signalled: list[int] = []
        restore = _note_signals(signalled)  # SIGINT, SIGTERM, SIGHUP: stop, release
        try:
            rc = _ready_to_start(target, notices, signalled)
            if rc == 0 and not signalled:
                c.command(target, CommandKind.START, force=args.force)  # refused: raises, rc stays 1
                started = True
                c.start_heartbeat(target)
                print(f"{target}: start sent; heartbeats every 0.1 s; Ctrl-C to stop", flush=True)
                rc = 1
                rc = _watch(c, target, notices, args.seconds, signalled)
            if signalled:
                rc = 0 if started else 1
                # Ctrl-C itself, not SIGTERM/SIGHUP (a supervisor's clean stop)
                ctrl_c = signalled[0] == signal.SIGINT
        finally:
            restore()
            c.stop_heartbeat()
            if started:
                rc = _stop_and_release(c, target, rc)
    return 130 if ctrl_c and rc == 0 else rc  # Ctrl-C: 130 once stopped, as every hbox command


def _note_signals(signalled: list[int]) -> Callable[[], None]:
    """SIGINT, SIGTERM and SIGHUP are noted in ``signalled`` (a list append: no lock taken and
    nothing raised, so a signal cannot deadlock on a lock its own thread holds or be lost in a
    gc callback as a KeyboardInterrupt can); the waits of ``hbox start`` poll the list at least
    every 0.1 s. The function returned puts the old handlers back. Main thread only."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def note(signum: int, _frame: object) -> None:
        signalled.append(signum)

    old = {sig: signal.signal(sig, note) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}

    def restore() -> None:
        for sig, handler in old.items():
            signal.signal(sig, handler)

    return restore


def _stop_on_signals(signalled: list[int] | None = None) -> Callable[[], None]:
    """SIGTERM and SIGHUP raise KeyboardInterrupt (a closed terminal or `timeout` stops the motor
    as Ctrl-C does), noting the signal in ``signalled``; the function returned puts the old
    handlers back. Main thread only."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def interrupt(signum: int, _frame: object) -> None:
        if signalled is not None:
            signalled.append(signum)
        raise KeyboardInterrupt

    old = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGTERM, signal.SIGHUP)}

    def restore() -> None:
        for sig, handler in old.items():
            signal.signal(sig, handler)

    return restore


def _stop_and_release(c: HostClient, target: str, rc: int) -> int:
    """Stop (when this command ended well) and release the lease; a refused stop is an error."""
    try:
        if rc == 0:
            reply = c.command(target, CommandKind.STOP, check=False)
            if not reply.ok:
                return _fail(target, f"stop refused: {reply.message}")
            beats = f"{c.heartbeats_sent} heartbeats, {c.heartbeat_failures} failed"
            print(f"{target}: stopped ({beats})")
        c.command(target, CommandKind.RELEASE, check=False)  # the next host need not wait
    except HapticBoxError as e:  # the target may be gone: nothing to stop
        return _fail(target, f"could not stop: {e}")
    return rc


def _fail(target: str, why: str) -> int:
    print(f"{target}: error: {why}", file=sys.stderr)
    return 1


def _ready_to_start(
    target: str, notices: queue.SimpleQueue[tuple[str, object]], signalled: list[int] | None = None
) -> int:
    """Wait for the target's status: 0 once a start can take (idle or running; a stop still
    ramping down is waited for), 1 (said why) if it is in fault or e-stop, or silent; 1 at once
    when a signal was noted in ``signalled``."""
    deadline = time.monotonic() + STATUS_SILENCE
    said = ""
    while True:
        if signalled:
            return 1
        left = deadline - time.monotonic()
        if left <= 0.0:
            return _fail(target, f"no status for {STATUS_SILENCE:g} s: the target is gone")
        try:
            kind, item = notices.get(timeout=min(0.1, left))
        except queue.Empty:
            continue
        if kind == "gone":
            print(
                f"{target}: error: the target is gone (its liveliness token was withdrawn)", file=sys.stderr
            )
            return 1
        if not isinstance(item, Status):
            continue
        deadline = time.monotonic() + STATUS_SILENCE
        if item.state in ("idle", "running"):
            return 0
        if item.state in ("fault", "estop"):
            why = ", ".join(item.faults) or item.state
            print(
                f"{target}: error: the target is in {item.state}: {why}; `hbox reset` clears it",
                file=sys.stderr,
            )
            return 1
        if item.state != said:  # stopping: a start would be dropped; wait for idle
            print(f"{target}: {item.state}: waiting for idle before starting", flush=True)
            said = item.state


def _watch(
    c: HostClient,
    target: str,
    notices: queue.SimpleQueue[tuple[str, object]],
    seconds: float | None,
    signalled: list[int] | None = None,
) -> int:
    """Until ``seconds`` pass or a signal is noted in ``signalled`` (0), or the target leaves the
    running state (1), printing changes."""
    t0 = time.monotonic()
    end = None if seconds is None else t0 + seconds
    last_status = t0
    state = ""  # as last printed
    running = False
    own = f"from {c.host_id}"
    while True:
        if signalled:
            return 0
        now = time.monotonic()
        if end is not None and now >= end and notices.empty():  # what came last is read first
            return 0
        if now - last_status > STATUS_SILENCE:
            return _fail(target, f"no status for {STATUS_SILENCE:g} s: the target is gone")
        if not running and now - t0 > START_TIMEOUT:
            return _fail(target, f"did not start within {START_TIMEOUT:g} s (state {state or 'unknown'})")
        wait = 0.1 if end is None else max(0.0, min(0.1, end - now))
        try:
            kind, item = notices.get(timeout=wait)
        except queue.Empty:
            continue
        if kind == "gone":
            print(
                f"{target}: error: the target is gone (its liveliness token was withdrawn)", file=sys.stderr
            )
            return 1
        if isinstance(item, Event):
            if item.detail != own:  # this command's own start and stop go unsaid
                print(f"{target}: event {item.kind}: {item.detail}", flush=True)
            continue
        if not isinstance(item, Status):
            continue
        last_status = time.monotonic()
        if running and item.owner and item.owner != c.host_id:
            return _fail(target, f"{item.owner} took the control lease over: this command no longer has it")
        if item.state != state:
            faults = f" (faults: {', '.join(item.faults)})" if item.faults else ""
            print(f"{target}: {item.state}{faults}", flush=True)
            state = item.state
        if state == "running":
            running = True
        elif state in ("fault", "estop"):
            why = ", ".join(item.faults) or state
            print(
                f"{target}: error: the target is in {state}: {why}; `hbox reset` clears it", file=sys.stderr
            )
            return 1
        elif running and state in ("idle", "stopping"):
            print(
                f"{target}: error: stopped, not by this command (another host, or the target's "
                f"watchdog: {c.heartbeat_failures} of {c.heartbeats_sent} heartbeats failed)",
                file=sys.stderr,
            )
            return 1
