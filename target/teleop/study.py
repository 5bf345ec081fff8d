"""A delay study of the couplings: two simulated targets, each cell run and measured.

``python -m hapticbox.target.teleop.study [--seconds S] [--delays 0,0.01,0.05,0.2]
[--losses 0,0.05]`` starts two :class:`~hapticbox.target.service.TargetDaemon` s (loops in
their own processes, realtime clock, 1 kHz) with their :class:`~hapticbox.target.net.node.
TargetNode` s on loopback Zenoh (multicast scouting off), the leader's simulated hand on the
``demo`` script, the follower's knob free but for a wall (``sim.wall``: at 0.3 rad, K_w = 50
N·m/rad), and for every cell (architecture × passivity × round-trip delay × loss) deploys,
runs both for ``--seconds``, stops, and prints a Markdown table row:

* **stable**: no safety fault on either side (``loop.overrun_storm`` is 500 ticks here:
  the velocity limit, a limit cycle at the torque
  limit, ...) and the written torque not at ≥ 95 % of the limit for more than 5 % of the run;
* **tracking RMS**: θ_F − θ_L as the follower received it (rad), in free motion (the
  follower's knob more than 0.05 rad away from the wall);
* **contact force error**: RMS of τ_L − F_F on the leader's rows while the follower's
  reported interaction torque is in contact (|F_F| > 0.05 N·m): what the leader's hand feels
  against what the wall does to the follower (N·m; the follower's F as received);
* **channel energy**: Σ E_out − Σ E_in over both sides at the end (J; > 0: generated);
* **round trip measured**: the median of the leader's ``round_trip`` channel (ms, on its
  device clock: the delay line's plus zenoh's, the daemons' threads' and a tick each side).

``nan`` in a column: no tick qualified (no free motion, or no contact torque above 0.05 N·m
reached the leader).

A study tool for BENCHMARKS.md "Teleoperation", not part of the target's run time.
"""

from __future__ import annotations

import argparse
import socket
import threading
import time
from typing import Any

import numpy as np
from hapticbox.common.messages import Command, CommandKind, Event, TelemetryBatch
from hapticbox.common.netconfig import target_config
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import Fault
from hapticbox.target.net.node import TargetNode
from hapticbox.target.service import TargetDaemon

WALL = 0.3
#: the loops' overrun storm, ticks: 0.5 s, so that a loaded machine's stalls (a few ms) do not
#: end a cell as a fault (misses are still counted in telemetry; instability is what is studied)
OVERRUN_STORM = 500


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


class _Side:
    def __init__(self, device_id: str, pset: ParameterSet, listen: int, connect: int | None) -> None:
        self.daemon = TargetDaemon(device_id, pset, realtime=True)
        self.batches: list[TelemetryBatch] = []
        self.cond = threading.Condition()
        self.running = 0
        self.state = -1.0
        self.daemon.publish_telemetry = self._batch
        self.daemon.publish_event = self._event
        self.daemon.start()
        config = target_config(
            listen=[f"tcp/127.0.0.1:{listen}"], connect=[f"tcp/127.0.0.1:{connect}"] if connect else None
        )
        self.node = TargetNode(config, device_id, self.daemon)
        self.n = 0

    def _batch(self, b: TelemetryBatch) -> None:
        st = b.channels["safety_state"]
        with self.cond:
            self.batches.append(b)
            self.running += int(np.count_nonzero(st == 1.0))
            self.state = float(st[-1])
            self.cond.notify_all()

    def _event(self, e: Event) -> None:
        pass

    def command(self, kind: CommandKind) -> None:
        self.n += 1
        self.daemon.command(Command(kind, "study", self.n))

    def settle(self, states: tuple[float, ...], timeout: float = 5.0) -> bool:
        """Wait until this side's safety state is one of ``states``."""
        with self.cond:
            return self.cond.wait_for(lambda: self.state in states, timeout)

    def take(self) -> dict[str, np.ndarray]:
        with self.cond:
            bs, self.batches = self.batches, []
        return {k: np.concatenate([b.channels[k] for b in bs]) for k in bs[0].channels}

    def close(self) -> None:
        self.daemon.close()
        self.node.close(timeout=0.5)


def _set(peer: str, role: str, script: str, wall: bool, teleop: dict[str, Any], mode: str) -> ParameterSet:
    return ParameterSet.from_dict(
        {
            "loop": {"overrun_storm": OVERRUN_STORM},
            "controller": {"mode": f"teleop-{mode}"},
            "safety": {"watchdog": False},
            "teleop": {"peer": peer, "role": role, **teleop},
            "sim": {"operator": {"script": script}, "wall": {"enabled": wall, "angle": WALL}},
        }
    )


