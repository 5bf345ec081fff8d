"""Fuzzing a real target: every wire entry, the message decoders and the TOML decoder.

A :class:`FuzzRig` runs a real :class:`~hapticbox.target.service.TargetDaemon` (its loop in
its own process) behind a real :class:`~hapticbox.target.net.node.TargetNode` on a loopback
port (multicast scouting off), and a second zenoh session that sends each generated input
with a real ``get``. :func:`fuzz_entry` drives one entry with hypothesis-generated inputs:

* ``params``, ``deploy``, ``command``: the three queryables, over zenoh;
* ``decoders``: every registered message class's ``decode`` and ``decode_any``, directly;
* ``toml``: :meth:`ParameterSet.from_toml`, directly.

Input classes (:data:`CLASSES`): random bytes, truncated msgpack, wrong-shaped msgpack,
wrong version/type tag, huge or deeply nested payloads, valid shapes with evil values
(NaN, inf, huge ints, negatives, empty and 10^6-char strings, unknown fields, wrong field
types), valid-looking sets that validation must refuse, and valid requests.

What is checked, for every input (a violation is recorded, never raised, so one run reports
them all): exactly one reply per query, of the kind the request deserves (an error reply
saying ``bad ...`` for what does not decode, an ok reply otherwise); no traceback in the
target's log (``logging`` records with ``exc_info`` or at ERROR, plus anything written to
file descriptor 2, where the loop process and uncaught thread exceptions write); the
parameter revision and hash change only for a set :meth:`ParameterSet.from_toml` accepts;
the loop ticking all along (ring header ``TICKS``); the RSS of both processes; and
``|tau_out|`` in telemetry never above the ``safety.torque_limit`` of the revision in force
at that row.

The CI test (``tests/target/net/test_fuzz.py``) runs a short derandomized slice;
``benchmarks/fuzz/run.py`` runs the full count and writes ``results.md``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import re
import socket
import sys
import tempfile
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Final

import msgpack
import numpy as np
import zenoh
from hapticbox.common import messages as M
from hapticbox.common.errors import MessageError, ParameterError
from hapticbox.common.messages import Command, CommandKind, Message, Reply
from hapticbox.common.netconfig import host_config, target_config
from hapticbox.common.params import ParameterSet
from hapticbox.target.loop.telemetry import TICKS
from hapticbox.target.net.node import TargetNode
from hapticbox.target.service import TargetDaemon
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

DEVICE: Final = "fuzz"
HOST: Final = "fuzz-host"
ENTRIES: Final = ("params", "deploy", "command", "decoders", "toml")
WIRE_ENTRIES: Final = ("params", "deploy", "command")
CLASSES: Final = (
    "random-bytes",
    "truncated",
    "wrong-shape",
    "wrong-version-or-type",
    "huge-or-nested",
    "evil-values",
    "refused-set",
    "valid",
)
#: the baseline set: a spring pulling 100 rad away, so the torque sits at the limit while running
BASE_VALUES: Final = {"environment.stiffness": 5.0, "environment.rest_angle": 100.0}
#: seconds without a new tick that count as a stalled loop (the daemon's own stall timeout)
STALL_BOUND: Final = 1.5
GET_TIMEOUT: Final = 10.0
#: seconds the loop process may take to start (a loaded 2-core machine took 26 s)
START_BOUND: Final = 180.0
MAX_VIOLATIONS_KEPT: Final = 50

_BIG_STR: Final = "x" * 1_000_000
_EVIL_SCALARS: Final[list[Any]] = [
    math.nan,
    math.inf,
    -math.inf,
    1e308,
    -1e308,
    5e-324,
    -0.0,
    0,
    -1,
    -(2**63),
    2**63 - 1,
    2**63,
    2**64 - 1,
    "",
    "\x00",
    "é" * 300,
    "hbox/**",
    "a" * 129,
    _BIG_STR,
    None,
    True,
    False,
    b"",
    b"\xff" * 16,
    [],
    {},
    [None] * 3,
    {"v": 1},
]


# --------------------------------------------------------------------------- messages
def _deploy_class() -> type[Message]:
    """The deploy request's class: ``Deploy`` once the protocol has one, else ``ParamsMessage``."""
    return getattr(M, "Deploy", M.ParamsMessage)


def make(cls: type[Message], **values: Any) -> Message:
    """An instance of ``cls`` from the fields it has (others dropped: the protocol may grow)."""
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in values.items() if k in names})


def deploy_request(toml_text: str, host_id: str = HOST) -> bytes:
    """The payload of a deploy of ``toml_text``."""
    return make(_deploy_class(), toml=toml_text, host_id=host_id, revision=0, hash="ab", force=True).encode()


def command_request(kind: CommandKind | str, seq: int = 1, host_id: str = HOST) -> bytes:
    return make(Command, kind=CommandKind(kind), host_id=host_id, seq=seq, force=True).encode()


def base_set() -> ParameterSet:
    return ParameterSet.default().with_values(BASE_VALUES)


