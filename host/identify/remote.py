"""Play an identification excitation on a running target, over Zenoh only (no target code here).

:class:`TargetPlayer` implements :class:`~.record.Player` with the target's excitation mode
(``controller.mode = "excitation"``: a table (t_i s, τ_i N·m) played from START, linear
between rows, zero outside, and a velocity guard ω_g that zeroes the output until the next
START once |θ̂̇| > ω_g). The mode has no ramp release and at most
:data:`~hapticbox.common.params.MAX_EXCITATION_ROWS` rows, so a designed play
(:mod:`.signals`) is **staged** (:func:`stage`) into tables, each played by itself:

* one table per group of segments: the multisine (with its rests), each slow ramp by
  itself, the kicks; each table starts with ``lead`` s at zero torque (the START's soft
  start, ``controller.switch_ramp``, is over before anything is asked);
* the velocity guard is ω_g = 0.8·``safety.velocity_limit`` (the host guard's trip,
  :data:`~.signals.TRIP_FRACTION`) for the multisine and the kicks, and
  ω_g = min(:data:`RAMP_GUARD`, 0.1·ω_lim) for a ramp: the ramp's torque drops to zero once
  the knob has broken away and speeds past ω_g (the host guard's "a ramp stops when the knob
  moves", with the estimator's velocity instead of three counts). That is why each ramp is
  its own table: the guard stays tripped until the next START;
* rows: the designed torque sampled at the loop's ticks t_k = k·T (T = 1/``loop.rate``),
  with every row dropped that lies on the line through its neighbours (ramps, rests and
  kicks need a few rows; the multisine one per tick), so the mode plays exactly τ(t_k).

Each table is: deploy the target's active set with the table (same device, estimator and
limits; ``passivity.enabled = false``; on the simulator ``sim.operator.script`` =
``release`` for a free play, ``hold`` for a held one), wait for its revision in the
telemetry, START with heartbeats, record until the table's last tick has been played,
STOP, wait for idle (a table spoiled by a fault, lost telemetry or a skipped device sample is
played again up to ``retries`` times, after a RESET of the fault; an e-stop ends it all). The set
that was active is deployed back by :meth:`TargetPlayer.close`
(the ``with`` block's end), and an interruption (Ctrl-C, SIGTERM turned into one by the
CLI, any error) sends STOP first.

**The record.** Per table, the samples from the first RUNNING tick (table time 0) for
the table's length, checked: consecutive ``seq`` (no telemetry lost), all RUNNING (a fault
is an error naming it), the device clock advancing by T per sample (a paced device whose loop fell
behind skips samples and holds the last command: within the lead, at rest and zero torque,
that is filled exactly, after it by interpolation over a gap of up to 3 periods
(:func:`fill_skips`); a longer gap spoils the table, and so does a trip of the velocity guard
outside a ramp table). Then t = k·T on
the staged play's time axis, τ_cmd = ``tau_out`` (the torque written, after safety),
u = ``volts`` (the reference written), ``count``, the transducer ``tau_meas_raw`` (K_t·V,
unfiltered), and the edge time ``edge_ticks``/f_tb moved onto the same axis. Figures the wire does not carry:

* counts per revolution: ``counts_per_rev`` if given, else the set's (simulator:
  ``sim.plant.encoder_counts × gear_ratio``; otherwise ``device.settings.counts_per_rev``
  when non-zero), else the loop's own, from its angle: the slope of ``position`` against
  ``count`` over the samples at rest (:func:`loop_counts_per_rev`);
* the edge time stamps' clock f_tb: ``timebase_hz`` if given, else the simulator's
  ``sim.plant.timebase``, else estimated from the samples (:func:`estimate_timebase`);
* the declared torque per volt: median of ``tau_out/volts``.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from types import TracebackType

import numpy as np
from hapticbox.common.errors import IdentificationError, RequestTimeoutError
from hapticbox.common.messages import CommandKind, Event, Status, TelemetryBatch
from hapticbox.common.params import MAX_EXCITATION_ROWS, ParameterSet
from hapticbox.common.telemetry import FAULT_TEXT, Fault, SafetyState
from hapticbox.host.client import HostClient
from hapticbox.host.excitation import stop_playing, table_set
from hapticbox.host.identify.record import FloatArray, Progress, Record
from hapticbox.host.identify.signals import TRIP_FRACTION, Excitation, Segment

#: a ramp table's velocity guard, rad/s (at most 0.1·velocity_limit)
RAMP_GUARD = 0.5
#: how long a table's deploy may take to be answered, s
DEPLOY_TIMEOUT = 20.0
#: zero torque at the start of every table, s
LEAD = 0.3
#: the channels a play keeps
CHANNELS = (
    "seq",
    "t",
    "count",
    "edge_ticks",
    "position",
    "tau_out",
    "volts",
    "tau_meas_raw",
    "safety_state",
    "fault",
    "revision",
)
Hand = Callable[[bool], None]
_HALTED = (SafetyState.FAULT, SafetyState.ESTOP)


@dataclass(frozen=True, slots=True)
class Table:
    """One staged table: ticks [k0, k0 + n) of the staged play, its rows and its guard."""

    kind: str  # "multisine", "ramp" or "kick"
    k0: int
    n: int
    t: tuple[float, ...]  # s from START
    torque: tuple[float, ...]  # N·m at the knob
    velocity_guard: float  # rad/s


def _rows(values: FloatArray, period: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The rows that reproduce ``values`` at t_k = k·T by linear interpolation: every sample
    whose second difference is non-zero, and the ends."""
    n = values.size
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    if n > 2:
        d2 = values[:-2] - 2.0 * values[1:-1] + values[2:]
        keep[1:-1] = np.abs(d2) > 1e-12
    idx = np.flatnonzero(keep)
    return (
        tuple(float(f"{k * period:.9g}") for k in idx),
        tuple(float(f"{v:.9g}") for v in values[idx]),
    )


