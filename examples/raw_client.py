"""A hapticbox host in plain Zenoh and msgpack: no hapticbox import, only docs/protocol.md.

It connects to a target (``hbox-target``) as a Zenoh client, with multicast
scouting off, and, printing each step:

1. lists the targets on the network (their liveliness tokens ``hbox/*/alive``);
2. reads one status (``hbox/<id>/status``);
3. reads the parameter set in force (query on ``hbox/<id>/params``);
4. shows a refused request: a command with the wrong schema version gets a
   ``reply_err`` whose payload is a ``reply`` message;
5. records 2 s of telemetry (``hbox/<id>/telemetry``), decodes the batches into
   one array per channel and reports gaps in the batches' ``seq``;
6. starts the target (a ``start`` command, then heartbeats until the status
   says ``running``) and e-stops it, then waits for the status to say ``estop``,
   and gives the control lease back (``release``; docs/protocol.md section 6.4).

Commands go to ``hbox/<id>/command/<host>`` and the e-stop to ``hbox/<id>/estop/<host>``,
the key naming the sender (docs/protocol.md section 2), and before the first one the client declares its
host token ``hbox/<id>/host/<host>/<zid>``, so the target releases its lease at
once if this process dies. Status and telemetry are taken only from the session
that answered the params query (each sample's attachment is its publisher's zid;
section 6.5).

The target is left e-stopped: ``reset`` it (``hbox reset``) to use it again.

Run::

    python examples/raw_client.py --connect tcp/127.0.0.1:7447 [--target ID]

Every wait is bounded; the exit status is 0 when every step worked, 1 if one
failed (its line says why), 2 on a usage error.
"""

from __future__ import annotations

import argparse
import queue
import sys
import threading
import time
from array import array
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, Final

import msgpack
import zenoh

SCHEMA_VERSION: Final = 2
ENCODING: Final = "application/msgpack"
ROOT: Final = "hbox"
HOST_ID: Final = "raw-client"
REQUEST_TIMEOUT: Final = 5.0  # s, each query
WAIT_TIMEOUT: Final = 10.0  # s, each wait for a status, a state or the first telemetry batch
HEARTBEAT_PERIOD: Final = 0.1  # s, well under the default safety.heartbeat_timeout (0.5 s)


class StepError(Exception):
    """A step failed; the text says why."""


# --- messages: plain dicts on the wire ------------------------------------------------


def encode(tag: str, **fields: object) -> bytes:
    """A message: one msgpack map, the header (``v``, ``type``) then the fields."""
    data: bytes = msgpack.packb({"v": SCHEMA_VERSION, "type": tag, **fields}, use_bin_type=True)
    return data


def decode(data: bytes, tag: str) -> dict[str, Any]:
    """The fields of a message of type ``tag``; StepError on anything else."""
    try:
        body = msgpack.unpackb(data, raw=False)
    except Exception as exc:
        raise StepError(f"not msgpack: {exc}") from None
    if not isinstance(body, dict):
        raise StepError(f"expected a msgpack map, got {type(body).__name__}")
    if body.get("v") != SCHEMA_VERSION:
        raise StepError(f"unsupported schema version {body.get('v')!r} (expected {SCHEMA_VERSION})")
    if body.get("type") != tag:
        raise StepError(f"expected a {tag!r} message, got {body.get('type')!r}")
    return body


def key(device_id: str, topic: str) -> str:
    return f"{ROOT}/{device_id}/{topic}"


# --- zenoh --------------------------------------------------------------------------


def open_session(endpoint: str) -> zenoh.Session:
    """A client session of ``endpoint``: listens on nothing, multicast scouting off."""
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", f'["{endpoint}"]')
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def list_targets(session: zenoh.Session, timeout: float = 2.0) -> list[str]:
    """Ids of the targets whose liveliness token ``hbox/<id>/alive`` is visible."""
    ids: set[str] = set()
    for reply in session.liveliness().get(f"{ROOT}/*/alive", timeout=timeout):
        if reply.ok is None:
            continue
        parts = str(reply.ok.key_expr).split("/")
        if len(parts) == 3 and parts[0] == ROOT and parts[2] == "alive":
            ids.add(parts[1])
    return sorted(ids)


