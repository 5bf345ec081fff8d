"""E-stop latency, measured: from the host sending ``estop`` to the loop writing zero torque.

    .venv/bin/python benchmarks/estop/bench.py [--estops 1000] [--switch-interval S] [-o DIR]

A target (:class:`~hapticbox.target.service.TargetDaemon` with its loop in its own process,
realtime clock, 1 kHz, the default set: simulated Haptic Box, open-loop impedance, operator
``hold``) is served by a :class:`~hapticbox.target.net.node.TargetNode` in a child process
listening on loopback; this process is the host (:class:`~hapticbox.host.client.HostClient`).
Two phases, each ``--estops`` e-stops, the host heartbeating all along:

* ``quiet``: nothing else happens;
* ``loaded``: at the same time, a second host in its own process (the same operator's id, so
  it shares the control lease) deploys sets back to back (the thesis sets of deploy/params
  and a slow one, an operator script of 10 000 rows, in turn: each is validated in the daemon
  and compiled in the loop process), floods the ``params`` queryable (no pause between
  queries) and records the 1 kHz telemetry.

Each e-stop: reset, start, a random 0-20 ms pause (so e-stops land at every phase of the tick
and of the deploys), then ``t_send`` = ``time.perf_counter()`` and the ``estop`` query. The loop
stamps the tick that wrote the e-stop's zero torque in its telemetry ring's header
(``ESTOP_AT``, ``time.perf_counter()`` in the loop process: CLOCK_MONOTONIC, one clock for
all processes of the machine); the target's child process answers a bench-only queryable with
it. Reported per phase: p50 / p99 / max of send → zero torque written, of send → reply back
at the host, and, as the same run's baseline, of the bare zenoh query round trip between the
same two processes (the stamp query: a plain queryable that replies at once); and the deploys'
own durations in the loaded phase.

Writes DIR/results.md and DIR/results.json.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import random
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
STAMP_KEY = "bench/estop/stamp"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _target(endpoint: str, switch_interval: float | None, ready: Any, stop: Any) -> None:
    import zenoh
    from hapticbox.common.netconfig import target_config
    from hapticbox.common.params import ParameterSet
    from hapticbox.target.loop.telemetry import ESTOP_AT, ESTOPS
    from hapticbox.target.net.node import TargetNode
    from hapticbox.target.service import TargetDaemon

    if switch_interval is not None:
        sys.setswitchinterval(switch_interval)
    daemon = TargetDaemon("bench", ParameterSet.default(), realtime=True)
    daemon.start()
    node = TargetNode(target_config(listen=[endpoint]), "bench", daemon)
    daemon.publish_telemetry = node.publish_telemetry
    daemon.publish_event = node.publish_event
    header = daemon.loop.ring.header

    def stamp(query: zenoh.Query) -> None:
        query.reply(STAMP_KEY, json.dumps([float(header[ESTOPS]), float(header[ESTOP_AT])]).encode())

    q = node._session.declare_queryable(STAMP_KEY, stamp)
    ready.set()
    stop.wait()
    q.undeclare()
    node.close()
    daemon.close()


def _stamp(session: Any) -> tuple[int, float]:
    for reply in session.get(STAMP_KEY, timeout=2.0):
        if reply.ok is not None:
            n, at = json.loads(reply.ok.payload.to_bytes())
            return int(n), float(at)
    raise RuntimeError("no e-stop stamp from the target")


def _slow_set(rows: int = 10_000) -> str:
    """A set whose validation takes long: an operator script of the most rows a set may carry
    (about 150 kB of TOML, parsed in the daemon and again in the loop process)."""
    t = ", ".join(f"{i * 0.001:.3f}" for i in range(rows))
    theta = ", ".join(f"{0.1 * (i % 100) / 100:.4f}" for i in range(rows))
    return (
        'name = "slow-deploy"\n[sim.operator]\nscript = "csv"\n'
        f"[sim.operator.rows]\nt = [{t}]\ntheta = [{theta}]\n"
    )


def _load(endpoint: str, started: Any, stop: Any, out: Any) -> None:
    """A second host, in its own process: back-to-back deploys, a params flood, a recording."""
    from hapticbox.common.netconfig import host_config
    from hapticbox.common.params import ParameterSet
    from hapticbox.host.client import HostClient

    client = HostClient(host_config(connect=[endpoint]), host_id="bench")  # the same operator's 2nd host
    sets = [ParameterSet.load(p).to_toml() for p in sorted((REPO / "deploy" / "params").glob("*.toml"))]
    sets.append(_slow_set())
    deploy_s: list[float] = []
    counts = {"params": 0, "telemetry": 0, "deploys_refused": 0}

    def deployer() -> None:
        i = 0
        while not stop.is_set():
            t0 = time.perf_counter()
            reply = client.deploy("bench", sets[i % len(sets)], timeout=30.0)
            deploy_s.append(time.perf_counter() - t0)
            counts["deploys_refused"] += not reply.ok
            i += 1

    def flooder() -> None:
        while not stop.is_set():
            client.get_params("bench", timeout=5.0)
            counts["params"] += 1

    def on_batch(batch: Any) -> None:
        counts["telemetry"] += 1

    sub = client.subscribe_telemetry("bench", on_batch)
    threads = [threading.Thread(target=f, daemon=True) for f in (deployer, flooder)]
    for t in threads:
        t.start()
    while not deploy_s or not counts["params"] or not counts["telemetry"]:
        time.sleep(0.01)  # every kind of load is flowing before the e-stops begin
    started.set()
    stop.wait()
    for t in threads:
        t.join(30.0)
    sub.close()
    client.close()
    out.send({"deploys": len(deploy_s), "deploy_duration": _dist(deploy_s), **counts})


def _dist(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs) * 1e3
    return {"p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}


def _phase(client: Any, endpoint: str, n: int, loaded: bool, seed: int) -> dict[str, Any]:
    rng = random.Random(seed)
    session = client._session
    ctx = multiprocessing.get_context("spawn")
    loader = None
    if loaded:
        started, stop = ctx.Event(), ctx.Event()
        mine, theirs = ctx.Pipe()
        loader = ctx.Process(target=_load, args=(endpoint, started, stop, theirs))
        loader.start()
        if not started.wait(120.0):
            raise RuntimeError("the load did not start")
    to_zero: list[float] = []
    to_reply: list[float] = []
    baseline: list[float] = []  # round trips of the bare zenoh stamp query, same two processes
    n0, _ = _stamp(session)
    for k in range(1, n + 1):
        client.command("bench", "reset")
        client.command("bench", "start")
        time.sleep(rng.uniform(0.0, 0.02))
        t_send = time.perf_counter()
        client.command("bench", "estop", timeout=10.0)
        to_reply.append(time.perf_counter() - t_send)
        for _ in range(10_000):
            t_ask = time.perf_counter()
            count, at = _stamp(session)
            baseline.append(time.perf_counter() - t_ask)
            if count >= n0 + k:
                break
            time.sleep(0.001)
        else:
            raise RuntimeError(f"e-stop {k} never reached the loop")
        to_zero.append(at - t_send)
    out: dict[str, Any] = {
        "estops": n,
        "send_to_zero": _dist(to_zero),
        "send_to_reply": _dist(to_reply),
        "bare_query_round_trip": _dist(baseline),
    }
    if loader is not None:
        stop.set()
        out.update(mine.recv())
        loader.join(30.0)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--estops", type=int, default=1000)
    ap.add_argument("--switch-interval", type=float, help="the target process's GIL switch interval, s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-o", "--out", type=Path, default=REPO / "benchmarks" / "estop" / "results")
    args = ap.parse_args()
    from hapticbox.common.netconfig import host_config
    from hapticbox.host.client import HostClient

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    ctx = multiprocessing.get_context("spawn")
    ready, stop = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_target, args=(endpoint, args.switch_interval, ready, stop))
    proc.start()
    if not ready.wait(60.0):
        raise RuntimeError("the target did not start")
    client = HostClient(host_config(connect=[endpoint]), host_id="bench")
    try:
        client.start_heartbeat("bench", 0.05)
        results = {
            "switch_interval_s": args.switch_interval if args.switch_interval is not None else 0.005,
            "quiet": _phase(client, endpoint, args.estops, False, args.seed),
            "loaded": _phase(client, endpoint, args.estops, True, args.seed + 1),
        }
    finally:
        client.close()
        stop.set()
        proc.join(30.0)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    lines = [
        f"E-stop latency, {args.estops} e-stops per phase, target GIL switch interval "
        f"{results['switch_interval_s'] * 1e3:g} ms (`{' '.join(sys.argv)}`); p50 / p99 / max, ms.",
        "",
        "| phase | send → zero torque | send → reply | bare zenoh query round trip (baseline) |",
        "|---|---|---|---|",
    ]
    for phase in ("quiet", "loaded"):
        r = results[phase]
        cells = [
            f"{d['p50_ms']:.2f} / {d['p99_ms']:.2f} / {d['max_ms']:.2f}"
            for d in (r["send_to_zero"], r["send_to_reply"], r["bare_query_round_trip"])
        ]
        lines.append(f"| {phase} | {' | '.join(cells)} |")
    ld = results["loaded"]
    if ld.get("deploy_duration"):
        d = ld["deploy_duration"]
        lines += [
            "",
            f"Loaded phase: {ld['deploys']} deploys ({ld['deploys_refused']} refused), each "
            f"{d['p50_ms']:.0f} / {d['p99_ms']:.0f} / {d['max_ms']:.0f} ms (p50 / p99 / max); "
            f"{ld['params']} params queries; {ld['telemetry']} telemetry batches recorded.",
        ]
    (args.out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
