"""``hbox demo``: the whole system on the simulated Haptic Box, in one command.

1. ``hbox-target`` starts as a child process on a free loopback port
   (simulated device, real-time loop in its own process);
2. the thesis' disk set for the chosen mode (the sets of ``deploy/params/``,
   :data:`DEMO_SETS`) is deployed to it, with the simulated operator on the
   ``demo`` script: grasp, turn, flick, release, in 5 s cycles;
3. the meshcat scene of the case study follows the run (its URL is printed,
   and opened in a browser unless ``--no-browser``);
4. the run is recorded to ``DIR/demo.h5`` and plotted into ``DIR`` (PNG, PDF
   or SVG: ``fmt``);
5. a summary says what happened: torques, safety faults, deadline misses,
   samples lost and **stability** per operator phase (grasped, released: from
   the simulated operator's script; the whole run on other devices), judged
   by the chatter detector of :mod:`hapticbox.host.zwidth.chatter` on the
   written torque τ_out: "stable", or "unstable: chattered at the torque
   limit for X s of Y s". A run with no safety fault can be unstable (a
   limit cycle at ±2.5 N·m trips nothing), and the summary says so.

The summary and the plots agree: **one time base**, the recording's device time
from its first sample, t − t[0] in s (:func:`hapticbox.host.plots.time_axis`: a
fault "at 7.59 s" is at 7.59 s on the plots' axes), and **one miss count**, the
recorded ticks late by more than T/2 (:func:`hapticbox.host.plots.deadline_misses`,
the loop's own deadline-miss rule applied to the samples in the file; the loop's
MISSES counter also counts the ticks before the recording started, so it is not
used). A value that cannot be computed is printed as "n/a", never "nan".

Ctrl-C stops everything: the target's loop ends with zero torque, the
scene's server and the target process are gone when the command returns.
"""

from __future__ import annotations

import contextlib
import math
import queue
import signal
import sys
import threading
import time
import webbrowser
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Final

import numpy as np
from hapticbox.common.errors import HapticBoxError
from hapticbox.common.messages import CommandKind, Status, TelemetryBatch
from hapticbox.common.netconfig import host_config
from hapticbox.common.params import ParameterSet, toml_scalar
from hapticbox.common.telemetry import FAULT_TEXT, NAMES, Fault, SafetyState
from hapticbox.host.client import HostClient
from hapticbox.host.launch import TargetProcess, free_port, module_command
from hapticbox.host.plots import check_format, deadline_misses, time_axis
from hapticbox.host.recording import Recorder, Recording, RunInfo, load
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
    #: recorded ticks late by more than T/2 (module doc: the one miss count)
    misses: int
    faults: list[str]
    #: one report per operator phase (module doc); empty if nothing was recorded
    stability: list[chatter.PhaseReport]
    #: Ctrl-C ended the recording early (what was recorded is still summarised and plotted)
    interrupted: bool = False

    @property
    def stable(self) -> bool:
        """Every phase stable, and no fault that is the safety layer stopping instability."""
        return all(r.stable for r in self.stability) and not instability_faults(self.faults)


#: fault texts that mean the safety layer stopped an instability (a limit cycle at the limit)
_INSTABILITY: Final = (FAULT_TEXT[Fault.LIMIT_CYCLE], FAULT_TEXT[Fault.SATURATION])


def instability_faults(faults: list[str]) -> list[str]:
    """The faults among ``faults`` that are the safety layer stopping an instability."""
    return [f for f in faults if any(text in f for text in _INSTABILITY)]


def fmt_number(value: float, spec: str = ".3f", missing: str = "n/a") -> str:
    """``value`` formatted with ``spec``, or ``missing`` when it is NaN or infinite."""
    return format(value, spec) if math.isfinite(value) else missing


def describe_faults(channels: Mapping[str, np.ndarray]) -> list[str]:
    """Each entry into FAULT or ESTOP (or change of reason there): state, reason and time, in order.

    ``channels`` needs ``t`` (s), ``safety_state`` and ``fault`` (the safety
    layer's codes, :class:`~hapticbox.common.telemetry.Fault`). Times are s from the
    first sample (the plots' time base).
    """
    states = np.asarray(channels["safety_state"])
    codes = np.asarray(channels["fault"])
    t = np.asarray(channels["t"])
    t = t - t[0] if len(t) else t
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