def request(session: zenoh.Session, key_expr: str, payload: bytes | None, tag: str) -> dict[str, Any]:
    """One query; the first ``ok`` reply decoded as ``tag``. StepError on an error reply or none."""
    if payload is None:
        replies = list(session.get(key_expr, timeout=REQUEST_TIMEOUT))
    else:
        replies = list(
            session.get(key_expr, payload=payload, encoding=zenoh.Encoding(ENCODING), timeout=REQUEST_TIMEOUT)
        )
    if not replies:
        raise StepError(f"{key_expr}: no queryable matched (no such target)")
    errors: list[str] = []
    for reply in replies:
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes(), tag)
        errors.append(error_text(reply))
    raise StepError(f"{key_expr}: error reply: {'; '.join(errors)}")


def target_source(session: zenoh.Session, device_id: str) -> str:
    """The zid of the one session that answers the target's params query (section 6.5): its
    publications' attachment. StepError when none or several answer."""
    replies = list(
        session.get(
            key(device_id, "params"),
            timeout=REQUEST_TIMEOUT,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
    )
    zids = {str(r.replier_id.zid) for r in replies if r.ok is not None and r.replier_id is not None}
    if len(zids) != 1:
        raise StepError(f"{len(zids)} sessions answer {key(device_id, 'params')}: expected the target alone")
    return zids.pop()


def from_source(sample: zenoh.Sample, source: str) -> bool:
    """Whether ``sample`` was published by the target's session (its attachment is the zid)."""
    att = sample.attachment
    if att is None or att.to_bytes().decode("utf-8", "replace") != source:
        raise StepError(
            f"two sessions publish for the target on {sample.key_expr}: "
            f"{att.to_bytes()[:32] if att is not None else 'no attachment'!r}, not {source[:12]}"
        )
    return True


def error_text(reply: zenoh.Reply) -> str:
    """The text of an error reply: a ``reply`` message's ``message``, or zenoh's own text."""
    data = reply.err.payload.to_bytes() if reply.err is not None else b""
    try:
        return str(decode(data, "reply")["message"])
    except StepError:
        return data.decode("utf-8", "replace")  # e.g. "Timeout" when the target did not answer


class Command:
    """Sends commands on this host's own key, numbering them (``seq``) from 1; holds the host
    token while it lives."""

    def __init__(self, session: zenoh.Session, device_id: str) -> None:
        self.session = session
        self.key = f"{key(device_id, 'command')}/{HOST_ID}"
        self.estop_key = key(device_id, "estop")
        self.seq = 0
        # the lease follows this token: the target releases it when this session goes
        self.token = session.liveliness().declare_token(f"{key(device_id, 'host')}/{HOST_ID}/{session.zid()}")

    def __call__(self, kind: str) -> dict[str, Any]:
        self.seq += 1
        payload = encode("command", kind=kind, host_id=HOST_ID, seq=self.seq, force=False)
        # an e-stop has its own queryable, on this host's own key (hbox/<id>/estop/<host>)
        where = f"{self.estop_key}/{HOST_ID}" if kind == "estop" else self.key
        reply = request(self.session, where, payload, "reply")
        if not reply["ok"]:
            raise StepError(f"{kind} refused: {reply['message']} {reply['errors']}")
        return reply


@contextmanager
def subscribed(
    session: zenoh.Session, key_expr: str, on_sample: Callable[[zenoh.Sample], object]
) -> Iterator[None]:
    sub = session.declare_subscriber(key_expr, on_sample)
    try:
        yield
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]


def qos(sample: zenoh.Sample) -> str:
    """The QoS a sample arrived with, e.g. ``priority DATA, congestion DROP, express off``."""
    priority = str(sample.priority).rpartition(".")[2]
    congestion = str(sample.congestion_control).rpartition(".")[2]
    return f"priority {priority}, congestion {congestion}, express {'on' if sample.express else 'off'}"


# --- steps --------------------------------------------------------------------------


def read_status(session: zenoh.Session, device_id: str, source: str) -> dict[str, Any]:
    got: queue.Queue[zenoh.Sample] = queue.Queue()
    with subscribed(session, key(device_id, "status"), got.put):
        try:
            sample = got.get(timeout=WAIT_TIMEOUT)
        except queue.Empty:
            raise StepError(f"no status within {WAIT_TIMEOUT:g} s") from None
    from_source(sample, source)
    status = decode(sample.payload.to_bytes(), "status")
    loop = status["loop"]
    print(
        f"status: {status['device_id']} state={status['state']} revision={status['revision']} "
        f"hash={status['param_hash'][:12]} faults={status['faults']} ticks={loop['ticks']} "
        f"misses={loop['misses']} lateness_p99={loop['lateness_p99'] * 1e6:.0f}us "
        f"t={status['t']:.3f}s ({qos(sample)})"
    )
    return status