def stage(
    x: Excitation, rate: float, *, lead: float = LEAD, max_rows: int = MAX_EXCITATION_ROWS
) -> tuple[Excitation, tuple[Table, ...]]:
    """The play as the target plays it: ``x`` with ``lead`` s of rest before each group of
    segments (module docstring), and the groups' tables. Refuses a group that needs more
    than ``max_rows`` rows (:class:`IdentificationError`, naming the group)."""
    T = 1.0 / rate
    groups: list[list[Segment]] = []
    for s in x.segments:
        kind = s.kind
        last = next((g.kind for g in reversed(groups[-1]) if g.kind != "rest"), None) if groups else None
        new = not groups or kind == "ramp" or (kind == "kick" and last != "kick")
        if new:
            groups.append([])
        groups[-1].append(s)
    segs: list[Segment] = []
    tables: list[Table] = []
    t = 0.0
    lim = x.velocity_limit
    for g in groups:
        kind = next((s.kind for s in g if s.kind != "rest"), "rest")
        start = t
        segs.append(Segment("rest", t, lead))
        t += lead
        for s in g:
            segs.append(replace(s, start=t))
            t += s.duration
        k0 = round(start / T)
        n = round(t / T) - k0
        guard = min(RAMP_GUARD, 0.1 * lim) if kind == "ramp" else TRIP_FRACTION * lim
        tables.append(Table(kind, k0, n, (), (), guard))
    staged = replace(x, segments=tuple(segs))
    out: list[Table] = []
    for tb in tables:
        values = staged.torque((tb.k0 + np.arange(tb.n, dtype=np.float64)) * T)
        values[-1] = 0.0  # every table ends at rest
        ts, taus = _rows(values, T)
        if len(ts) > max_rows:
            raise IdentificationError(
                f"excitation: the {tb.kind} table needs {len(ts)} rows, more than the {max_rows} "
                f"the target's excitation mode takes: design fewer multisine periods at this rate"
            )
        out.append(replace(tb, t=ts, torque=taus))
    return staged, tuple(out)


def multisine_periods(rate: float, *, period: float = 1.0, most: int = 8, lead: float = LEAD) -> int:
    """The most steady multisine periods (≤ ``most``) whose table (lead, 0.2 s rest, fade-in
    and fade-out periods, 1 s rest) fits :data:`MAX_EXCITATION_ROWS` rows at ``rate`` Hz."""
    seconds = MAX_EXCITATION_ROWS / rate - lead - 0.2 - 1.0
    n = math.floor(seconds / period + 1e-9) - 2
    if n < 3:
        raise IdentificationError(
            f"loop.rate: {rate:g} Hz leaves room for "
            f"{f'{n} multisine periods' if n > 0 else 'no multisine period'} in one excitation table "
            f"({MAX_EXCITATION_ROWS} rows): at least 3 are needed"
        )
    return min(most, n)


