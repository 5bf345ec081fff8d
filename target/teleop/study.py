"""A delay study of the couplings: two simulated targets, each cell run and measured.

``python -m hapticbox.target.teleop.study [--seconds S] [--delays 0,0.01,0.05,0.2]
[--losses 0,0.05]`` starts two :class:`~hapticbox.target.service.TargetDaemon` s (loops in
their own processes, realtime clock, 1 kHz) with their :class:`~hapticbox.target.net.node.
TargetNode` s on loopback Zenoh (multicast scouting off), the leader's simulated hand on the
``demo`` script, the follower's knob free but for a wall (``sim.wall``: at 0.3 rad, K_w = 50
N·m/rad), and for every cell (architecture × passivity × round-trip delay × loss) brings both
knobs to θ = 0 (:func:`_home`), deploys, runs both for ``--seconds`` (4.5 by default: the
``demo`` script's hand lets go at 2.4 s and grasps again at 5 s with a yank from wherever the
knob coasted, an operator's act, not the coupling's), stops, and prints a Markdown table row:

* **stable**: no safety fault on either side (``loop.overrun_storm`` is 10 000 ticks here, so
  a loaded machine's stalls do not end a cell: the velocity limit, a limit cycle at the torque
  limit, ...) and the written torque not at ≥ 95 % of the limit for more than 5 % of the run;
* **tracking RMS**: θ_F − θ_L as the follower received it (rad), in free motion (the
  follower's knob more than 0.05 rad away from the wall);
* **contact force error**: RMS of τ_out,L − τ_w,F over the ticks in contact (N·m): the
  torque the leader's motor applies to the operator's hand (what she feels) against the
  torque the wall applies to the follower's knob, from the simulator's ground truth,
  τ_w = −max(K_w·p + B_w·θ̇, 0) with p = θ_F − θ_w > 0 (the wall's own law, see
  :class:`~hapticbox.common.params.WallParams`). Both at the same instant: the two sides'
  running rows are aligned at START (both are started within a millisecond and tick once a
  row), so the error includes the channel's delay, as the operator meets it. Transparent
  contact gives 0; ``contact (s)`` says how long the follower touched the wall;
* **channel energy**: Σ E_out − Σ E_in over both sides' observers at the end (J; > 0:
  generated); for position-force the follower's port is the environment's (see
  :mod:`~hapticbox.target.teleop.coupling`);
* **leader's excess**: E_out,L − K_f·E_in,F at the end (J; K_f = 1 here): what the leader's
  knob took out of the channel beyond what the follower's side put in, the bound the
  passivity controller keeps (≤ ``teleop.energy_reserve``);
* **follower's excess**: E_out,F − E_in,L/K_f at the end (J): what the follower's port took out
  beyond what the leader's side put in (for position-force, what the wall took beyond what the
  operator paid for); nothing bounds it (only the leader runs a passivity controller, see
  :mod:`~hapticbox.target.teleop.coupling`);
* **load**: the machine's 1-min load average when the cell started (a loaded machine delays
  the loops and the channel: the measured round trip says by how much);
* **round trip measured**: the median of the leader's ``round_trip`` channel (ms, on its
  device clock: the delay line's plus zenoh's, the daemons' threads' and a tick each side).

``--repeats R`` runs every cell R times (the delay line's seed 1 … R): the verdict counts the
stable runs ("stable 3/3"), the figures are the runs' medians, the energies their largest,
the run the shortest, the load the highest.

``nan`` in a column: no tick qualified (no free motion, or no contact).

A study tool for BENCHMARKS.md "Teleoperation", not part of the target's run time.
"""

from __future__ import annotations

import argparse
import os
import socket
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np
from hapticbox.common.errors import LoopProcessError
from hapticbox.common.messages import Command, CommandKind, Event, TelemetryBatch
from hapticbox.common.netconfig import target_config
from hapticbox.common.params import ParameterSet, WallParams
from hapticbox.common.telemetry import Fault
from hapticbox.target.net.node import TargetNode
from hapticbox.target.service import TargetDaemon

WALL = 0.3
#: the loops' overrun storm, ticks: 10 s, so that a loaded machine's stalls do not end a cell as
#: a fault (misses are still counted in telemetry; instability is what is studied)
OVERRUN_STORM = 10000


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
        try:
            self.daemon.start()
        except LoopProcessError:
            self.daemon.close()
            raise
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