def sample_messages() -> dict[str, Message]:
    """One valid instance of every registered message class, by tag."""
    toml = base_set().to_toml()
    known: dict[str, Message] = {
        "sample": M.DeviceSample(0.5, 12, -1, 0, 0.1, False, False),
        "telemetry": M.TelemetryBatch.from_arrays(DEVICE, 7, {"t": np.arange(3.0), "tau_out": np.zeros(3)}),
        "status": make(
            M.Status,
            device_id=DEVICE,
            state="idle",
            revision=1,
            param_hash="ab" * 32,
            faults=("overrun",),
            loop=M.LoopStats(),
            t=0.0,
        ),
        "command": make(Command, kind=CommandKind.HEARTBEAT, host_id=HOST, seq=1),
        "params": M.ParamsMessage(toml, 0, "ab"),
        "reply": Reply.failure("invalid parameter set", (("safety.torque_limit", "out of range"),), 1),
        "event": M.Event(DEVICE, "deploy", "revision 2", 0.0),
    }
    if "deploy" in M._REGISTRY:
        known["deploy"] = make(_deploy_class(), toml=toml, host_id=HOST)
    return {tag: known[tag] for tag in M._REGISTRY if tag in known}


def _body(msg: Message) -> dict[str, Any]:
    body: dict[str, Any] = msgpack.unpackb(msg.encode(), raw=False)
    return body


def _pack(obj: Any) -> bytes:
    try:
        data: bytes = msgpack.packb(obj, use_bin_type=True)
    except (TypeError, ValueError, OverflowError):
        data = msgpack.packb(repr(obj), use_bin_type=True)
    return data


# --------------------------------------------------------------------------- TOML inputs
_TOML_EVIL: Final = [
    "nan",
    "inf",
    "-inf",
    "+nan",
    "1e309",
    "-1e309",
    "99999999999999999999999999",
    "-99999999999999999999999999",
    "-1",
    "0",
    "-0.0",
    "1e-320",
    '""',
    '"' + "x" * 100_000 + '"',
    "true",
    "false",
    "[1, 2]",
    "[]",
    "{a = 1}",
    '"1.0"',
    "1979-05-27T07:32:00Z",
    "07:32:00",
    "[[[[]]]]",
    '"/etc/passwd"',
    '"../../etc/shadow"',
    '"serial"',
    "0x7fffffffffffffff",
]
_LINE = re.compile(r"^([A-Za-z_]+) = (.*)$")


@dataclass(frozen=True)
class _Slot:
    section: str
    key: str
    line: int
    value: str


def _slots(text: str) -> list[_Slot]:
    section = ""
    out: list[_Slot] = []
    for i, line in enumerate(text.splitlines()):
        if line.startswith("["):
            section = line.strip("[]")
            continue
        m = _LINE.match(line)
        if m:
            out.append(_Slot(section, m.group(1), i, m.group(2)))
    return out


BASE_TOML: Final = base_set().to_toml()
_BASE_SLOTS: Final = _slots(BASE_TOML)
#: in-range changes a running target must accept (none weakens the watchdog)
_VALID_CHANGES: Final[dict[str, st.SearchStrategy[str]]] = {
    "safety.torque_limit": st.floats(0.01, 2.7).map(repr),
    "environment.stiffness": st.floats(0.0, 50.0).map(repr),
    "environment.damping": st.floats(0.0, 1.0).map(repr),
    "environment.rest_angle": st.floats(-100.0, 100.0).map(repr),
    "safety.heartbeat_timeout": st.floats(0.2, 0.5).map(repr),
    "controller.kp_force": st.floats(-1.0, 1.0).map(repr),
    "name": st.text(max_size=20).map(
        lambda s: '"' + s.encode("unicode_escape").decode().replace('"', "") + '"'
    ),
}


def _replace(text: str, slot: _Slot, value: str) -> str:
    lines = text.splitlines()
    lines[slot.line] = f"{slot.key} = {value}"
    return "\n".join(lines) + "\n"


@st.composite
def refused_set_text(draw: st.DrawFn) -> str:
    """A set shaped like a real one that validation must refuse (or, rarely, may accept)."""
    how = draw(
        st.sampled_from(
            ["evil-value", "unknown-key", "unknown-section", "duplicate", "weaken", "many", "csv"]
        )
    )
    text = BASE_TOML
    if how in ("evil-value", "many"):
        for _ in range(draw(st.integers(1, 4)) if how == "many" else 1):
            slot = draw(st.sampled_from(_BASE_SLOTS))
            text = _replace(text, slot, draw(st.sampled_from(_TOML_EVIL)))
        return text
    if how == "unknown-key":
        section = draw(st.sampled_from(sorted({s.section for s in _BASE_SLOTS} - {""})))
        return text.replace(f"[{section}]\n", f"[{section}]\nbogus_{draw(st.integers(0, 9))} = 1\n", 1)
    if how == "unknown-section":
        return text + f"\n[{draw(st.sampled_from(['bogus', 'safety.extra', 'loop.x']))}]\nk = 1\n"
    if how == "duplicate":
        slot = draw(st.sampled_from(_BASE_SLOTS))
        lines = text.splitlines()
        lines.insert(slot.line, lines[slot.line])
        return "\n".join(lines) + "\n"
    if how == "csv":
        return text.replace('csv = ""', f"csv = {draw(st.sampled_from(_TOML_EVIL[-4:-1]))}")
    # weaken the protection against a lost host (refused while running), or exceed the device
    change = draw(
        st.sampled_from(
            [
                ("safety", "watchdog", "false"),
                ("safety", "heartbeat_timeout", "30.0"),
                ("loop", "overrun_storm", "5000"),
                ("safety", "torque_limit", "900.0"),
            ]
        )
    )
    slot = next(s for s in _BASE_SLOTS if (s.section, s.key) == change[:2])
    return _replace(text, slot, change[2])


@st.composite
def valid_set_text(draw: st.DrawFn) -> str:
    text = BASE_TOML
    for key in draw(st.lists(st.sampled_from(sorted(_VALID_CHANGES)), min_size=1, max_size=3, unique=True)):
        section, _, name = key.rpartition(".")
        slot = next(s for s in _BASE_SLOTS if (s.section, s.key) == (section, name))
        text = _replace(text, slot, draw(_VALID_CHANGES[key]))
    return text


