"""``hbox demo``: the whole system on the simulated Haptic Box, in one command.

1. ``hbox-target`` starts as a child process on a free loopback port
   (simulated device, real-time loop in its own process);
2. the thesis' disk set for the chosen mode (the sets of ``deploy/params/``,
   :data:`DEMO_SETS`) is deployed to it, with the simulated operator on the
   ``demo`` script: grasp, turn, flick, release, in 5 s cycles;
3. the meshcat scene of the case study follows the run (its URL is printed,
   and opened in a browser unless ``--no-browser``);
4. the run is recorded to ``DIR/demo.h5`` and plotted into ``DIR``;
5. a summary says what happened: torques, safety faults, deadline misses,
   samples lost and **stability** per operator phase (grasped, released: from
   the simulated operator's script; the whole run on other devices), judged
   by the chatter detector of :mod:`hapticbox.host.zwidth.chatter` on the
   written torque τ_out: "stable", or "unstable: chattered at the torque
   limit for X s of Y s". A run with no safety fault can be unstable (a
   limit cycle at ±2.5 N·m trips nothing), and the summary says so.

Ctrl-C stops everything: the target's loop ends with zero torque, the
scene's server and the target process are gone when the command returns.
"""

from __future__ import annotations

import contextlib
import math
import queue
import sys
import time
import webbrowser
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Final

import numpy as np
from hapticbox.common.errors import HapticBoxError
from hapticbox.common.messages import CommandKind, Status, TelemetryBatch
from hapticbox.common.netconfig import host_config
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import FAULT_TEXT, NAMES, Fault, SafetyState
from hapticbox.host.client import HostClient
from hapticbox.host.launch import TargetProcess, free_port, module_command
from hapticbox.host.recording import Recorder, RunInfo, load
from hapticbox.host.zwidth import chatter

DEVICE_ID: Final = "demo"

#: mode -> the thesis' disk set of ``deploy/params/`` (a test checks they are the same sets).
DEMO_SETS: Final = {
    "impedance": "thesis-disk-impedance.toml",
    "impedance-ff": "thesis-disk-force-feedback.toml",
    "admittance": "thesis-admittance-spring.toml",
}

_SETS_TOML: Final = {
    "impedance": """\
name = "thesis-disk-impedance"
description = "Open-loop impedance: disk with spring and damper (thesis 6.4.1)"
[controller]
mode = "impedance"
[environment]
kind = "disk"
inertia = 0.001
damping = 0.05
stiffness = 2.0
[estimator]
name = "kf_ca"
[safety]
torque_limit = 2.5
[sim.operator]
script = "flick-release"
""",
    "impedance-ff": """\
name = "thesis-disk-force-feedback"
description = "Impedance with force feedback, K_p = -0.2 (thesis 6.4.2)"
[controller]
mode = "impedance-ff"
kp_force = -0.2
[environment]
kind = "disk"
inertia = 0.002
damping = 0.5
stiffness = 2.0
[estimator]
name = "kf_ca"
[sim.operator]
script = "fast-sweep"
""",
    "admittance": """\
name = "thesis-admittance-spring"
description = "Admittance: a pure spring (thesis 6.4.3)"
[controller]
mode = "admittance"
position_kp = 20.0
position_kd = 0.2
[environment]
kind = "disk"
inertia = 0.0
damping = 0.0
stiffness = 2.0
[estimator]
name = "kf_ca"
[sim.operator]
script = "slow-sweep"
""",
}


def demo_set(mode: str) -> ParameterSet:
    """The thesis set for ``mode``, with the operator on the ``demo`` script."""
    if mode not in _SETS_TOML:
        raise HapticBoxError(f"--mode {mode!r}: one of {', '.join(_SETS_TOML)}")
    return ParameterSet.from_toml(_SETS_TOML[mode]).with_values({"sim.operator.script": "demo"})


def thesis_set(mode: str) -> ParameterSet:
    """The set exactly as ``deploy/params/`` has it (for the consistency test)."""
    return ParameterSet.from_toml(_SETS_TOML[mode])


@dataclass
class DemoResult:
    recording: Path
    plots: list[Path]
    summary: str
    samples: int
    lost: int
    misses: int
    faults: list[str]
    #: one report per operator phase (module doc); empty if nothing was recorded
    stability: list[chatter.PhaseReport]

    @property
    def stable(self) -> bool:
        return all(r.stable for r in self.stability)