def _boot(device_id: str, pset: ParameterSet, listen: int, connect: int | None, tries: int = 5) -> _Side:
    """A side, retried: on a loaded 2-vCPU VM, with the first side's loop spinning on one CPU,
    the second loop process has been seen to take over the daemon's 30 s to start."""
    for attempt in range(tries):
        try:
            return _Side(device_id, pset, listen, connect)
        except LoopProcessError:
            if attempt == tries - 1:
                raise
    raise AssertionError("unreachable")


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


def _home(lead: _Side, foll: _Side) -> None:
    """Both knobs to θ = 0 before a cell (a virtual spring, 1 N·m/rad, 0.05 N·m·s/rad, hands
    off, 0.5 s): the coupling indexes the knobs where they are at START, so without this a
    cell would start wherever the last one left them, and the follower might never reach
    the wall at 0.3 rad."""
    home = {
        "loop": {"overrun_storm": OVERRUN_STORM},
        "controller": {"mode": "impedance"},
        "environment": {"kind": "disk", "stiffness": 1.0, "damping": 0.05, "rest_angle": 0.0},
        "safety": {"watchdog": False},
        "sim": {"operator": {"script": "release"}, "wall": {"enabled": False}},
    }
    for s in (lead, foll):
        s.daemon.deploy(ParameterSet.from_dict(home).to_toml(), "study")
    r0 = (lead.running, foll.running)
    for s in (foll, lead):
        s.command(CommandKind.START)
    with lead.cond:
        lead.cond.wait_for(lambda: lead.running - r0[0] >= 500 and foll.running - r0[1] >= 500, 20.0)
    for s in (lead, foll):
        s.command(CommandKind.STOP)
    for s in (lead, foll):
        s.settle((0.0, 3.0, 4.0))
        if s.state >= 3:
            s.command(CommandKind.RESET)
            s.settle((0.0,))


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


def wall_torque(theta: np.ndarray, omega: np.ndarray, wall: WallParams) -> np.ndarray:
    """τ_w on the knob at θ, θ̇ (N·m): −max(K_w·p + B_w·θ̇, 0) while p = θ − θ_w > 0 (side above)."""
    p = theta - wall.angle
    push = np.maximum(wall.stiffness * p + wall.damping * omega, 0.0)
    out: np.ndarray = np.where(p > 0.0, -push, 0.0)
    return out


def metrics(
    lead: dict[str, np.ndarray],
    foll: dict[str, np.ndarray],
    limit: float,
    wall: WallParams,
    kf: float = 1.0,
) -> dict[str, Any]:
    """The cell's figures (see the module doc)."""
    faulted = bool(lead["faulted"][0] or foll["faulted"][0])
    sat = max(
        float(np.mean(np.abs(r["tau_out"]) >= 0.95 * limit)) if len(r["tau_out"]) else 0.0
        for r in (lead, foll)
    )
    free = (foll["position"] < wall.angle - 0.05) & (foll["coupling_gain"] == 1.0)
    err = foll["position"][free] - foll["theta_ref"][free]
    n = min(len(lead["t"]), len(foll["t"]))  # aligned at START
    tau_w = wall_torque(foll["theta_true"][:n], foll["omega_true"][:n], wall)
    contact = (
        (foll["theta_true"][:n] > wall.angle)
        & (foll["coupling_gain"][:n] == 1.0)
        & (lead["coupling_gain"][:n] == 1.0)
    )
    ferr = lead["tau_out"][:n][contact] - tau_w[contact]
    energy = sum(
        float(r["channel_energy_out"][-1] - r["channel_energy_in"][-1]) for r in (lead, foll) if len(r["t"])
    )
    both = bool(len(lead["t"]) and len(foll["t"]))
    leader = (
        float(lead["channel_energy_out"][-1] - kf * foll["channel_energy_in"][-1]) if both else float("nan")
    )
    follower = (
        float(foll["channel_energy_out"][-1] - lead["channel_energy_in"][-1] / kf)
        if both and kf > 0
        else float("nan")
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
        "contact": int(np.count_nonzero(contact)) / 1000.0,
        "energy": energy,
        "leader": leader,
        "follower": follower,
        "rtt": float(np.nanmedian(lead["round_trip"])) if len(lead["t"]) else float("nan"),
        "seconds": len(lead["t"]) / 1000.0,
    }