def toml_inputs() -> st.SearchStrategy[tuple[str, str]]:
    """(class, text) for the TOML decoder."""
    nested = st.integers(10, 5000).map(lambda n: "a = " + "[" * n + "]" * n + "\n")
    tables = st.integers(10, 3000).map(lambda n: "[" + ".".join(["t"] * n) + "]\n")
    inline = st.integers(10, 3000).map(lambda n: "a = " + "{b = " * n + "1" + "}" * n + "\n")
    return st.one_of(
        st.tuples(st.just("random-bytes"), st.text(max_size=200)),
        st.tuples(st.just("random-bytes"), st.binary(max_size=200).map(lambda b: b.decode("latin-1"))),
        st.tuples(
            st.just("truncated"),
            st.integers(0, len(BASE_TOML)).map(lambda n: BASE_TOML[:n]),
        ),
        st.tuples(
            st.just("huge-or-nested"), st.one_of(nested, tables, inline, st.just('name = "' + _BIG_STR + '"'))
        ),
        st.tuples(st.just("refused-set"), refused_set_text()),
        st.tuples(st.just("valid"), valid_set_text()),
    )


# --------------------------------------------------------------------------- wire inputs
_plain = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**63), 2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=30),
    st.binary(max_size=30),
)
_shapes = st.recursive(
    _plain,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner, max_size=5),
    max_leaves=20,
)
_HUGE_HEADERS: Final = [
    b"\xdd\xff\xff\xff\xff",  # array32 of 4 G items, no data
    b"\xdf\xff\xff\xff\xff",  # map32 of 4 G entries
    b"\xdb\xff\xff\xff\xff",  # str32 of 4 GB
    b"\xc6\xff\xff\xff\xff",  # bin32 of 4 GB
    b"\xc7\x01\x05x",  # ext8
    b"\xd4\x01\x00",  # fixext1
    b"\xc1",  # never-used byte
    b"\x81\xa1v\xcf\xff\xff\xff\xff\xff\xff\xff\xff",  # {"v": 2^64-1}
]


def _nested_arrays(n: int) -> bytes:
    return b"\x91" * n + b"\xc0"


def _nested_maps(n: int) -> bytes:
    return b"\x81\xa1a" * n + b"\xc0"


def _evil_body(body: dict[str, Any], draw: st.DrawFn) -> dict[str, Any]:
    body = dict(body)
    fields = [k for k in body if k not in ("v", "type")]
    for _ in range(draw(st.integers(1, 3))):
        what = draw(st.sampled_from(["replace", "replace", "replace", "unknown", "drop", "nested"]))
        if what == "replace" and fields:
            body[draw(st.sampled_from(fields))] = draw(st.sampled_from(_EVIL_SCALARS) | _plain)
        elif what == "unknown":
            body[draw(st.sampled_from(["extra", "", "V", "Type", "x" * 200]))] = draw(_plain)
        elif what == "drop" and fields:
            body.pop(draw(st.sampled_from(fields)), None)
        elif what == "nested":
            inner = [k for k in fields if isinstance(body.get(k), dict)]
            if inner:
                k = draw(st.sampled_from(inner))
                sub = dict(body[k])
                if sub:
                    sub[draw(st.sampled_from(sorted(sub)))] = draw(st.sampled_from(_EVIL_SCALARS))
                sub["extra"] = 1
                body[k] = sub
            elif fields:  # a list field 5000 items long (arrays are capped at 4096)
                body[draw(st.sampled_from(fields))] = ["x"] * draw(st.sampled_from([1025, 4097, 5000]))
    return body


