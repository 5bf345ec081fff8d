"""``hbox check`` against a running target, over Zenoh only (no target code in the host).

Order: the target must be idle (not running, not faulted); its active set is fetched.
Each excitation step (:mod:`~hapticbox.host.check.plan`) is a deploy of the active set with
the step's table, START (with heartbeats), the table played on the target (telemetry
recorded until its table time has passed the last row), STOP, and a wait for IDLE. The
active set is deployed back at the end, whatever happened; on Ctrl-C a STOP (zero torque)
goes first. Then the interactive line steps (e-stop, amplifier fault) watch the telemetry
for the line's fault code while the operator presses, and RESET afterwards. On a device with a
watchdog of its own the drill comes last among the plays: a zero-torque table runs, the
``drill`` command makes the target withhold its commands, the device's watchdog trips (its
event gives the zeroing time on the device clock), and STOP and RESET re-arm it. The loop
timing is read from what was recorded. Every wait is bounded and
waits on telemetry, never on a fixed sleep.
"""

from __future__ import annotations

import functools
import math
import re
import select
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from hapticbox.common.errors import CommandRefusedError, HapticBoxError, RequestTimeoutError
from hapticbox.common.messages import CommandKind, DeviceMessage, Event, Status, TelemetryBatch
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import Fault, SafetyState
from hapticbox.host.check import analysis, plan
from hapticbox.host.check.analysis import FAIL, PASS, SKIP, Device, Result, Take
from hapticbox.host.client import HostClient
from hapticbox.host.excitation import stop_playing

Progress = Callable[[str], object]
#: channels the analysis reads
CHANNELS = ("seq", "t", "count", "position", "velocity", "tau_out", "tau_meas_raw", "safety_state", "fault")
_KEEP = (*CHANNELS, "lateness", "revision")
#: s added to the drill's own time (the watchdog and the periods withheld) for a loaded machine
DRILL_SLACK = 10.0