def script_time(t: np.ndarray, running: np.ndarray, period: float) -> np.ndarray:
    """The simulated operator's script time τ = t − t₀ of every sample, s.

    The simulator restarts the script when a START activates the device
    (:mod:`hapticbox.target.device.sim`): t₀ is the device time of the tick that took the
    START, one period before the first RUNNING sample after it. Samples before the first
    START seen in ``running`` keep τ = t (t₀ = 0: a recording that begins while running
    cannot tell when that run started).
    """
    t = np.asarray(t, dtype=np.float64)
    running = np.asarray(running, dtype=bool)
    entries = np.flatnonzero(running & ~np.concatenate(([False], running[:-1])))
    if len(running) and running[0]:
        entries = entries[1:]  # already running at the first sample: its t₀ is unknown
    origin = np.zeros(len(t))
    for k in entries:
        origin[k:] = t[k] - period
    return t - origin


def phases(pset: ParameterSet, t: np.ndarray, running: np.ndarray) -> dict[str, np.ndarray]:
    """Sample masks of the operator phases, within ``running``.

    On the simulator: "grasped" and "released" from the set's operator script at
    its script time (:func:`script_time`: it restarts at every START); a phase with no
    sample is left out. Elsewhere (no script drives the hand): the whole run, "run".
    """
    running = np.asarray(running, dtype=bool)
    if pset.device.name != "sim":
        return {"run": running}
    from hapticbox.target.device.operator import OperatorScript

    op = pset.sim.operator
    script = OperatorScript(op.script, op.scale, op.rows)
    tau = script_time(t, running, 1.0 / pset.loop.rate)
    grasped = np.fromiter((script(float(x))[2] for x in tau), dtype=bool, count=len(t))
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


def summary(
    rec: Recording, mode: str, pset: ParameterSet
) -> tuple[str, list[str], list[chatter.PhaseReport]]:
    """The demo's summary of a recording (times from its first sample, misses as the timing
    plot counts them; module doc), its fault lines and its stability reports."""
    ch = rec.channels
    tau = ch["tau_out"]
    vel = ch["velocity"]
    states = ch["safety_state"]
    t, _ = time_axis(rec)
    running = states == SafetyState.RUNNING
    faults = describe_faults(ch)
    duration = float(t[-1]) if len(t) else 0.0
    tail = (t > duration - 0.5) & running
    rest = float(np.sqrt(np.mean(vel[tail] ** 2))) if tail.any() else math.nan
    misses = deadline_misses(rec)
    late = ch.get("lateness")
    late = late[np.isfinite(late)] if late is not None else np.zeros(0)
    p99 = float(np.percentile(late, 99)) if len(late) else math.nan
    worst = float(late.max()) if len(late) else math.nan
    where = "the simulated Haptic Box" if pset.device.name == "sim" else f"device {pset.device.name}"
    limit = pset.safety.torque_limit
    reports = stability_reports(ch, pset)
    peak = float(np.max(np.abs(tau))) if len(tau) else math.nan
    rms = float(np.sqrt(np.mean(tau**2))) if len(tau) else math.nan
    saturated = float(np.sum(np.abs(tau[running]) >= chatter.SATURATION_LEVEL * limit)) / pset.loop.rate
    lines = [
        f"demo: {mode} on {where}, set {pset.name} ({pset.hash[:12]}), "
        f"operator 'demo' (grasp, turn, flick, release), {duration:.1f} s recorded "
        "(times below are s from the first sample, as on the plots)",
        f"  torque at the knob: max |τ| {fmt_number(peak)} N·m, rms {fmt_number(rms)} N·m "
        f"(limit {limit:g}), "
        f"at ≥ {chatter.SATURATION_LEVEL:.0%} of the limit for {saturated:.2f} s",
        f"  safety: {'no fault' if not faults else 'FAULTS: ' + ', '.join(faults)}; "
        f"rms velocity over the last 0.5 s running {fmt_number(rest)} rad/s",
        *stability_lines(reports),
        *(
            [
                "  stability: UNSTABLE: the safety layer stopped it "
                f"({'; '.join(instability_faults(faults))}); the phase lines above judge only the "
                "ticks before that"
            ]
            if instability_faults(faults)
            else []
        ),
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
        f"  loop: {misses} deadline misses (recorded ticks late by more than T/2, as the timing plot "
        f"counts them), lateness p99 {fmt_number(p99 * 1e6, '.1f')} µs, "
        f"max {fmt_number(worst * 1e6, '.0f')} µs",
        f"  recording: {rec.n} samples, {rec.lost} lost in {len(rec.gaps)} gaps -> {rec.path}",
    ]
    return "\n".join(lines), faults, reports