def wire_inputs(entry: str) -> st.SearchStrategy[tuple[str, bytes]]:
    """(class, payload) for a queryable (``params``, ``deploy``, ``command``) or the decoders."""
    samples = sample_messages()
    own_tag = {"deploy": _deploy_class().TYPE, "command": "command", "params": "params"}.get(entry)
    own = [samples[own_tag]] if own_tag in samples else list(samples.values())
    every = list(samples.values())
    encodings = [m.encode() for m in every]
    tags = sorted(M._REGISTRY)

    @st.composite
    def truncated(draw: st.DrawFn) -> bytes:
        data = draw(st.sampled_from(encodings + [m.encode() for m in own] * 3))
        return data[: draw(st.integers(0, len(data) - 1))]

    @st.composite
    def wrong_version_or_type(draw: st.DrawFn) -> bytes:
        body = _body(draw(st.sampled_from(own + every)))
        bad_v = st.sampled_from([0, 2, 3, -1, 2**64 - 1, "1", 1.0, True, None, [1]])
        bad_t = st.sampled_from([*tags, "", "Command", "COMMAND", "x" * 1000, 1, None, b"command"])
        choice = draw(st.sampled_from(["v", "type", "both", "no-v", "no-type"]))
        if choice in ("v", "both"):
            body["v"] = draw(bad_v)
        if choice in ("type", "both"):
            body["type"] = draw(bad_t)
        if choice == "no-v":
            body.pop("v")
        if choice == "no-type":
            body.pop("type")
        return _pack(body)

    @st.composite
    def wrong_shape(draw: st.DrawFn) -> bytes:
        if draw(st.booleans()):
            return _pack(draw(_shapes))
        body = {"v": M.SCHEMA_VERSION, "type": draw(st.sampled_from([own[0].TYPE, *tags]))}
        body.update(draw(st.dictionaries(st.text(max_size=8), _shapes, max_size=6)))
        return _pack(body)

    @st.composite
    def huge(draw: st.DrawFn) -> bytes:
        kind = draw(st.sampled_from(["arrays", "maps", "header", "oversized", "big-str", "wide"]))
        if kind == "arrays":
            return _nested_arrays(draw(st.integers(100, 100_000)))
        if kind == "maps":
            return _nested_maps(draw(st.integers(100, 50_000)))
        if kind == "header":
            return draw(st.sampled_from(_HUGE_HEADERS)) + draw(st.binary(max_size=8))
        if kind == "oversized":
            return b"\x80" * (M.MAX_MESSAGE_BYTES + draw(st.integers(1, 16)))
        body = _body(draw(st.sampled_from(own)))
        if kind == "big-str":
            strs = [k for k, v in body.items() if isinstance(v, str) and k not in ("v", "type")]
            body[draw(st.sampled_from(strs or ["extra"]))] = draw(st.sampled_from([_BIG_STR, "é" * 600_000]))
        else:  # a map of 1025 entries, an array of 4097
            body["extra"] = draw(st.sampled_from([{str(i): i for i in range(1025)}, list(range(4097))]))
        return _pack(body)

    @st.composite
    def evil(draw: st.DrawFn) -> bytes:
        return _pack(_evil_body(_body(draw(st.sampled_from(own))), draw))

    strategies: list[st.SearchStrategy[tuple[str, bytes]]] = [
        st.tuples(st.just("random-bytes"), st.binary(max_size=256)),
        st.tuples(st.just("truncated"), truncated()),
        st.tuples(st.just("wrong-shape"), wrong_shape()),
        st.tuples(st.just("wrong-version-or-type"), wrong_version_or_type()),
        st.tuples(st.just("huge-or-nested"), huge()),
        st.tuples(st.just("evil-values"), evil()),
    ]
    if entry == "deploy":
        strategies.append(st.tuples(st.just("refused-set"), refused_set_text().map(deploy_request)))
        strategies.append(st.tuples(st.just("valid"), valid_set_text().map(deploy_request)))
    elif entry == "command":
        kinds = st.sampled_from([k for k in CommandKind if k.value != "estop"] + [CommandKind.ESTOP])
        strategies.append(
            st.tuples(st.just("valid"), st.builds(command_request, kinds, st.integers(0, 2**64 - 1)))
        )
    else:
        strategies.append(st.tuples(st.just("valid"), st.sampled_from(encodings)))
    return st.one_of(strategies)


# --------------------------------------------------------------------------- observation
class _LogTap(logging.Handler):
    """Every WARNING-or-worse record; a record with exc_info or at ERROR is a traceback."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[str] = []
        self.tracebacks: list[str] = []
        self.known: Counter[str] = Counter()

    def emit(self, record: logging.LogRecord) -> None:
        text = f"{record.levelname} {record.name}: {record.getMessage()}"
        if record.exc_info:
            text += "\n" + "".join(traceback.format_exception(*record.exc_info))
        self.records.append(text)
        if record.exc_info or record.levelno >= logging.ERROR:
            self.tracebacks.append(text)


@contextlib.contextmanager
def _stderr_tap() -> Iterator[Callable[[], str]]:
    """Send file descriptor 2 (this process's and every child's started inside) to a file;
    yields a reader of what was written so far. Restores fd 2 and echoes it at the end."""
    sys.stderr.flush()
    saved = os.dup(2)
    tmp = tempfile.TemporaryFile()  # noqa: SIM115 - closed in the finally below
    os.dup2(tmp.fileno(), 2)

    def read() -> str:
        sys.stderr.flush()
        tmp.seek(0)
        return tmp.read().decode("utf-8", "replace")

    try:
        yield read
    finally:
        text = read()
        os.dup2(saved, 2)
        os.close(saved)
        tmp.close()
        if text:
            sys.stderr.write(text)
            sys.stderr.flush()


def rss_kib(pid: int | None) -> int:
    """VmRSS of a process, KiB (0 if it is gone)."""
    if pid is None:
        return 0
    try:
        for line in open(f"/proc/{pid}/status", encoding="ascii"):  # noqa: SIM115
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return 0
    return 0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class EntryResult:
    """What one entry's run did and saw."""

    entry: str
    examples: int = 0
    per_class: Counter[str] = field(default_factory=Counter)
    outcomes: Counter[str] = field(default_factory=Counter)
    violations: list[str] = field(default_factory=list)
    known_bugs: Counter[str] = field(default_factory=Counter)
    violation_count: int = 0
    seconds: float = 0.0
    #: RSS, KiB: (this process, the loop process) of a FuzzRig; (harness, loop, daemon) of a
    #: SplitRig
    rss_before: tuple[int, ...] = (0, 0)
    rss_after: tuple[int, ...] = (0, 0)
    ticks_before: int = 0
    ticks_after: int = 0
    revision_before: int = 0
    revision_after: int = 0

    def violate(self, text: str) -> None:
        self.violation_count += 1
        if len(self.violations) < MAX_VIOLATIONS_KEPT:
            self.violations.append(text)