def _worst(values: Any) -> float:
    """The largest finite value, NaN when there is none (order-independent, unlike max())."""
    finite = [float(v) for v in values if np.isfinite(v)]
    return max(finite) if finite else float("nan")


def summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """R runs of one cell as one row: the stable count, the medians, the largest energy."""
    n_ok = sum(int(m["stable"]) for m in runs)
    whys = sorted({m["why"] for m in runs if m["why"]})
    if n_ok == len(runs):
        verdict = f"stable {n_ok}/{len(runs)}"
    else:
        verdict = f"unstable {len(runs) - n_ok}/{len(runs)}" + (
            f" ({'; '.join(whys)})" if whys else " (saturated)"
        )

    def med(k: str) -> float:
        return (
            float(np.nanmedian([m[k] for m in runs]))
            if any(np.isfinite(m[k]) for m in runs)
            else float("nan")
        )

    return {
        "verdict": verdict,
        "tracking": med("tracking"),
        "force": med("force"),
        "contact": med("contact"),
        # the worst over the runs, NaN only when every run has none (a bare max() of floats
        # with a NaN among them depends on their order)
        "energy": _worst(m["energy"] for m in runs),
        "leader": _worst(m["leader"] for m in runs),
        "follower": _worst(m["follower"] for m in runs),
        "load": _worst(m.get("load", float("nan")) for m in runs),
        "rtt": med("rtt"),
        "seconds": min(m["seconds"] for m in runs),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hapticbox.target.teleop.study", description=__doc__)
    ap.add_argument("--seconds", type=float, default=4.5)
    ap.add_argument("--delays", default="0,0.01,0.05,0.2")
    ap.add_argument("--losses", default="0,0.05")
    ap.add_argument("--architectures", default="position-position,position-force")
    ap.add_argument("--passivity", default="off,on", help="off, on or off,on")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each cell (seeds 1 … R)")
    args = ap.parse_args(argv)
    delays = [float(x) for x in args.delays.split(",")]
    losses = [float(x) for x in args.losses.split(",")]
    pl, pf = _port(), _port()
    base = {"coupling_stiffness": 2.0, "coupling_damping": 0.02}
    sides: list[_Side] = []
    defaults = ParameterSet.default()
    limit = float(defaults.safety.torque_limit)
    wall = replace(defaults.sim.wall, enabled=True, angle=WALL)
    try:
        lead = _boot(
            "study-lead", _set("study-foll", "leader", "demo", False, base, "position-position"), pl, None
        )
        sides.append(lead)
        foll = _boot(
            "study-foll", _set("study-lead", "follower", "release", True, base, "position-position"), pf, pl
        )
        sides.append(foll)
        time.sleep(1.0)  # both links up (a study, not a test: nothing asserts on this)
        print(
            "| architecture | passivity | round trip | loss | stable | tracking RMS (rad) "
            "| contact force error (N·m) | contact (s) | channel energy (J) | leader's excess (J) "
            "| follower's excess (J) | round trip measured (ms) | run (s) | load |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for arch in args.architectures.split(","):
            gains = (
                base
                if arch == "position-position"
                else {"coupling_stiffness": 10.0, "coupling_damping": 0.05}
            )
            for on in args.passivity.split(","):
                for d in delays:
                    for p in losses:
                        runs = []
                        for seed in range(1, args.repeats + 1):
                            _home(lead, foll)
                            tp = {**gains, "passivity": on == "on", "delay": d, "loss": p, "seed": seed}
                            foll.daemon.deploy(
                                _set("study-lead", "follower", "release", True, tp, arch).to_toml(), "study"
                            )
                            lead.daemon.deploy(
                                _set("study-foll", "leader", "demo", False, tp, arch).to_toml(), "study"
                            )
                            load = os.getloadavg()[0]
                            runs.append(
                                {**metrics(*_cell(lead, foll, args.seconds), limit, wall), "load": load}
                            )
                        m = summary(runs)
                        print(
                            f"| {arch} | {on} | {d * 1000:g} ms | {p * 100:g} % | {m['verdict']} "
                            f"| {m['tracking']:.4f} | {m['force']:.3f} | {m['contact']:.2f} "
                            f"| {m['energy']:+.3f} | {m['leader']:+.3f} | {m['follower']:+.3f} "
                            f"| {m['rtt'] * 1000:.0f} | {m['seconds']:.1f} | {m['load']:.1f} |",
                            flush=True,
                        )
    finally:
        for side in reversed(sides):
            side.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