def _cell(lead: _Side, foll: _Side, seconds: float) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    lead.take()
    foll.take()
    r0 = (lead.running, foll.running)
    for s in (foll, lead):
        s.command(CommandKind.START)
    n = round(seconds * 1000)
    with lead.cond:
        lead.cond.wait_for(
            lambda: (
                (lead.running - r0[0] >= n and foll.running - r0[1] >= n)
                or lead.state >= 3
                or foll.state >= 3
            ),
            3 * seconds + 10,
        )
    for s in (lead, foll):
        s.command(CommandKind.STOP)
    for s in (lead, foll):
        s.settle((0.0, 3.0, 4.0))
    out = []
    for s in (lead, foll):
        rows = s.take()
        ran = rows["safety_state"] == 1.0
        faulted = bool(np.any(rows["safety_state"] >= 3))
        codes = rows["fault"][np.isfinite(rows["fault"]) & (rows["fault"] > 0)]
        out.append(
            {
                **{k: v[ran] for k, v in rows.items()},
                "faulted": np.array([faulted]),
                "codes": np.unique(codes),
            }
        )
        if faulted:
            s.command(CommandKind.RESET)
            s.settle((0.0,))
    return out[0], out[1]


def metrics(lead: dict[str, np.ndarray], foll: dict[str, np.ndarray], limit: float) -> dict[str, Any]:
    """The cell's figures (see the module doc)."""
    faulted = bool(lead["faulted"][0] or foll["faulted"][0])
    sat = max(
        float(np.mean(np.abs(r["tau_out"]) >= 0.95 * limit)) if len(r["tau_out"]) else 0.0
        for r in (lead, foll)
    )
    free = (foll["position"] < WALL - 0.05) & (foll["coupling_gain"] == 1.0)
    err = foll["position"][free] - foll["theta_ref"][free]
    contact = (np.abs(lead["peer_force"]) > 0.05) & (lead["coupling_gain"] == 1.0)
    ferr = lead["tau_cmd"][contact] - lead["peer_force"][contact]
    energy = sum(
        float(r["channel_energy_out"][-1] - r["channel_energy_in"][-1]) for r in (lead, foll) if len(r["t"])
    )
    why = ", ".join(
        f"{side}: {Fault(int(c)).name.lower()}" for side, r in (("L", lead), ("F", foll)) for c in r["codes"]
    )
    return {
        "why": why,
        "stable": float(not faulted and sat <= 0.05),
        "faulted": float(faulted),
        "tracking": float(np.sqrt(np.mean(err**2))) if err.size else float("nan"),
        "force": float(np.sqrt(np.mean(ferr**2))) if ferr.size else float("nan"),
        "energy": energy,
        "rtt": float(np.nanmedian(lead["round_trip"])) if len(lead["t"]) else float("nan"),
        "seconds": len(lead["t"]) / 1000.0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hapticbox.target.teleop.study", description=__doc__)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--delays", default="0,0.01,0.05,0.2")
    ap.add_argument("--losses", default="0,0.05")
    ap.add_argument("--architectures", default="position-position,position-force")
    args = ap.parse_args(argv)
    delays = [float(x) for x in args.delays.split(",")]
    losses = [float(x) for x in args.losses.split(",")]
    pl, pf = _port(), _port()
    base = {"coupling_stiffness": 2.0, "coupling_damping": 0.02}
    lead = _Side(
        "study-lead", _set("study-foll", "leader", "demo", False, base, "position-position"), pl, None
    )
    foll = _Side(
        "study-foll", _set("study-lead", "follower", "release", True, base, "position-position"), pf, pl
    )
    limit = ParameterSet.default().safety.torque_limit
    try:
        time.sleep(1.0)  # both links up (a study, not a test: nothing asserts on this)
        print(
            "| architecture | passivity | round trip | loss | stable | tracking RMS (rad) "
            "| contact force error (N·m) | channel energy (J) | round trip measured (ms) | run (s) |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for arch in args.architectures.split(","):
            gains = (
                base
                if arch == "position-position"
                else {"coupling_stiffness": 10.0, "coupling_damping": 0.05}
            )
            for passive in (False, True):
                for d in delays:
                    for p in losses:
                        tp = {**gains, "passivity": passive, "delay": d, "loss": p, "seed": 1}
                        foll.daemon.deploy(
                            _set("study-lead", "follower", "release", True, tp, arch).to_toml(), "study"
                        )
                        lead.daemon.deploy(
                            _set("study-foll", "leader", "demo", False, tp, arch).to_toml(), "study"
                        )
                        m = metrics(*_cell(lead, foll, args.seconds), float(limit))
                        verdict = "stable" if m["stable"] else "unstable (saturated)"
                        if m["faulted"]:
                            verdict = f"unstable ({m['why']})"
                        on = "on" if passive else "off"
                        print(
                            f"| {arch} | {on} | {d * 1000:g} ms | {p * 100:g} % | {verdict} "
                            f"| {m['tracking']:.4f} | {m['force']:.3f} | {m['energy']:+.3f} "
                            f"| {m['rtt'] * 1000:.0f} "
                            f"| {m['seconds']:.1f} |",
                            flush=True,
                        )
    finally:
        foll.close()
        lead.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