def read_params(session: zenoh.Session, device_id: str) -> None:
    params = request(session, key(device_id, "params"), None, "params")
    first = next((line for line in params["toml"].splitlines() if line.strip()), "")
    print(
        f"params: revision={params['revision']} hash={params['hash'][:12]} "
        f"toml={len(params['toml'])} characters, first line {first!r}"
    )


def show_refusal(session: zenoh.Session, device_id: str) -> None:
    bad: bytes = msgpack.packb(
        {"v": SCHEMA_VERSION + 1, "type": "command", "kind": "heartbeat", "host_id": HOST_ID, "seq": 0}
    )
    replies = list(
        session.get(
            f"{key(device_id, 'command')}/{HOST_ID}",
            payload=bad,
            encoding=zenoh.Encoding(ENCODING),
            timeout=REQUEST_TIMEOUT,
        )
    )
    if len(replies) != 1 or replies[0].err is None:
        raise StepError(f"a command of schema version {SCHEMA_VERSION + 1} was not refused")
    print(f"refused: v={SCHEMA_VERSION + 1} command -> reply_err {error_text(replies[0])!r}")


def decode_channels(raw: dict[str, bytes], n: int) -> dict[str, array[float]]:
    """Each channel's raw little-endian float64 bytes as an ``array('d')`` of ``n`` values."""
    out: dict[str, array[float]] = {}
    for name, data in raw.items():
        column = array("d")
        column.frombytes(data)
        if sys.byteorder == "big":
            column.byteswap()
        if len(column) != n:
            raise StepError(f"telemetry channel {name!r}: {len(column)} values, expected n = {n}")
        out[name] = column
    return out


def record(session: zenoh.Session, device_id: str, seconds: float, source: str) -> None:
    """Telemetry for ``seconds`` of wall time after the first batch: per-channel arrays, gaps."""
    batches: queue.Queue[zenoh.Sample] = queue.Queue()
    channels: dict[str, array[float]] = {}
    gaps: list[tuple[int, int]] = []  # (first missing seq, how many)
    first_seq: int | None = None
    next_seq: int | None = None
    n_batches = 0
    sample_qos = ""
    with subscribed(session, key(device_id, "telemetry"), batches.put):
        try:
            first = batches.get(timeout=WAIT_TIMEOUT)
        except queue.Empty:
            raise StepError(f"no telemetry within {WAIT_TIMEOUT:g} s") from None
        deadline = time.monotonic() + seconds
        sample: zenoh.Sample | None = first
        while sample is not None:
            from_source(sample, source)
            sample_qos = qos(sample)
            batch = decode(sample.payload.to_bytes(), "telemetry")
            seq, n = int(batch["seq"]), int(batch["n"])
            columns = decode_channels(batch["channels"], n)
            if "seq" in columns and n and (columns["seq"][0] != seq or columns["seq"][-1] != seq + n - 1):
                raise StepError(f"batch seq {seq}: its 'seq' channel says {columns['seq'][0]:.0f}")
            if first_seq is None:
                first_seq = seq
            elif next_seq is not None and seq != next_seq:
                gaps.append((next_seq, seq - next_seq))
            next_seq = seq + n
            for name, column in columns.items():
                channels.setdefault(name, array("d")).extend(column)
            n_batches += 1
            left = deadline - time.monotonic()
            try:
                sample = batches.get(timeout=left) if left > 0 else None
            except queue.Empty:
                sample = None
    if first_seq is None or next_seq is None:  # pragma: no cover - the first batch was decoded
        raise StepError("no telemetry batch decoded")
    t = channels.get("t", array("d"))
    span = t[-1] - t[0] if len(t) > 1 else 0.0
    total = next_seq - first_seq
    print(
        f"telemetry: {len(t)} samples in {n_batches} batches, seq {first_seq}..{next_seq - 1}, "
        f"{len(channels)} channels, {span:.3f} s of device time ({sample_qos})"
    )
    print(f"telemetry channels: {' '.join(channels)}")
    if gaps:
        lost = sum(k for _, k in gaps)
        where = ", ".join(f"{s}..{s + k - 1}" for s, k in gaps[:10])
        print(f"telemetry gaps: {len(gaps)} ({lost} of {total} samples lost): {where}")
    else:
        print(f"telemetry gaps: none ({total} samples, seq continuous)")