def estimate_timebase(t: FloatArray, edge_ticks: FloatArray) -> float:
    """The edge time stamps' clock f_tb (Hz) from the samples alone.

    A sample read at device time t carries the latest edge's stamp e ≤ f_tb·t (the same
    clock, an edge is never later than the read), so f_tb ≥ e/t for every sample, with
    equality for an edge right at a read. With edges at random phases, max(e/t) is within
    the order of T/(N·t) of f_tb (relative) over N edges (a few 1e-9 for 10⁴ edges at 30 s):
    the edge times it gives are within a microsecond.
    """
    ok = (edge_ticks >= 0) & (t > 0.0)
    if np.count_nonzero(ok) < 10:
        raise IdentificationError(
            "timebase: fewer than 10 encoder edges recorded: cannot tell the edge stamps' clock "
            "(give timebase_hz)"
        )
    return float(np.max(edge_ticks[ok] / t[ok]))


def loop_counts_per_rev(count: FloatArray, position: FloatArray, rest_ticks: int = 50) -> float:
    """The loop's counts per revolution: 2π over the slope of its angle ``position`` (rad)
    against ``count`` over the knob's rests (the last sample of every run of ``rest_ticks``
    or more samples at one count). Needs rests ≥ 100 counts apart."""
    change = np.flatnonzero(np.diff(count) != 0)
    bounds = np.concatenate([[-1], change, [count.size - 1]])
    c: list[float] = []
    p: list[float] = []
    for a, b in itertools.pairwise(bounds):
        if b - a >= rest_ticks and math.isfinite(float(position[b])):
            c.append(float(count[b]))
            p.append(float(position[b]))
    if len(c) < 2 or np.ptp(c) < 100:
        raise IdentificationError(
            "counts_per_rev: the loop's figure needs the knob at rest at angles at least 100 counts "
            "apart, which the play did not give: set device.settings.counts_per_rev (or give it)"
        )
    slope = float(np.polyfit(np.asarray(c), np.asarray(p), 1)[0])
    return 2.0 * math.pi / slope


#: channels interpolated over a skipped period after the lead (the rest repeat the sample before)
_INTERPOLATED = ("count", "position", "tau_meas_raw")


def fill_skips(
    part: dict[str, FloatArray],
    period: float,
    lead_ticks: int,
    kind: str = "table",
    longest: int = 3,
    most: int = 20,
) -> dict[str, FloatArray] | str:
    """A table's samples on the device clock: every sample one period T after the one before.

    A paced device whose loop fell behind skips samples (the loop serves the newest), and the
    device holds the last command over the skipped periods. Each skipped period gets the
    sample before it (the command held, as the device held it); within the lead (the first
    ``lead_ticks`` samples: zero torque, the knob at rest) that is exact; after it the count,
    the angle and the transducer are interpolated linearly between the samples around the gap
    (the count rounded: within a count while |θ̈|·(3T)²/8 is below a count's angle) and the edge
    time stamp is left out (no edge seen). Then as many samples are dropped at the start as
    were filled, so that the series keeps its length and sample k is table time k·T after the
    last gap (the table runs on loop ticks). A gap longer than ``longest`` periods after the
    lead, or more than ``most`` filled in all, spoils the table (the reason is returned)."""
    t = part["t"]
    steps = np.rint(np.diff(t) / period).astype(np.int64)
    if np.all(steps == 1):
        return part
    bad = np.flatnonzero(steps != 1)
    skipped = int(np.sum(steps[bad] - 1))
    late = bad[(bad + 1 >= lead_ticks) & (steps[bad] > longest + 1)]
    if late.size or np.any(steps[bad] < 1) or skipped > most:
        k = int((late if late.size else bad)[0])
        return (
            f"the {kind} table: the device clock stepped {(t[k + 1] - t[k]) * 1e3:.3f} ms at sample "
            f"{k + 1} (period {period * 1e3:g} ms): the device skipped samples"
        )
    reps = np.ones(t.size, dtype=np.int64)
    reps[bad] = steps[bad]  # sample k stands for itself and the skipped periods after it
    full = {k: np.repeat(v, reps) for k, v in part.items()}
    dev = np.concatenate([[0], np.cumsum(steps)])  # device period of each sample
    grid = np.arange(int(dev[-1]) + 1)
    filled = np.ones(grid.size, dtype=bool)
    filled[dev] = False
    after = filled & (grid >= lead_ticks)
    for name in _INTERPOLATED:
        if name in full:
            v = np.interp(grid, dev, part[name])
            full[name][after] = np.rint(v[after]) if name == "count" else v[after]
    if "edge_ticks" in full:
        full["edge_ticks"][after] = -1.0
    out = {k: v[skipped:] for k, v in full.items()}
    out["t"] = t[0] + (skipped + np.arange(t.size)) * period
    return out