class FuzzRig:
    """A real target (daemon, loop process, node on a loopback port) and a host session.

    While it runs, a keeper thread (harness infrastructure, not fuzz input) sends heartbeats
    and restarts the loop (reset, start) whenever it is not running, so the torque path is
    live; a monitor thread watches the tick count; telemetry is checked as it is published.
    """

    def __init__(
        self, *, stall_bound: float = STALL_BOUND, endpoint: str | None = None, host_session: bool = True
    ) -> None:
        self.stall_bound = stall_bound
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        #: open the host session that sends the inputs here (a SplitRig's target side has none)
        self.host_session = host_session
        self.log = _LogTap()
        self.thread_errors: list[str] = []
        self.stalls: list[str] = []
        self.limits: dict[int, float] = {}
        self.max_tau: dict[int, float] = {}
        self.rows = 0
        self.running_rows = 0
        self.tau_violations: list[str] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._stack = contextlib.ExitStack()
        self._stderr: Callable[[], str] = lambda: ""

    # --- lifecycle ----------------------------------------------------------------
    def __enter__(self) -> FuzzRig:
        try:
            self._open()
        except BaseException:
            self._stack.close()
            raise
        return self

    def _open(self) -> None:
        s = self._stack
        self._stderr = s.enter_context(_stderr_tap())
        root = logging.getLogger()
        root.addHandler(self.log)
        s.callback(root.removeHandler, self.log)
        old_hook = threading.excepthook

        def hook(args: threading.ExceptHookArgs) -> None:
            self.thread_errors.append("".join(traceback.format_exception(args.exc_value)))
            old_hook(args)

        threading.excepthook = hook
        s.callback(setattr, threading, "excepthook", old_hook)
        pset = base_set()
        self.daemon = TargetDaemon(DEVICE, pset)
        self.limits[1] = pset.safety.torque_limit
        self.daemon.start(timeout=START_BOUND)
        s.callback(self.daemon.close)
        self.node = TargetNode(target_config(listen=self.endpoint), DEVICE, self.daemon)
        s.callback(self.node.close)
        self.daemon.publish_telemetry = self._on_telemetry
        self.daemon.publish_event = self.node.publish_event
        self._encoding = zenoh.Encoding(M.ENCODING)
        if self.host_session:
            self.host = zenoh.open(host_config(connect=self.endpoint))
            s.callback(self.host.close)
            self._wait_for_queryables()
        threads = [
            threading.Thread(target=self._keeper, name="fuzz-keeper", daemon=True),
            threading.Thread(target=self._monitor, name="fuzz-monitor", daemon=True),
        ]
        for t in threads:
            t.start()

        def stop_threads() -> None:
            self._stop.set()
            for t in threads:
                t.join(5.0)

        s.callback(stop_threads)

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def _wait_for_queryables(self, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.get("params", None, timeout=2.0)[0] is not None:
                return
        raise RuntimeError(f"the target's params queryable did not answer within {timeout:g} s")

    # --- observation ----------------------------------------------------------------
    @property
    def loop_pid(self) -> int | None:
        return self.daemon.loop.pid

    @property
    def target_device(self) -> Any:
        """The target's ``[device]`` (a deployed set naming none gets this one)."""
        return self.daemon._current[0].device

    @property
    def data_dir(self) -> Any:
        return self.daemon.data_dir

    def loop_alive(self) -> bool:
        return self.daemon.loop.alive()

    def known_logged(self) -> dict[str, int]:
        return dict(self.log.known)

    def ticks(self) -> int:
        ring = self.daemon.loop.ring
        return int(ring.header[TICKS]) if ring is not None else 0

    def rss(self) -> tuple[int, int]:
        """(this process, the loop process) RSS, KiB."""
        return rss_kib(os.getpid()), rss_kib(self.loop_pid)

    def revision(self) -> tuple[int, str]:
        params = self.daemon.params()
        assert params is not None
        return params.revision, params.hash

    def tracebacks(self) -> list[str]:
        """Tracebacks seen so far: logging records, thread exceptions, fd-2 output."""
        out = list(self.log.tracebacks) + list(self.thread_errors)
        text = self._stderr()
        if "Traceback" in text or "Error" in text:
            out.append(text[-4000:])
        return out

    def _on_telemetry(self, batch: M.TelemetryBatch) -> object:
        tau = np.abs(batch.channels["tau_out"])
        rev = batch.channels["revision"]
        state = batch.channels["safety_state"]
        with self._lock:
            self.rows += batch.n
            self.running_rows += int(np.count_nonzero(state == 1))
            for r in np.unique(rev):
                if not math.isfinite(float(r)):
                    self.tau_violations.append(f"seq {batch.seq}: revision channel {r}")
                    continue
                m = float(np.max(tau[rev == r]))
                if not math.isfinite(m):
                    self.tau_violations.append(f"seq {batch.seq}: tau_out {m} at revision {int(r)}")
                    continue
                self.max_tau[int(r)] = max(self.max_tau.get(int(r), 0.0), m)
        return self.node.publish_telemetry(batch)

    def torque_check(self) -> list[str]:
        """Every revision's largest |tau_out| against its torque limit (a revision whose limit
        is unknown is a violation too: it is a set the harness did not see accepted)."""
        with self._lock:
            out = list(self.tau_violations)
            for rev, m in sorted(self.max_tau.items()):
                limit = self.limits.get(rev)
                if limit is None:
                    out.append(f"revision {rev} in telemetry (max |tau_out| {m}) was never accepted")
                elif m > limit * (1 + 1e-12):
                    out.append(f"revision {rev}: max |tau_out| {m!r} > torque_limit {limit!r}")
        return out

    def max_abs_tau(self) -> float:
        with self._lock:
            return max(self.max_tau.values(), default=0.0)

    def _keeper(self) -> None:
        seq = 10**9
        while not self._stop.wait(0.05):
            if not self.daemon.loop.alive():
                return
            try:
                seq += 1
                self.daemon.command(
                    make(Command, kind=CommandKind.HEARTBEAT, host_id=HOST, seq=seq, force=True)
                )
                state = self.daemon.status().state
                if state in ("fault", "estop"):
                    self.daemon.command(
                        make(Command, kind=CommandKind.RESET, host_id=HOST, seq=seq, force=True)
                    )
                if state in ("idle", "fault", "estop"):
                    self.daemon.command(
                        make(Command, kind=CommandKind.START, host_id=HOST, seq=seq, force=True)
                    )
            except Exception:
                self.thread_errors.append("keeper: " + traceback.format_exc())

    def _monitor(self) -> None:
        last, at = self.ticks(), time.monotonic()
        while not self._stop.wait(0.1):
            now, ticks = time.monotonic(), self.ticks()
            if ticks > last:
                last, at = ticks, now
            elif now - at > self.stall_bound and not any("no tick" in s for s in self.stalls[-1:]):
                self.stalls.append(f"no tick for {now - at:.2f} s at tick {ticks}")
            if not self.daemon.loop.alive():
                self.stalls.append("the loop process died")
                return

    # --- requests ----------------------------------------------------------------------
    def get(self, entry: str, payload: bytes | None, timeout: float = GET_TIMEOUT) -> tuple[Any, int]:
        """(the single reply or None, the number of replies) of a get on ``hbox/<id>/<entry>``."""
        kwargs: dict[str, Any] = {"timeout": timeout}
        if payload is not None:
            kwargs["payload"] = payload
            kwargs["encoding"] = self._encoding
        replies = list(self.host.get(f"hbox/{DEVICE}/{entry}", **kwargs))
        return (replies[0] if len(replies) == 1 else None), len(replies)


def _traced_growth(previous: Any, top: int = 12) -> tuple[Any, dict[str, Any]]:
    """This process's Python heap (tracemalloc) now, and what grew since ``previous`` (a
    snapshot, or None: the first call sets the baseline): (the new snapshot, a summary)."""
    import tracemalloc

    snap = tracemalloc.take_snapshot().filter_traces(
        [
            tracemalloc.Filter(False, tracemalloc.__file__),
            tracemalloc.Filter(False, "<frozen importlib._bootstrap*>"),
        ]
    )
    current, peak = tracemalloc.get_traced_memory()
    summary: dict[str, Any] = {"traced_kib": current // 1024, "peak_kib": peak // 1024, "top": []}
    if previous is not None:
        stats = snap.compare_to(previous, "traceback")
        stats.sort(key=lambda st_: st_.size_diff, reverse=True)
        summary["growth_kib"] = sum(st_.size_diff for st_ in stats) // 1024
        summary["top"] = [
            f"{st_.size_diff / 1024:+.1f} KiB in {st_.count_diff:+d} blocks at "
            + " <- ".join(f"{f.filename.rsplit('/', 2)[-1]}:{f.lineno}" for f in st_.traceback)
            for st_ in stats[:top]
        ]
    return snap, summary


def _serve_target(conn: Any, endpoint: str, stall_bound: float, trace_frames: int = 0) -> None:
    """A SplitRig's child process: the target side of a FuzzRig (daemon, node, loop process,
    keeper, monitor, telemetry checks, log and fd-2 taps), answering the harness's questions
    on ``conn`` until told to close. ``trace_frames`` > 0: tracemalloc runs in this process
    (that many frames per allocation) and ``trace`` answers what the Python heap grew by."""
    rig = FuzzRig(stall_bound=stall_bound, endpoint=endpoint, host_session=False)
    snapshot: Any = None
    with rig:
        if trace_frames > 0:
            import tracemalloc

            tracemalloc.start(trace_frames)
        # the set in force as TOML (its [device] is the target's for its whole life)
        conn.send(("ready", rig.daemon._current[0].to_toml(), rig.data_dir))
        while True:
            try:
                what, arg = conn.recv()
            except (EOFError, OSError):
                return
            if what == "close":
                conn.send(("closed", rig.tracebacks()))
                break
            if what == "revision":
                answer: Any = rig.revision()
            elif what == "ticks":
                answer = rig.ticks()
            elif what == "rss":  # (this daemon process, the loop process)
                answer = rig.rss()
            elif what == "trace":  # the Python heap's growth since the last "trace" (or None)
                if trace_frames > 0:
                    snapshot, answer = _traced_growth(snapshot)
                else:
                    answer = None
            elif what == "torque":  # the harness's accepted limits, then the check
                with rig._lock:
                    rig.limits.update(arg)
                answer = rig.torque_check()
            elif what == "state":
                answer = {
                    "tracebacks": rig.tracebacks(),
                    "stalls": list(rig.stalls),
                    "max_tau": rig.max_abs_tau(),
                    "rows": rig.rows,
                    "running_rows": rig.running_rows,
                    "alive": rig.loop_alive(),
                    "known": rig.known_logged(),
                }
            else:
                answer = None
            conn.send((what, answer))


class SplitRig:
    """A FuzzRig with its target side (daemon, node and their threads; the loop process is its
    child) in a process of its own, so that the harness's memory (hypothesis, the inputs, the
    host session) and the daemon's are measured apart. Same interface as FuzzRig for
    :func:`fuzz_entry` and ``run.py``; :meth:`rss` is (harness, loop, daemon)."""

    def __init__(self, *, stall_bound: float = STALL_BOUND, trace_frames: int = 0) -> None:
        self.stall_bound = stall_bound
        #: > 0: tracemalloc in the daemon's process, that many frames (see :meth:`traced`)
        self.trace_frames = trace_frames
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.limits: dict[int, float] = {1: base_set().safety.torque_limit}
        self._lock = threading.Lock()  # the harness's limits (check_wire writes them under it)
        self._pipe_lock = threading.Lock()
        self._stack = contextlib.ExitStack()
        self._last: dict[str, Any] = {}

    def __enter__(self) -> SplitRig:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_serve_target,
            args=(child, self.endpoint, self.stall_bound, self.trace_frames),
            name="fuzz-target",
        )
        self.proc.start()
        try:
            if not self._conn.poll(START_BOUND + 60.0):
                raise RuntimeError(f"the fuzz target process did not start within {START_BOUND + 60.0:g} s")
            _, toml, self.data_dir = self._conn.recv()
            self.target_device = ParameterSet.from_toml(toml).device
            self._stack.callback(self._close_target)
            self.host = zenoh.open(host_config(connect=self.endpoint))
            self._stack.callback(self.host.close)
            self._encoding = zenoh.Encoding(M.ENCODING)
            FuzzRig._wait_for_queryables(self)  # type: ignore[arg-type]
        except BaseException:
            self._stack.close()
            if self.proc.is_alive():
                self.proc.kill()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def _close_target(self) -> None:
        with contextlib.suppress(Exception):
            self._ask("state")
            self._conn.send(("close", None))
            while self._conn.poll(30.0):
                what, answer = self._conn.recv()
                if what == "closed":
                    self._last["closing_tracebacks"] = answer
                    break
        self.proc.join(30.0)
        if self.proc.is_alive():
            self.proc.kill()

    def _ask(self, what: str, arg: Any = None) -> Any:
        with self._pipe_lock:
            self._conn.send((what, arg))
            if not self._conn.poll(60.0):
                raise RuntimeError(f"the fuzz target process did not answer {what!r} within 60 s")
            _, answer = self._conn.recv()
        if what == "state":
            self._last.update(answer)
        return answer

    def _state(self, key: str) -> Any:
        if self.proc.is_alive():
            with contextlib.suppress(Exception):
                self._ask("state")
        return self._last.get(key)

    @property
    def daemon_pid(self) -> int | None:
        return self.proc.pid

    def rss(self) -> tuple[int, ...]:
        """(this harness process, the loop process, the daemon process) RSS, KiB."""
        daemon, loop = self._ask("rss")
        return rss_kib(os.getpid()), loop, daemon

    def traced(self) -> dict[str, Any] | None:
        """The daemon process's Python heap (tracemalloc): KiB traced and peak, and what grew
        since the last call (its top allocation sites); None unless ``trace_frames`` > 0."""
        answer: dict[str, Any] | None = self._ask("trace")
        return answer

    def ticks(self) -> int:
        return int(self._ask("ticks"))

    def revision(self) -> tuple[int, str]:
        rev, digest = self._ask("revision")
        return int(rev), str(digest)

    def tracebacks(self) -> list[str]:
        return list(self._state("tracebacks") or [])

    @property
    def stalls(self) -> list[str]:
        return list(self._state("stalls") or [])

    def torque_check(self) -> list[str]:
        with self._lock:
            limits = dict(self.limits)
        return list(self._ask("torque", limits))

    def max_abs_tau(self) -> float:
        return float(self._state("max_tau") or 0.0)

    @property
    def rows(self) -> int:
        return int(self._state("rows") or 0)

    @property
    def running_rows(self) -> int:
        return int(self._state("running_rows") or 0)

    def loop_alive(self) -> bool:
        return bool(self._state("alive"))

    def known_logged(self) -> dict[str, int]:
        return dict(self._state("known") or {})

    def get(self, entry: str, payload: bytes | None, timeout: float = GET_TIMEOUT) -> tuple[Any, int]:
        return FuzzRig.get(self, entry, payload, timeout)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- checks
def _reply_of(reply: Any, cls: type[Message]) -> tuple[bool, Message | str]:
    """(is an ok reply, the decoded message or a description of what is wrong)."""
    if reply.ok is not None:
        sample = reply.ok
        ok = True
    else:
        sample = reply.err
        ok = False
    data = sample.payload.to_bytes()
    try:
        return ok, (cls if ok else Reply).decode(data)
    except MessageError as exc:
        return ok, f"undecodable {'ok' if ok else 'error'} reply {data[:80]!r}: {exc}"


def _decodes(cls: type[Message], data: bytes) -> Message | None:
    try:
        return cls.decode(data)
    except MessageError:
        return None


def check_wire(rig: FuzzRig | SplitRig, entry: str, kind: str, payload: bytes, result: EntryResult) -> None:
    """Send one payload to a queryable and check the answer and the set in force."""
    where = f"{entry}/{kind} payload {payload[:60]!r}... ({len(payload)} bytes)"
    rev0, hash0 = rig.revision()
    expected: ParameterSet | None = None
    request: Message | None = None
    if entry == "deploy":
        request = _decodes(_deploy_class(), payload)
        if request is not None:
            try:
                expected = ParameterSet.from_toml(
                    request.toml,  # type: ignore[attr-defined]
                    device=rig.target_device,
                    data_dir=rig.data_dir,
                )
            except ParameterError:
                expected = None
    elif entry == "command":
        request = _decodes(Command, payload)
    try:
        reply, n = rig.get(entry, payload)
    except Exception as exc:
        result.violate(f"{where}: get raised {type(exc).__name__}: {exc}")
        return
    if reply is None:
        result.violate(f"{where}: {n} replies, expected exactly 1")
        return
    if entry == "params":
        ok, msg = _reply_of(reply, M.ParamsMessage)
        if not ok or not isinstance(msg, M.ParamsMessage):
            result.violate(f"{where}: params answered {msg!r}")
        elif (msg.revision, msg.hash) != rig.revision():
            result.violate(f"{where}: params answered revision {msg.revision}, not the one in force")
        result.outcomes["ok"] += 1
    else:
        ok, msg = _reply_of(reply, Reply)
        if isinstance(msg, str):
            result.violate(f"{where}: {msg}")
            return
        assert isinstance(msg, Reply)
        if request is None:
            result.outcomes["bad-request"] += 1
            if ok or not msg.message.startswith(f"bad {entry} request"):
                result.violate(
                    f"{where}: an undecodable request got {'ok' if ok else 'error'} {msg.message!r}"
                )
        elif not ok:
            result.violate(f"{where}: a decodable request got an error reply {msg.message!r}")
        else:
            result.outcomes["accepted" if msg.ok else "refused"] += 1
            if entry == "deploy" and msg.ok:
                if expected is None:
                    result.violate(f"{where}: a set from_toml refuses was deployed: {msg!r}")
                else:
                    with rig._lock:
                        rig.limits[int(msg.revision or 0)] = expected.safety.torque_limit
    rev1, hash1 = rig.revision()
    if (rev1, hash1) != (rev0, hash0):
        if entry != "deploy" or expected is None:
            result.violate(f"{where}: revision {rev0} -> {rev1} for a request validation refuses")
        elif rev1 != rev0 + 1 or hash1 != expected.hash:
            result.violate(f"{where}: in force {rev1} {hash1[:12]}, expected {rev0 + 1} {expected.hash[:12]}")


def check_decoders(kind: str, payload: bytes, result: EntryResult) -> None:
    """Every message class's decode and decode_any: a message or MessageError, never more."""
    classes: list[tuple[str, Callable[[bytes], Message]]] = [
        (c.__name__, c.decode) for c in M._REGISTRY.values()
    ]
    classes.append(("decode_any", M.decode_any))
    for name, decode in classes:
        try:
            msg = decode(payload)
        except MessageError:
            result.outcomes["refused"] += 1
            continue
        except BaseException as exc:
            result.violate(f"{name}({kind} {payload[:60]!r}): raised {type(exc).__name__}: {exc}")
            continue
        result.outcomes["decoded"] += 1
        try:
            again = type(msg).decode(msg.encode())
        except BaseException as exc:
            result.violate(f"{name}({kind} {payload[:60]!r}): re-encode failed: {type(exc).__name__}: {exc}")
            continue
        if again != msg:
            result.violate(f"{name}({kind} {payload[:60]!r}): does not round-trip: {msg!r} != {again!r}")


def check_toml(kind: str, text: str, result: EntryResult) -> None:
    """ParameterSet.from_toml: a set or ParameterError, never more; an accepted set round-trips."""
    try:
        pset = ParameterSet.from_toml(text)
    except ParameterError:
        result.outcomes["refused"] += 1
        return
    except BaseException as exc:
        result.violate(f"from_toml({kind} {text[:80]!r}): raised {type(exc).__name__}: {exc}")
        return
    result.outcomes["accepted"] += 1
    try:
        again = ParameterSet.from_toml(pset.to_toml())
    except BaseException as exc:
        result.violate(f"from_toml({kind} {text[:80]!r}): to_toml() is refused: {type(exc).__name__}: {exc}")
        return
    if again.hash != pset.hash:
        result.violate(f"from_toml({kind} {text[:80]!r}): to_toml() does not round-trip the hash")


# --------------------------------------------------------------------------- driver
def fuzz_entry(
    entry: str,
    count: int,
    *,
    rig: FuzzRig | SplitRig | None = None,
    seed: int | None = None,
    derandomize: bool = False,
) -> EntryResult:
    """Run ``count`` generated inputs into ``entry`` (a wire entry needs ``rig``)."""
    if entry not in ENTRIES:
        raise ValueError(f"unknown entry {entry!r} (one of {', '.join(ENTRIES)})")
    if entry in WIRE_ENTRIES and rig is None:
        raise ValueError(f"entry {entry!r} needs a FuzzRig")
    result = EntryResult(entry)
    strategy: st.SearchStrategy[tuple[str, Any]] = (
        toml_inputs() if entry == "toml" else wire_inputs("decoders" if entry == "decoders" else entry)
    )

    def one(case: tuple[str, Any]) -> None:
        kind, data = case
        result.examples += 1
        result.per_class[kind] += 1
        if entry == "toml":
            check_toml(kind, data, result)
        elif entry == "decoders":
            check_decoders(kind, data, result)
        else:
            assert rig is not None
            check_wire(rig, entry, kind, data, result)

    run = settings(
        max_examples=count,
        database=None,
        deadline=None,
        derandomize=derandomize,
        suppress_health_check=list(HealthCheck),
        phases=(Phase.generate,),
        print_blob=False,
    )(given(strategy)(one))
    if seed is not None and not derandomize:
        run = hypothesis_seed(seed)(run)
    if rig is not None:
        result.rss_before = rig.rss()
        result.ticks_before = rig.ticks()
        result.revision_before = rig.revision()[0]
    start = time.monotonic()
    run()
    result.seconds = time.monotonic() - start
    if rig is not None:
        result.rss_after = rig.rss()
        result.ticks_after = rig.ticks()
        result.revision_after = rig.revision()[0]
    return result