def describe_faults(channels: Mapping[str, np.ndarray]) -> list[str]:
    """Each entry into FAULT or ESTOP (or change of reason there): state, reason and time, in order.

    ``channels`` needs ``t`` (s), ``safety_state`` and ``fault`` (the safety
    layer's codes, :class:`~hapticbox.common.telemetry.Fault`).
    """
    states = np.asarray(channels["safety_state"])
    codes = np.asarray(channels["fault"])
    t = np.asarray(channels["t"])
    bad = (states == SafetyState.FAULT) | (states == SafetyState.ESTOP)
    changed = np.concatenate(([True], (states[1:] != states[:-1]) | (codes[1:] != codes[:-1])))
    entries = np.flatnonzero(bad & changed)
    out = []
    known = {int(f) for f in Fault}
    for k in entries:
        code = int(codes[k])
        reason = FAULT_TEXT[Fault(code)] if code in known else f"fault code {code}"
        state = SafetyState(int(states[k])).name.lower()
        out.append(f"{state} ({reason or 'no reason recorded'}) at {t[k]:.2f} s")
    return out


def phases(pset: ParameterSet, t: np.ndarray, running: np.ndarray) -> dict[str, np.ndarray]:
    """Sample masks of the operator phases, within ``running``.

    On the simulator: "grasped" and "released" from the set's operator script at
    the device time ``t`` (the simulator's script runs on that clock); a phase with no
    sample is left out. Elsewhere (no script drives the hand): the whole run, "run".
    """
    running = np.asarray(running, dtype=bool)
    if pset.device.name != "sim":
        return {"run": running}
    from hapticbox.target.device.operator import OperatorScript

    op = pset.sim.operator
    script = OperatorScript(op.script, op.scale, op.rows)
    grasped = np.fromiter((script(float(x))[2] for x in t), dtype=bool, count=len(t))
    out = {"grasped": grasped & running, "released": ~grasped & running}
    return {k: v for k, v in out.items() if v.any()}


def stability_reports(channels: Mapping[str, np.ndarray], pset: ParameterSet) -> list[chatter.PhaseReport]:
    """The chatter detector's report per operator phase over the RUNNING samples of ``channels``
    (telemetry: ``t``, ``tau_out``, ``safety_state``); empty if none was running."""
    t = np.asarray(channels["t"])
    running = np.asarray(channels["safety_state"]) == SafetyState.RUNNING
    if not running.any():
        return []
    return chatter.analyse(
        t, np.asarray(channels["tau_out"]), pset.safety.torque_limit, phases(pset, t, running)
    )


def stability_lines(reports: list[chatter.PhaseReport]) -> list[str]:
    """The summary's stability lines: one per phase."""
    if not reports:
        return ["  stability: nothing recorded while running"]
    return [f"  stability, {r.name}: {r.verdict()}" for r in reports]


def _summary(
    path: Path, status: Status | None, mode: str, pset: ParameterSet
) -> tuple[str, int, int, list[str], list[chatter.PhaseReport]]:
    rec = load(path)
    ch = rec.channels
    tau = ch["tau_out"]
    vel = ch["velocity"]
    states = ch["safety_state"]
    t = ch["t"]
    running = states == SafetyState.RUNNING
    faults = describe_faults(ch)
    end = t[-1] if len(t) else 0.0
    tail = (t > end - 0.5) & running
    rest = float(np.sqrt(np.mean(vel[tail] ** 2))) if tail.any() else math.nan
    misses = status.loop.misses if status is not None else -1
    where = "the simulated Haptic Box" if pset.device.name == "sim" else f"device {pset.device.name}"
    limit = pset.safety.torque_limit
    reports = stability_reports(ch, pset)
    lines = [
        f"demo: {mode} on {where}, set {pset.name} ({pset.hash[:12]}), "
        f"operator 'demo' (grasp, turn, flick, release), {end:.1f} s",
        f"  torque at the knob: max |τ| {np.max(np.abs(tau)) if len(tau) else 0:.3f} N·m, "
        f"rms {np.sqrt(np.mean(tau**2)) if len(tau) else 0:.3f} N·m (limit {limit:g}), "
        f"at ≥ {chatter.SATURATION_LEVEL:.0%} of the limit for "
        f"{float(np.sum(np.abs(tau[running]) >= chatter.SATURATION_LEVEL * limit)) / pset.loop.rate:.2f} s",
        f"  safety: {'no fault' if not faults else 'FAULTS: ' + ', '.join(faults)}; "
        f"rms velocity over the last 0.5 s {rest:.3f} rad/s",
        *stability_lines(reports),
        *(
            [
                f"  (overrun storm: {pset.loop.overrun_storm} deadlines missed in a row, or one stall that "
                "long: the torque went to "
                "zero; this machine did not hold the loop rate then. `hbox bench loop` measures it; "
                "`loop.overrun_storm` in the set is the threshold.)"
            ]
            if any(FAULT_TEXT[Fault.OVERRUN] in f for f in faults)
            else []
        ),
        f"  loop: {misses} deadline misses"
        + (
            f", lateness p99 {status.loop.lateness_p99 * 1e6:.1f} µs, max "
            f"{status.loop.lateness_max * 1e6:.0f} µs"
            if status is not None
            else ""
        ),
        f"  recording: {rec.n} samples, {rec.lost} lost in {len(rec.gaps)} gaps -> {path}",
    ]
    return "\n".join(lines), rec.n, rec.lost, faults, reports