def set_counts_per_rev(pset: ParameterSet) -> float | None:
    """Counts per revolution the set gives (module docstring), None if it gives none."""
    if pset.device.name == "sim":
        return float(pset.sim.plant.encoder_counts * pset.sim.plant.gear_ratio)
    v = pset.device.settings.get("counts_per_rev", 0.0)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and v > 0 else None


class _Telemetry:
    """Every sample since the player began (the kept channels), the latest status; waits on a
    condition, never on a sleep."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._cols: dict[str, list[FloatArray]] = {k: [] for k in CHANNELS}
        self.n = 0
        self.last: dict[str, float] = {}
        self.status: Status | None = None
        self.events: list[Event] = []

    def on_batch(self, b: TelemetryBatch) -> None:
        if not b.n:
            return
        with self._cond:
            for k in CHANNELS:
                self._cols[k].append(np.array(b.channels[k], dtype=np.float64))
            self.n += b.n
            self.last = {k: float(b.channels[k][-1]) for k in CHANNELS}
            self._cond.notify_all()

    def on_status(self, s: Status) -> None:
        with self._cond:
            self.status = s
            self._cond.notify_all()

    def on_event(self, e: Event) -> None:
        with self._cond:
            self.events.append(e)
            del self.events[:-20]

    def recent_events(self, since: float) -> str:
        """The target's events from device time ``since`` on, as one line."""
        with self._cond:
            return "; ".join(f"{e.kind}: {e.detail}" for e in self.events if e.t >= since)

    def wait(self, pred: Callable[[], bool], timeout: float, what: str) -> None:
        with self._cond:
            if not self._cond.wait_for(pred, timeout):
                raise RequestTimeoutError(f"hbox identify: {what}: not within {timeout:g} s")

    def columns(self) -> dict[str, FloatArray]:
        with self._cond:
            return {k: np.concatenate(v) if v else np.empty(0) for k, v in self._cols.items()}

    def drop_before(self, seq: float) -> None:
        """Forget the samples before ``seq`` (a play's samples are taken; memory stays small)."""
        with self._cond:
            cols = {k: np.concatenate(v) if v else np.empty(0) for k, v in self._cols.items()}
            keep = cols["seq"] >= seq
            self._cols = {k: [v[keep]] for k, v in cols.items()}


