"""How soon a dead lease holder loses the control lease: SIGKILL of a host process that holds it
→ the target's "lost the control lease" event, ms (p50 and max over N kills).

    .venv/bin/python benchmarks/lease/release.py [N]     (default 20)

Target: a TargetDaemon with its loop on a thread (default set, virtual clock) and a TargetNode on
loopback TCP, in this process; host: a child process with a HostClient that takes the lease with
one heartbeat and waits. Before the liveliness-bound lease, the release came by silence, 2 s
after the holder's last word.
"""

from __future__ import annotations

import queue
import signal
import socket
import subprocess
import sys
import textwrap
import time

import zenoh
from hapticbox.common.messages import Event
from hapticbox.common.netconfig import target_config
from hapticbox.common.params import ParameterSet
from hapticbox.target.net import TargetNode
from hapticbox.target.service import TargetDaemon

HOST = textwrap.dedent(
    """
    import sys
    from hapticbox.common.netconfig import host_config
    from hapticbox.host.client import HostClient
    c = HostClient(host_config(connect=[sys.argv[1]]), host_id="alice")
    c.command("m", "heartbeat")
    print("held", flush=True)
    sys.stdin.read()
    """
)


def main() -> int:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    daemon = TargetDaemon("m", ParameterSet.default(), realtime=False, in_process=True)
    events: queue.SimpleQueue[tuple[float, Event]] = queue.SimpleQueue()
    daemon.publish_event = lambda e: events.put((time.perf_counter(), e))
    session = zenoh.open(target_config(listen=endpoint))
    node = TargetNode(session, "m", daemon)
    daemon.start()
    out: list[float] = []
    try:
        for _ in range(n):
            p = subprocess.Popen(
                [sys.executable, "-c", HOST, endpoint],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
            assert p.stdout is not None
            if p.stdout.readline().strip() != "held":
                raise SystemExit("the host process did not take the lease")
            while not events.empty():
                events.get()
            t0 = time.perf_counter()
            p.send_signal(signal.SIGKILL)
            while True:
                t, e = events.get(timeout=10)
                if "lost the control lease" in e.detail:
                    break
            out.append((t - t0) * 1e3)
            p.wait()
    finally:
        node.close()
        session.close()  # type: ignore[no-untyped-call]
        daemon.close()
    out.sort()
    print(f"n={len(out)} p50={out[len(out) // 2]:.2f} ms max={out[-1]:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