def run_demo(
    mode: str = "impedance",
    seconds: float = 10.0,
    out_dir: str | Path = "demo-out",
    *,
    open_browser: bool = True,
    listen: str = "127.0.0.1",
    log: IO[str] = sys.stderr,
    device: str | None = None,
) -> DemoResult:
    """Run the demo; see the module docstring. Returns paths and the summary. ``device`` is
    ``NAME[:ARG]`` as for ``hbox-target --device`` (default: the simulator)."""
    if not (math.isfinite(seconds) and 0.5 <= seconds <= 3600):
        raise HapticBoxError(f"--seconds {seconds!r}: must be between 0.5 and 3600")
    pset = demo_set(mode)
    if device is not None:
        from hapticbox.target.device import registry

        pset = registry.apply(pset, device)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    target = TargetProcess(
        [
            "--id",
            DEVICE_ID,
            "--listen",
            endpoint,
            "--device",
            f"{pset.device.name}:{pset.device.arg}" if pset.device.arg else pset.device.name,
        ],
        command=module_command(),
        name="the demo target",
    )
    client: HostClient | None = None
    view = None
    status: Status | None = None
    path = out / "demo.h5"
    try:
        target.wait_ready()
        print(f"demo: target {DEVICE_ID!r} running on {endpoint}", file=log, flush=True)
        client = HostClient(host_config(connect=[endpoint]))
        reply = client.deploy(DEVICE_ID, pset.to_toml())
        print(f"demo: deployed {pset.name} (revision {reply.revision}, {mode})", file=log, flush=True)
        from hapticbox.host.scene.live import LiveView

        view = LiveView(client, DEVICE_ID, listen=listen)
        print(f"meshcat: {view.url}", flush=True)
        if open_browser:
            with contextlib.suppress(Exception):
                webbrowser.open(view.url)
        batches: queue.SimpleQueue[TelemetryBatch] = queue.SimpleQueue()
        statuses: list[Status] = []
        info = RunInfo.from_params(
            pset,
            device_id=DEVICE_ID,
            revision=reply.revision or 0,
            zenoh_config=f'{{connect: {{endpoints: ["{endpoint}"]}}}}',
        )
        with Recorder(path, NAMES, info) as rec:
            subs = [
                client.subscribe_telemetry(DEVICE_ID, batches.put),
                client.subscribe_status(DEVICE_ID, statuses.append),
            ]
            client.command(DEVICE_ID, CommandKind.START)
            client.start_heartbeat(DEVICE_ID)
            t0 = time.monotonic()
            next_report = t0 + 1.0
            try:
                while (left := t0 + seconds - time.monotonic()) > 0:
                    with contextlib.suppress(queue.Empty):
                        rec.append_batch(batches.get(timeout=min(left, 0.1)))
                    if time.monotonic() >= next_report and statuses:
                        s = statuses[-1]
                        why = f" ({', '.join(s.faults)})" if s.faults else ""
                        print(
                            f"demo: {time.monotonic() - t0:4.1f} s, {s.state}{why}, {rec.n} samples, "
                            f"{s.loop.misses} misses",
                            file=log,
                            flush=True,
                        )
                        next_report += 1.0
            finally:
                client.stop_heartbeat()
                with contextlib.suppress(HapticBoxError):
                    client.command(DEVICE_ID, CommandKind.STOP, check=False)
                for sub in subs:
                    sub.close()
                while not batches.empty():
                    rec.append_batch(batches.get_nowait())
                status = statuses[-1] if statuses else None
    finally:
        if view is not None:
            view.close()
        if client is not None:
            client.close()
        target.stop()
    from hapticbox.host.plots import plot_recording

    plots = plot_recording(path, out)
    summary, n, lost, faults, reports = _summary(path, status, mode, pset)
    return DemoResult(
        path,
        list(plots),
        summary,
        n,
        lost,
        status.loop.misses if status is not None else -1,
        faults,
        reports,
    )