class TargetPlayer:
    """Plays excitations on target ``target`` through ``client`` (see the module docstring).

    ``overrides``: fields set on the active set for the plays (e.g. a device setting);
    ``hand(held)`` is called before each play on a device that is not the simulator, to get
    the operator's hand on (``True``) or off the knob, and returns when it is; ``transducer``:
    the device has one (else the records carry none); ``retries``: a table spoiled by a fault
    (RESET first; never an e-stop), lost telemetry or a skipped device sample is played again
    up to this many times. Use it as a context manager: the
    active set is deployed back at the end, after a STOP if a play was running.
    """

    def __init__(
        self,
        client: HostClient,
        target: str,
        *,
        overrides: dict[str, object] | None = None,
        counts_per_rev: float | None = None,
        timebase_hz: float | None = None,
        transducer: bool = True,
        hand: Hand | None = None,
        lead: float = LEAD,
        retries: int = 0,
        progress: Progress | None = None,
    ) -> None:
        for name, v in (("counts_per_rev", counts_per_rev), ("timebase_hz", timebase_hz)):
            if v is not None and not (math.isfinite(v) and v > 0.0):
                raise IdentificationError(f"{name}: {v!r} must be a finite number > 0")
        self.client = client
        self.target = target
        self.say: Progress = progress or (lambda _m: None)
        self.hand = hand
        self.transducer = transducer
        self.lead = lead
        if retries < 0:
            raise IdentificationError(f"retries: {retries!r} must be ≥ 0")
        self.retries = retries
        self.tel = _Telemetry()
        self._subs = [
            client.subscribe_telemetry(target, self.tel.on_batch),
            client.subscribe_status(target, self.tel.on_status),
            client.subscribe_events(target, self.tel.on_event),
        ]
        self._running = False
        self.active_toml = ""
        try:
            self.active_toml = client.get_params(target).toml
            self.active = ParameterSet.from_toml(self.active_toml)
            self.base = self.active.with_values(overrides) if overrides else self.active
            self.tel.wait(
                lambda: self.tel.n > 0 and self.tel.status is not None, 10.0, "telemetry and status"
            )
            status = self.tel.status
            if status is not None and status.state != "idle":
                why = f" ({'; '.join(status.faults)})" if status.faults else ""
                hint = "hbox stop" if status.state in ("running", "stopping") else "hbox reset"
                raise IdentificationError(
                    f"target {target!r} is {status.state}{why}: identification starts from idle "
                    f"({hint} first)"
                )
        except BaseException:
            self.active_toml = ""  # nothing deployed yet: nothing to put back
            self._close_subs()
            raise
        self.rate = self.base.loop.rate
        self.period = 1.0 / self.rate
        self.sim = self.base.device.name == "sim"
        self.counts_per_rev = counts_per_rev or set_counts_per_rev(self.base)
        self.counts_source = "given" if counts_per_rev else "the set's"
        if not self.counts_per_rev:
            self.counts_source = "the loop's (position against count at rest)"
        self.timebase_hz = timebase_hz or (self.base.sim.plant.timebase if self.sim else None)
        self.timebase_source = "given" if timebase_hz else ("the set's" if self.sim else "estimated")
        self.deployed = 0

    # --- Player ------------------------------------------------------------------------------
    def play(self, excitation: Excitation, progress: Progress | None = None) -> Record:
        """Play ``excitation`` (staged into tables) and give its :class:`Record`."""
        staged, tables = stage(excitation, self.rate, lead=self.lead)
        if self.hand is not None and not self.sim:
            self.hand(excitation.held)
        parts: list[dict[str, FloatArray]] = []
        what = "held" if excitation.held else "free"
        try:
            for i, tb in enumerate(tables):
                (progress or self.say)(
                    f"identify: {what} play, table {i + 1} of {len(tables)} ({tb.kind}, "
                    f"{tb.n * self.period:.1f} s, {len(tb.t)} rows, "
                    f"velocity guard {tb.velocity_guard:g} rad/s)"
                )
                for attempt in range(self.retries + 1):
                    if attempt and self.hand is not None and not self.sim:
                        self.hand(excitation.held)  # the hand where the table needs it, again
                    got = self._play_table(tb, excitation.held)
                    if not isinstance(got, str):
                        parts.append(got)
                        break
                    if attempt == self.retries:
                        tries = f" ({attempt + 1} attempts)" if attempt else ""
                        raise IdentificationError(got + tries)
                    self.say(f"identify: {got}; the table again (retry {attempt + 1} of {self.retries})")
                    self._reset_fault()
        except BaseException:
            self._stop_now()
            raise
        return self._record(staged, tables, parts)

    # --- one table ---------------------------------------------------------------------------
    def table_set(self, tb: Table, held: bool) -> ParameterSet:
        """The set that plays ``tb``: the active set (with the overrides) in excitation mode
        (:func:`hapticbox.host.excitation.table_set`)."""
        hand = ("on" if held else "off") if self.sim else None
        return table_set(self.base, tb.t, tb.torque, tb.velocity_guard, hand=hand)

    def _reset_fault(self) -> None:
        """RESET a target the spoiled table left in FAULT (never an e-stop), and wait for idle."""
        tel = self.tel
        if tel.last.get("safety_state") != SafetyState.FAULT:
            return
        mark = tel.last["seq"]
        self.client.command(self.target, CommandKind.RESET, check=False)
        tel.wait(
            lambda: tel.last["seq"] > mark and tel.last["safety_state"] == SafetyState.IDLE,
            10.0,
            "idle after the reset",
        )

    def _play_table(self, tb: Table, held: bool) -> dict[str, FloatArray] | str:
        """The table's samples, or why they are spoiled (a fault, samples lost or skipped: the
        caller may play it again). An e-stop is raised at once."""
        c, tid, tel = self.client, self.target, self.tel
        # a table of thousands of rows is parsed and checked twice (daemon, loop process): a
        # loaded target takes longer than the default request timeout to answer
        reply = c.deploy(tid, self.table_set(tb, held).to_toml(), timeout=max(c.timeout, DEPLOY_TIMEOUT))
        self.deployed += 1
        rev = float(reply.revision or 0)
        tel.wait(lambda: tel.last.get("revision") == rev, 10.0, f"revision {rev:g} in force")
        mark = tel.last["seq"]
        tel.drop_before(mark)
        self._running = True
        reply = c.command(tid, CommandKind.START, check=False)
        if not reply.ok:
            self._running = False
            why = f"the target refused the START of the {tb.kind} table: {reply.message or 'no reason given'}"
            ev = tel.recent_events(-math.inf)
            why += f" (target events: {ev})" if ev else ""
            if "fault" in (reply.message or ""):
                return why  # a fault latched while idle (e.g. a device watchdog): may be reset
            raise IdentificationError(why)
        c.start_heartbeat(tid)
        first: list[float] = []

        def done() -> bool:
            if not first:
                cols = tel.columns()
                running = cols["safety_state"] == SafetyState.RUNNING
                run = np.flatnonzero((cols["seq"] > mark) & running & (cols["revision"] == rev))
                if run.size:
                    first.append(float(cols["seq"][run[0]]))
                elif tel.last["seq"] > mark and tel.last["safety_state"] in _HALTED:
                    first.append(math.nan)
                    return True
                else:
                    return False
            return not math.isfinite(first[0]) or tel.last["seq"] >= first[0] + tb.n - 1

        tel.wait(done, tb.n * self.period + 15.0, f"the {tb.kind} table played")
        self._stop_now()
        stop_mark = tel.last["seq"]
        tel.wait(
            lambda: (
                tel.last["seq"] > stop_mark
                and tel.last["safety_state"] not in (SafetyState.RUNNING, SafetyState.STOPPING)
            ),
            10.0,
            "the target stopped",
        )
        cols = tel.columns()
        if tel.last["safety_state"] == SafetyState.ESTOP:
            raise IdentificationError(
                f"the target is e-stopped (during the {tb.kind} table): zero torque; identification "
                "abandoned (hbox reset once it is safe)"
            )
        if not math.isfinite(first[0]):
            code = Fault(int(tel.last["fault"]))
            ev = tel.recent_events(-math.inf)
            return (
                f"the target faulted at the START of the {tb.kind} table: {FAULT_TEXT[code] or code.name}"
                + (f" (target events: {ev})" if ev else "")
            )
        sel = (cols["seq"] >= first[0]) & (cols["seq"] < first[0] + tb.n)
        part = {k: v[sel] for k, v in cols.items()}
        seq = part["seq"]
        if seq.size != tb.n or np.any(np.diff(seq) != 1.0):
            return (
                f"the {tb.kind} table: {tb.n - seq.size} of {tb.n} telemetry samples lost: the record "
                "must have every tick (a loaded network or host?)"
            )
        bad = np.flatnonzero(part["safety_state"] != SafetyState.RUNNING)
        if bad.size:
            k = int(bad[0])
            code = Fault(int(part["fault"][k]))
            state = SafetyState(int(part["safety_state"][k])).name.lower()
            ev = tel.recent_events(float(part["t"][0]))
            return (
                f"the {tb.kind} table: the target left RUNNING at {k * self.period:.3f} s into it "
                f"({state}{': ' + FAULT_TEXT[code] if code else ''}): zero torque, table abandoned"
                + (f" (target events: {ev})" if ev else "")
            )
        filled = fill_skips(part, self.period, round(0.8 * self.lead / self.period), tb.kind)
        if isinstance(filled, str) or tb.kind == "ramp":
            return filled
        # the mode's velocity guard (zero until the next START) must not have tripped outside a ramp
        want = np.interp(np.arange(tb.n) * self.period, np.asarray(tb.t), np.asarray(tb.torque))
        cut = (np.abs(want) > 1e-3 * max(np.max(np.abs(want)), 1e-12)) & (filled["tau_out"] == 0.0)
        if np.count_nonzero(cut) > 5:
            k = int(np.flatnonzero(cut)[0])
            return (
                f"the {tb.kind} table: the velocity guard ({tb.velocity_guard:g} rad/s) cut the torque "
                f"at {k * self.period:.3f} s into it"
            )
        return filled

    def _stop_now(self) -> None:
        """STOP (the torque ramps to zero) and no more heartbeats; never raises."""
        if not self._running:
            return
        self._running = False
        stop_playing(self.client, self.target, self.say, "identify")

    # --- the record ----------------------------------------------------------------------------
    def _record(
        self, staged: Excitation, tables: Sequence[Table], parts: Sequence[dict[str, FloatArray]]
    ) -> Record:
        T = self.period
        cat = {k: np.concatenate([p[k] for p in parts]) for k in CHANNELS}
        n = cat["seq"].size
        if self.timebase_hz is None:
            self.timebase_hz = estimate_timebase(cat["t"], cat["edge_ticks"])
        if self.counts_per_rev is None:
            try:
                self.counts_per_rev = loop_counts_per_rev(cat["count"], cat["position"])
            except IdentificationError:
                if not staged.held:
                    raise
                # a held knob rests at one angle: the free play gives the figure (see settle)
        edge = np.full(n, math.nan)
        off = 0
        for tb, p in zip(tables, parts, strict=True):
            m = p["seq"].size
            e = p["edge_ticks"]
            sel = e >= 0
            local = np.full(m, math.nan)
            local[sel] = e[sel] / self.timebase_hz - p["t"][0] + tb.k0 * T
            edge[off : off + m] = local
            off += m
        volts = cat["volts"]
        tau = cat["tau_out"]
        nz = np.abs(volts) > 1e-6
        if not np.any(nz):
            raise IdentificationError("the record: no reference was written (volts all zero): no excitation")
        k_decl = float(np.median(tau[nz] / volts[nz]))
        trans = cat["tau_meas_raw"] if self.transducer else None
        if trans is not None and not np.all(np.isfinite(trans)):
            raise IdentificationError(
                "the record: the transducer channel (tau_meas_raw) is not finite: the device has no "
                "transducer? (identify without one: --no-transducer)"
            )
        return Record(
            t=np.arange(n, dtype=np.float64) * T,
            tau_cmd=tau,
            u=volts,
            count=cat["count"].astype(np.int64),
            edge_time=edge,
            transducer=trans,
            period=T,
            counts_per_rev=float(self.counts_per_rev) if self.counts_per_rev else math.nan,
            torque_per_volt_declared=k_decl,
            excitation=staged,
        )

    def settle(self, rec: Record) -> Record:
        """``rec`` with the loop's counts per revolution, when it was played before the figure was
        known (a held play first: the held knob rests at one angle); the free play gave it."""
        if not math.isnan(rec.counts_per_rev):
            return rec
        if self.counts_per_rev is None:
            raise IdentificationError(
                "counts_per_rev: unknown (the loop's figure comes from the free play's rests): "
                "set device.settings.counts_per_rev (or give it)"
            )
        return replace(rec, counts_per_rev=float(self.counts_per_rev))

    # --- the end -------------------------------------------------------------------------------
    def close(self) -> None:
        """STOP if a play runs, deploy the set that was active back (once), unsubscribe."""
        self._stop_now()
        try:
            if self.active_toml and self.deployed:
                try:
                    self.client.deploy(self.target, self.active_toml)
                    self.say("identify: the previous parameter set is deployed again")
                except Exception as e:
                    self.say(
                        f"identify: could not deploy the previous set back ({e}): `hbox deploy` it by hand"
                    )
            self.active_toml = ""
        finally:
            self._close_subs()

    def _close_subs(self) -> None:
        for s in self._subs:
            s.close()
        self._subs = []

    def __enter__(self) -> TargetPlayer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