def run_demo(
    mode: str = "impedance",
    seconds: float = 10.0,
    out_dir: str | Path = "demo-out",
    *,
    open_browser: bool = True,
    listen: str = "127.0.0.1",
    log: IO[str] = sys.stderr,
    device: str | None = None,
    fmt: str = "png",
    overrides: Mapping[str, Any] | None = None,
) -> DemoResult:
    """Run the demo; see the module docstring. Returns paths and the summary. ``device`` is
    ``NAME[:ARG]`` as for ``hbox-target --device`` (default: the simulator); ``fmt`` the
    figures' format (png, pdf, svg); ``overrides`` (``--set KEY=VALUE``, validated before
    anything starts) go over the demo's set and the target's boot set alike (a device setting,
    such as ``device.settings.watchdog_ms``, is fixed at the target's start)."""
    if not (math.isfinite(seconds) and 0.5 <= seconds <= 3600):
        raise HapticBoxError(f"--seconds {seconds!r}: must be between 0.5 and 3600")
    check_format(fmt)
    pset = demo_set(mode)
    if device is not None:
        from hapticbox.target.device import registry

        pset = registry.apply(pset, device)
    if overrides:
        pset = pset.with_values(dict(overrides))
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
            *(a for k, v in (overrides or {}).items() for a in ("--set", f"{k}={toml_scalar(v)}")),
        ],
        command=module_command(),
        name="the demo target",
    )
    client: HostClient | None = None
    view = None
    ctrl_c = threading.Event()
    path = out / "demo.h5"
    half_period = 0.5 / pset.loop.rate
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
            misses = 0  # recorded ticks late by > T/2: the summary's count, as it grows
            # Ctrl-C while recording sets an event the loop checks (as hbox record does): the run
            # ends, the target is stopped, and what was recorded is still summarised and plotted
            main_thread = threading.current_thread() is threading.main_thread()
            previous = signal.signal(signal.SIGINT, lambda *_: ctrl_c.set()) if main_thread else None
            try:
                while (left := t0 + seconds - time.monotonic()) > 0 and not ctrl_c.is_set():
                    with contextlib.suppress(queue.Empty):
                        batch = batches.get(timeout=min(left, 0.1))
                        rec.append_batch(batch)
                        misses += int(np.count_nonzero(batch.channels["lateness"] > half_period))
                    if time.monotonic() >= next_report and statuses:
                        s = statuses[-1]
                        why = f" ({', '.join(s.faults)})" if s.faults else ""
                        print(
                            f"demo: {time.monotonic() - t0:4.1f} s, {s.state}{why}, {rec.n} samples, "
                            f"{misses} deadline misses",
                            file=log,
                            flush=True,
                        )
                        next_report += 1.0
            finally:
                if main_thread:
                    signal.signal(signal.SIGINT, previous)
                client.stop_heartbeat()
                with contextlib.suppress(HapticBoxError):
                    client.command(DEVICE_ID, CommandKind.STOP, check=False)
                for sub in subs:
                    sub.close()
                while not batches.empty():
                    rec.append_batch(batches.get_nowait())
    finally:
        if view is not None:
            view.close()
        if client is not None:
            client.close()
        target.stop()
    from hapticbox.host.plots import plot_recording

    recording = load(path)
    plots = plot_recording(recording, out, fmt)
    text, faults, reports = summary(recording, mode, pset)
    if ctrl_c.is_set():
        text += f"\ninterrupted: Ctrl-C ended the run after {time_covered(recording):.2f} s of {seconds:g} s"
    return DemoResult(
        path,
        list(plots),
        text,
        recording.n,
        recording.lost,
        deadline_misses(recording),
        faults,
        reports,
        interrupted=ctrl_c.is_set(),
    )


def time_covered(recording: Recording) -> float:
    """Device time from the first recorded sample to the last, s (0 for none)."""
    t, _label = time_axis(recording)
    return float(t[-1]) if len(t) else 0.0