class Prompter:
    """The operator's side of an interactive step: a message, and Enter within a timeout."""

    def say(self, text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    def enter(self, timeout: float, done: threading.Event) -> bool:
        """True if the operator pressed Enter within ``timeout`` s (returns early once ``done``)."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0 and not done.is_set():
            try:
                ready, _, _ = select.select([sys.stdin], [], [], min(left, 0.1))
            except (OSError, ValueError):  # no terminal: nothing to read
                done.wait(min(left, 0.1))
                continue
            if ready:
                sys.stdin.readline()
                return True
        return False


class _Telemetry:
    """Every telemetry sample of the check, kept per channel; waits on a condition."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._cols: dict[str, list[np.ndarray]] = {k: [] for k in _KEEP}
        self.n = 0
        self.last: dict[str, float] = {}
        self.events: list[Event] = []
        self.status: Status | None = None

    def on_batch(self, b: TelemetryBatch) -> None:
        if not b.n:
            return
        with self._cond:
            for k in _KEEP:
                self._cols[k].append(np.array(b.channels[k], dtype=float))
            self.n += b.n
            self.last = {k: float(b.channels[k][-1]) for k in _KEEP}
            self._cond.notify_all()

    def on_event(self, e: Event) -> None:
        with self._cond:
            self.events.append(e)
            self._cond.notify_all()

    def on_status(self, s: Status) -> None:
        with self._cond:
            self.status = s
            self._cond.notify_all()

    def wait(self, pred: Callable[[], bool], timeout: float, what: str) -> None:
        with self._cond:
            if not self._cond.wait_for(pred, timeout):
                raise RequestTimeoutError(f"hbox check: {what}: not within {timeout:g} s")

    def columns(self) -> dict[str, np.ndarray]:
        with self._cond:
            return {k: np.concatenate(v) if v else np.empty(0) for k, v in self._cols.items()}

    def idle_since(self, seq: float) -> bool:
        """Whether the latest sample is newer than ``seq`` and IDLE."""
        return self.since(seq, lambda s: s["safety_state"] == SafetyState.IDLE)

    def since(self, seq: float, pred: Callable[[dict[str, float]], bool]) -> bool:
        """Whether the latest sample is newer than ``seq`` and satisfies ``pred`` (under the lock)."""
        return bool(self.last) and self.last["seq"] > seq and pred(self.last)


@dataclass
class Report:
    """What one check found."""

    target: str
    device: str
    results: list[Result] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return any(r.result == FAIL for r in self.results)

    def to_dict(self) -> dict[str, object]:
        return {
            "target": self.target,
            "device": self.device,
            "passed": not self.failed,
            "steps": [r.to_dict() for r in self.results],
        }


def _setting(active: ParameterSet, name: str) -> float | None:
    v = active.device.settings.get(name, 0.0)
    return float(v) if isinstance(v, int | float) and v else None


def _extra(msg: DeviceMessage | None, key: str) -> float | None:
    v = dict(msg.extra).get(key) if msg is not None else None
    try:
        return float(v) if v is not None else None
    except ValueError:
        return None


def _device(active: ParameterSet, msg: DeviceMessage | None = None) -> Device:
    """What the check knows of the device: the set's figures, and what the device says of itself
    (``msg``, the ``hbox/<id>/device`` queryable) where the target answered."""
    name = active.device.name
    if name == "sim":
        plant = active.sim.plant
        cpr: float | None = plant.encoder_counts * plant.gear_ratio
        tpv = None
    else:
        cpr = _setting(active, "counts_per_rev")
        tpv = _setting(active, "torque_per_volt")
    return Device(
        name,
        cpr,
        device_counts_per_rev=(msg.counts_per_rev or None) if msg is not None else None,
        torque_per_volt=(msg.torque_per_volt or None) if msg is not None else None,
        set_torque_per_volt=tpv,
        timebase_hz=(msg.timebase_hz or None) if msg is not None else None,
        watchdog_ms=_extra(msg, "watchdog_ms") or _setting(active, "watchdog_ms"),
        last_watchdog_ms=_extra(msg, "last_watchdog_zeroed_ms"),
    )


class Check:
    """One ``hbox check`` of ``target`` through ``client`` (see the module docstring).

    ``interactive``: ask the operator to press the e-stop and fault lines (else skipped);
    ``transducer``: the device has one (the held-knob step runs); ``press_timeout``: s;
    ``timing_seconds``: the loop-timing row covers at least this many seconds of ticks, and
    fails above ``max_miss_fraction`` of them missed.
    """

    def __init__(
        self,
        client: HostClient,
        target: str,
        *,
        interactive: bool = True,
        transducer: bool = True,
        press_timeout: float = 20.0,
        timing_seconds: float = 3.0,
        max_miss_fraction: float = analysis.MAX_MISS_FRACTION,
        progress: Progress | None = None,
        prompter: Prompter | None = None,
    ) -> None:
        self.client = client
        self.target = target
        self.interactive = interactive
        self.with_transducer = transducer
        self.press_timeout = press_timeout
        self.timing_seconds = timing_seconds
        self.max_miss_fraction = max_miss_fraction
        self.say = progress or (lambda _m: None)
        self.prompter = prompter or Prompter()
        self.tel = _Telemetry()
        self.active: ParameterSet | None = None
        self.active_toml = ""
        self._running = False

    # --- the whole check ------------------------------------------------------------------
    def run(self) -> Report:
        c, tid = self.client, self.target
        msg = c.get_params(tid)
        self.active_toml = msg.toml
        active = self.active = ParameterSet.from_toml(msg.toml)
        try:  # what the device says of itself (counts/rev, N·m/V, its watchdog)
            described: DeviceMessage | None = c.get_device(tid)
        except HapticBoxError as e:
            self.say(f"check: the target did not say what its device is ({e}): the set's figures only")
            described = None
        device = _device(active, described)
        period = 1.0 / active.loop.rate
        subs = [
            c.subscribe_telemetry(tid, self.tel.on_batch),
            c.subscribe_events(tid, self.tel.on_event),
            c.subscribe_status(tid, self.tel.on_status),
        ]
        try:
            self.tel.wait(
                lambda: self.tel.n > 0 and self.tel.status is not None, 10.0, "telemetry and status"
            )
            self._idle_or_refuse()
            takes: dict[str, Take] = {}
            try:
                plays = [plan.direction(active)]
                if self.with_transducer and (device.backend == "sim" or self.interactive):
                    plays.append(plan.transducer(active))
                for p in plays:
                    takes[p.step] = self._play(p, active, period, device)
                drill = None if device.backend == "sim" else self._drill(active, device, period)
            except BaseException:
                self._stop_now()
                raise
            finally:
                self._restore()
            report = Report(tid, device.backend)
            rest = takes["direction"]
            found = analysis.held(takes.get("transducer"), rest)
            d = analysis.direction(rest, found, device)
            report.results.append(d)
            report.results.append(analysis.counts_per_rev(rest, device))
            if not self.with_transducer:
                why = "skipped (--no-transducer): the device has none"
            elif "transducer" not in takes:
                why = "skipped (--no-interactive): the step needs a hand holding the knob"
            else:
                why = ""
            report.results.append(
                analysis.transducer(takes.get("transducer"), found, rest, d.result == PASS, why)
            )
            report.results.append(
                self._line("e-stop line", Fault.ESTOP_LINE, "press the e-stop", "release it")
            )
            report.results.append(
                self._line(
                    "amp-fault line",
                    Fault.DEVICE,
                    "assert the amplifier's fault line (e.g. its inhibit input)",
                    "release it",
                )
            )
            report.results.append(self._watchdog(device, period, drill))
            n_timing = math.ceil(self.timing_seconds / period)
            self.say(f"check: loop timing over at least {self.timing_seconds:g} s of ticks")
            self.tel.wait(
                lambda: self.tel.n >= n_timing, self.timing_seconds + 10.0, "telemetry for the timing"
            )
            cols = self.tel.columns()
            faults = sorted({f for t in takes.values() for f in t.faults()})
            report.results.append(analysis.timing(cols["lateness"], faults, period, self.max_miss_fraction))
            return report
        finally:
            for s in subs:
                s.close()

    # --- the steps ----------------------------------------------------------------------------
    def _idle_or_refuse(self) -> None:
        status = self.tel.status
        if status is None or status.state == "idle":
            return
        hint = "hbox stop" if status.state in ("running", "stopping") else "hbox reset"
        why = f" ({'; '.join(status.faults)})" if status.faults else ""
        raise CommandRefusedError(
            f"hbox check: target {self.target!r} is {status.state}{why}: the check starts from idle "
            f"({hint} first)"
        )

    def _play(self, p: plan.Play, active: ParameterSet, period: float, device: Device) -> Take:
        c, tid, tel = self.client, self.target, self.tel
        hand = "keep your hand off the knob" if p.hand == "off" else "hold the knob firmly"
        if p.hand == "on" and device.backend != "sim":
            self.prompter.say(f"check: {p.step}: {hand}, then press Enter (within {self.press_timeout:g} s)")
            if not self.prompter.enter(self.press_timeout, threading.Event()):
                raise CommandRefusedError("hbox check: nobody confirmed holding the knob")
        self.say(
            f"check: {p.step}: {p.duration:.2f} s, pulses ≤ {p.longest_pulse():.2f} s of "
            f"±{plan.pulse_torque(active):.3g} N·m ({hand})"
        )
        reply = c.deploy(tid, plan.step_set(active, p).to_toml())
        rev = float(reply.revision or 0)
        tel.wait(lambda: tel.last.get("revision") == rev, 10.0, f"revision {rev:g} in force")
        mark = tel.last["seq"]
        self._running = True
        c.command(tid, CommandKind.START)
        c.start_heartbeat(tid)
        n_rows = math.ceil((p.duration + 0.05) / period)
        first: list[float] = []

        def done() -> bool:
            if not first:
                cols = tel.columns()
                run = np.flatnonzero((cols["seq"] > mark) & (cols["safety_state"] == SafetyState.RUNNING))
                if run.size:
                    first.append(float(cols["seq"][run[0]]))
                elif tel.since(mark, lambda s: s["safety_state"] in (SafetyState.FAULT, SafetyState.ESTOP)):
                    first.append(math.nan)
                    return True
                else:
                    return False
            return not math.isfinite(first[0]) or tel.last["seq"] >= first[0] + n_rows

        tel.wait(done, p.duration + 15.0, f"the {p.step} table played")
        self._stop_now()
        stop_mark = tel.last["seq"]
        tel.wait(
            lambda: tel.since(
                stop_mark,
                lambda s: (
                    s["safety_state"] != SafetyState.STOPPING and s["safety_state"] != SafetyState.RUNNING
                ),
            ),
            10.0,
            "the target stopped",
        )
        if tel.last["safety_state"] == SafetyState.FAULT:
            c.command(tid, CommandKind.RESET, check=False)
        cols = tel.columns()
        seq0 = first[0] if math.isfinite(first[0]) else mark + 1
        sel = (cols["seq"] >= seq0) & (cols["seq"] < seq0 + n_rows) & (cols["revision"] == rev)
        chans = {k: cols[k][sel] for k in CHANNELS}
        return Take(p, chans, (chans["seq"] - seq0) * period, period)

    def _stop_now(self) -> None:
        """STOP (the torque ramps to zero) and no more heartbeats; never raises."""
        if not self._running:
            return
        self._running = False
        stop_playing(self.client, self.target, self.say, "check")

    def _restore(self) -> None:
        """Deploy the set that was active before the check."""
        if not self.active_toml:
            return
        try:
            self.client.deploy(self.target, self.active_toml)
            self.say("check: the previous parameter set is deployed again")
        except Exception as e:
            self.say(f"check: could not deploy the previous set back ({e}): `hbox deploy` it by hand")

    def _line(self, name: str, code: Fault, press: str, release: str) -> Result:
        expected = f"the loop sees it (fault code {code.name.lower()}) and a reset clears it"
        if not self.interactive:
            return Result(name, SKIP, "—", f"skipped (--no-interactive): {expected}")
        c, tid, tel = self.client, self.target, self.tel
        mark = tel.last["seq"]
        seen = threading.Event()

        def hit(s: dict[str, float]) -> bool:
            return s["fault"] == code and s["safety_state"] in (SafetyState.FAULT, SafetyState.ESTOP)

        def watch() -> None:
            try:
                tel.wait(lambda: tel.since(mark, hit), self.press_timeout, name)
                seen.set()
            except RequestTimeoutError:
                pass

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        self.prompter.say(f"check: {name}: {press} within {self.press_timeout:g} s (Enter: skip this step)")
        skipped = self.prompter.enter(self.press_timeout, seen)
        watcher.join(self.press_timeout + 1.0)
        if not seen.is_set():
            if skipped:
                return Result(name, SKIP, "—", f"skipped by the operator: {expected}")
            return Result(
                name, FAIL, "not seen", f"{expected}; nothing reached the loop in {self.press_timeout:g} s"
            )
        t_seen = tel.last["t"]
        self.prompter.say(f"check: {name}: seen by the loop; {release}: the check resets the target")
        deadline = time.monotonic() + self.press_timeout
        while time.monotonic() < deadline:
            c.command(tid, CommandKind.RESET, check=False)
            reset_mark = tel.last["seq"]
            try:
                tel.wait(functools.partial(tel.idle_since, reset_mark), 1.0, "idle")
                return Result(name, PASS, f"seen at t = {t_seen:.3f} s (device clock), reset", expected)
            except RequestTimeoutError:
                continue
        return Result(
            name, FAIL, f"seen at t = {t_seen:.3f} s", f"{expected}; still latched after {release!r}"
        )

    def _watchdog(self, device: Device, period: float, drill: analysis.Drill | None) -> Result:
        """The device-watchdog row: the drill's trip, else a trip seen during the check (its
        event), else the device's last one (see :func:`~hapticbox.host.check.analysis.watchdog`)."""
        seen = None
        for e in self.tel.events:
            ms = analysis.watchdog_event(e.detail)
            if ms is not None:
                seen = ms
        return analysis.watchdog(device, seen, period, drill)

    def _drill(self, active: ParameterSet, device: Device, period: float) -> analysis.Drill:
        """The device-watchdog drill: the drill's zero table running (hand off the knob), the
        ``drill`` command makes the target withhold its commands; the trip's event gives the
        zeroing time on the device clock. Then STOP, RESET until idle (which re-arms the
        device) and the device's re-arm event; every wait bounded."""
        c, tid, tel = self.client, self.target, self.tel
        p = plan.drill(active)
        wd = (device.watchdog_ms or 3e3 * period) / 1e3
        self.say(
            f"check: device watchdog: zero torque, then the target stops commanding the device; its "
            f"watchdog ({wd * 1e3:g} ms) must zero the outputs (keep your hand off the knob)"
        )
        reply = c.deploy(tid, plan.step_set(active, p).to_toml())
        rev = float(reply.revision or 0)
        tel.wait(lambda: tel.last.get("revision") == rev, 10.0, f"revision {rev:g} in force")
        mark = tel.last["seq"]
        if tel.last["safety_state"] == SafetyState.FAULT:  # e.g. a loaded host tripped it idling
            self._reset_until_idle()
            mark = tel.last["seq"]
        self._running = True
        c.command(tid, CommandKind.START)
        c.start_heartbeat(tid)
        settled = (SafetyState.RUNNING, SafetyState.FAULT, SafetyState.ESTOP)
        tel.wait(lambda: tel.since(mark, lambda s: s["safety_state"] in settled), 15.0, "the drill running")
        if tel.last["safety_state"] != SafetyState.RUNNING:
            self._end_drill()
            return analysis.Drill(refused="the target faulted before the drill began")
        # the trip counted is one reported after the drill was sent: a trip before it had faulted
        # the loop (the drill is refused outside RUNNING); the count is taken before sending,
        # since a short watchdog (3 periods) can trip, and its event arrive, before the reply
        n_events = len(tel.events)
        answer = c.command(tid, CommandKind.DRILL, check=False)
        if not answer.ok:
            self._end_drill()
            return analysis.Drill(refused=answer.message)
        m = re.search(r"withheld for ([0-9]+) periods", answer.message)
        periods = int(m.group(1)) if m else 0
        bound = wd + periods * period + DRILL_SLACK

        def tripped() -> bool:
            return any(analysis.watchdog_event(e.detail) is not None for e in tel.events[n_events:])

        seen: float | None = None
        try:
            tel.wait(tripped, bound, "the device watchdog's trip")
            seen = next(
                ms for e in tel.events[n_events:] if (ms := analysis.watchdog_event(e.detail)) is not None
            )
        except RequestTimeoutError:
            pass
        self._end_drill()
        return analysis.Drill(periods=periods, seen_ms=seen, waited=bound)

    def _reset_until_idle(self) -> None:
        """RESET until the target is idle (at most :data:`DRILL_SLACK` s)."""
        c, tid, tel = self.client, self.target, self.tel
        deadline = time.monotonic() + DRILL_SLACK
        while True:
            c.command(tid, CommandKind.RESET, check=False)
            reset_mark = tel.last["seq"]
            try:
                tel.wait(functools.partial(tel.idle_since, reset_mark), 1.0, "idle after a reset")
                return
            except RequestTimeoutError:
                if time.monotonic() > deadline:
                    raise

    def _end_drill(self) -> None:
        """STOP, wait until the loop left RUNNING, RESET until idle (a device fault's reset
        re-arms the device), and wait for the re-arm's event when there was a fault."""
        tel = self.tel
        self._stop_now()
        mark = tel.last["seq"]
        moving = (SafetyState.RUNNING, SafetyState.STOPPING)
        tel.wait(
            lambda: tel.since(mark, lambda s: s["safety_state"] not in moving), 10.0, "the target stopped"
        )
        if tel.last["safety_state"] == SafetyState.IDLE:
            return
        n_events = len(tel.events)
        self._reset_until_idle()
        tel.wait(
            lambda: any(e.kind == "device-rearmed" for e in tel.events[n_events:]),
            DRILL_SLACK,
            "the device re-armed after the drill",
        )