class StatusWatch:
    """Every status of a target; :meth:`wait_state` waits for one with the given state."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self.latest: dict[str, Any] | None = None

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            status = decode(sample.payload.to_bytes(), "status")
        except StepError:
            return
        with self._cond:
            self.latest = status
            self._cond.notify_all()

    def wait_state(
        self, state: str, timeout: float, every: Callable[[], object] | None = None, period: float = 0.1
    ) -> dict[str, Any]:
        """The first status in ``state`` within ``timeout`` s; ``every()`` is called each ``period`` s."""
        deadline = time.monotonic() + timeout
        while True:
            with self._cond:
                latest = self.latest
                if latest is not None and latest["state"] == state:
                    return latest
                left = deadline - time.monotonic()
                if left <= 0:
                    seen = latest["state"] if latest is not None else "no status"
                    raise StepError(f"the status did not say {state!r} within {timeout:g} s (last: {seen})")
                self._cond.wait(min(left, period))
            if every is not None:
                every()


def start_then_estop(session: zenoh.Session, device_id: str) -> None:
    command = Command(session, device_id)
    watch = StatusWatch()
    events: list[dict[str, Any]] = []
    estop_seen = threading.Event()  # the target's own event for the change of safety state

    def on_event(sample: zenoh.Sample) -> None:
        try:
            event = decode(sample.payload.to_bytes(), "event")
        except StepError:
            return
        events.append({**event, "qos": qos(sample)})
        if event["kind"] == "estop" and not str(event["detail"]).startswith("from "):
            estop_seen.set()

    with (
        subscribed(session, key(device_id, "status"), watch.on_sample),
        subscribed(session, key(device_id, "events"), on_event),
    ):
        reply = command("start")
        print(f"start: ok={reply['ok']} revision={reply['revision']} message={reply['message']!r}")
        # without a heartbeat the target's watchdog would ramp it down after heartbeat_timeout
        status = watch.wait_state("running", WAIT_TIMEOUT, every=lambda: command("heartbeat"))
        print(
            f"running: state={status['state']} faults={status['faults']} (heartbeats sent: {command.seq - 1})"
        )
        reply = command("estop")
        print(f"estop: ok={reply['ok']} revision={reply['revision']} message={reply['message']!r}")
        status = watch.wait_state("estop", WAIT_TIMEOUT)
        print(f"status after estop: state={status['state']} faults={status['faults']}")
        # the state-change event comes from the telemetry pump, after the command's own
        if not estop_seen.wait(WAIT_TIMEOUT):
            raise StepError(f"no estop state-change event within {WAIT_TIMEOUT:g} s")
        # give the control lease up, so another host need not wait for it to lapse
        reply = command("release")
        print(f"release: ok={reply['ok']} message={reply['message']!r}")
    for event in events:
        print(f"event: kind={event['kind']} detail={event['detail']!r} t={event['t']:.3f}s ({event['qos']})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the target's (or router's) endpoint")
    parser.add_argument("--target", help="device id (default: the only target on the network)")
    parser.add_argument("--seconds", type=float, default=2.0, help="telemetry to record, s (default 2)")
    args = parser.parse_args(argv)
    if not 0 < args.seconds <= 60:
        parser.error("--seconds must be in (0, 60]")
    try:
        session = open_session(args.connect)
    except zenoh.ZError as exc:
        print(f"error: cannot connect to {args.connect}: {exc}", file=sys.stderr)
        return 1
    try:
        targets = list_targets(session)
        print(f"targets: {' '.join(targets) or '(none)'}")
        if args.target is not None:
            device_id = args.target
            if device_id not in targets:
                raise StepError(f"no target {device_id!r} on the network")
        elif len(targets) == 1:
            device_id = targets[0]
        else:
            raise StepError(f"{len(targets)} targets: name one with --target")
        source = target_source(session, device_id)
        print(f"source: the target's session is {source}")
        read_status(session, device_id, source)
        read_params(session, device_id)
        show_refusal(session, device_id)
        record(session, device_id, args.seconds, source)
        start_then_estop(session, device_id)
    except StepError as exc:
        print(f"error: {exc}", flush=True)
        return 1
    finally:
        session.close()  # type: ignore[no-untyped-call]
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
