"""Figures of a recording: motion, torques, safety and passivity, loop timing (matplotlib Agg).

:func:`plot_recording` writes four figures into a folder, as PNG, PDF or SVG
(:data:`FORMATS`), and returns their paths:

* ``<stem>-motion.<fmt>``: position, velocity and acceleration, estimated vs
  the simulator's truth (or vs the monitor encoder when there is no truth);
* ``<stem>-torque.<fmt>``: reference, commanded, output and measured torque;
* ``<stem>-safety.<fmt>``: safety state and fault code, passivity observer
  energy and added damping;
* ``<stem>-timing.<fmt>``: histograms of wake lateness and body time (log
  count scale), the deadline-miss threshold T/2 drawn and the misses counted
  (:func:`deadline_misses`: recorded ticks late by more than T/2, the loop's
  own rule; ``hbox demo``'s summary gives the same count).

A recording of two targets (``hbox record LEADER FOLLOWER``, a group each) gets
:func:`plot_groups`: ``<stem>-teleop.<fmt>``, leader vs follower position, torques
and tracking error on shared axes (:func:`draw_teleop`, one time base from
:func:`group_time_axes`), then each target's four figures. A clock that restarts within the
recording (a target restarted: its device time steps back) splits its lines into runs
(:func:`clock_runs`), and the tracking error interpolates the leader within one run only
(:func:`interp_runs`): never across a restart or a gap, never where two runs overlap.

**One time base**: every time axis is :func:`time_axis`, the recording's device
time t from its first sample, t − t[0] in s (the demo's summary uses it too).

Every title names the run: file name, parameter set name, hash prefix; the
caption at the foot says which plant, operator and settings made it
(:func:`caption`). Sequence gaps and **parameter-set revisions** (a deploy or a
live ``hbox set``: a change of the ``revision`` channel) are marked on the time
plots, each revision line labelled ``rev N`` (artist gid ``revision-N``); the
caption then lists what each revision changed, from the set the recording
stores for it (``params_toml_r<N>``, written by ``hbox record`` and by
:meth:`Recorded.save <hapticbox.host.recorded.Recorded.save>`), or says why the
recording does not hold it (its fetch failed: ``params_unknown_r<N>``; or the
writer was killed before the clean close that stores the sets). Legends sit
outside the axes, to the right, so they never cover data. Matplotlib is
imported inside the functions, with the Agg backend, so importing this module
is cheap.
"""

from __future__ import annotations

import contextlib
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import HapticBoxError, ParameterError, RecordingError
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import Fault, SafetyState
from hapticbox.host.recorded import revision_sets
from hapticbox.host.recording import HOST_TIME_OFFSET, Recording, load

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

FloatArray = npt.NDArray[np.float64]
#: a drawn figure, its title and its caption (what :func:`_finish` lays out and saves)
Drawn = tuple["Figure", str, str]

# the safety layer's codes, by value (the names are the enums', not a copy of them)
SAFETY_STATES = tuple(s.name for s in sorted(SafetyState))
FAULTS = tuple(f.name for f in sorted(Fault))

_FIGSIZE = (12.5, 7.5)
_DPI = 110
#: figure file formats, by their file suffix
FORMATS = ("png", "pdf", "svg")


def _out_dir(out_dir: str | Path) -> Path:
    """The figures' folder, made if missing (a RecordingError naming it if it cannot be)."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RecordingError(f"cannot create {str(out)!r}: {e}") from None
    return out


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def time_axis(rec: Recording) -> tuple[FloatArray, str]:
    """The time base of every figure and summary: device time from the first sample, t − t[0] (s);
    from ``seq`` at the telemetry rate when ``t`` is missing or not finite. Its axis label too."""
    t = rec.channels.get("t")
    if t is not None and len(t) and np.isfinite(t).all():
        return t - t[0], "time since the first sample, s"
    rate = float(rec.attrs.get("telemetry_rate", math.nan))
    if not math.isfinite(rate) or rate <= 0:
        rate = 1000.0
    return (rec.seq - (rec.seq[0] if len(rec.seq) else 0)) / rate, "time from seq, s"


def deadline_misses(rec: Recording) -> int:
    """Recorded ticks whose wake-up lateness exceeds T/2 (the loop's deadline-miss rule), T from
    the recording's ``loop_rate`` (1 ms if it has none); 0 without a ``lateness`` channel."""
    late = rec.channels.get("lateness")
    if late is None:
        return 0
    return int(np.count_nonzero(late[np.isfinite(late)] > 0.5 * _period(rec)))


def _period(rec: Recording) -> float:
    rate = float(rec.attrs.get("loop_rate", math.nan))
    return 1.0 / rate if math.isfinite(rate) and rate > 0 else 1e-3


#: the most deploy or gap markers drawn on one axes (a damaged file can hold thousands: matplotlib
#: then takes minutes; the rest are counted in the legend)
MAX_MARKS: Final = 50


def revision_changes(rec: Recording) -> list[tuple[int, int]]:
    """(sample index, revision) at every new revision of the ``revision`` channel (not the first
    sample). A target's revisions only grow, so a sample below the highest one so far (a damaged
    or salvaged file's zeros) is not a change."""
    rev = rec.channels.get("revision")
    if rev is None or len(rev) < 2:
        return []
    r = np.where(np.isfinite(rev), rev, -np.inf)
    high = np.maximum.accumulate(r)
    idx = np.flatnonzero((high[1:] > high[:-1]) & np.isfinite(high[:-1])) + 1
    return [(int(i), int(rev[i])) for i in idx]


def _mark_gaps(ax: Axes, rec: Recording, t: FloatArray, *, label: bool) -> None:
    first = True
    for index in rec.gaps[:MAX_MARKS, 0].tolist():
        if 0 <= index < len(t):
            ax.axvline(
                float(t[index]),
                color="tab:red",
                lw=0.8,
                ls=":",
                label=(f"sequence gap ({rec.lost} samples lost in all)" if first and label else None),
            )
            first = False


def _mark_revisions(ax: Axes, rec: Recording, t: FloatArray, *, label: bool) -> None:
    """A line at every revision change, labelled ``rev N`` at the top of the axes (gid revision-N)."""
    first = True
    for index, rev in revision_changes(rec)[:MAX_MARKS]:
        x = float(t[index])
        ax.axvline(
            x,
            color="tab:purple",
            lw=1.0,
            ls="-.",
            gid=f"revision-{rev}",
            label="parameter set: new revision (deploy or set)" if first and label else None,
        )
        ax.text(
            x,
            0.98,
            f" rev {rev}",
            transform=ax.get_xaxis_transform(),
            ha="left",
            va="top",
            fontsize=7,
            color="tab:purple",
            gid=f"revision-{rev}-label",
        )
        first = False


def _legend(ax: Axes, extra: Axes | None = None, **kwargs: Any) -> None:
    """A legend outside the axes, so it never covers data: to their right, or, with a twin axes
    ``extra`` (whose tick labels take the right side, and whose entries join it), above them."""
    handles, labels = ax.get_legend_handles_labels()
    if extra is not None:
        h2, l2 = extra.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    if not handles:
        return
    if extra is not None:
        ax.legend(
            handles,
            labels,
            loc="lower left",
            bbox_to_anchor=(0.0, 1.02),
            ncol=len(handles),
            borderaxespad=0.0,
            **kwargs,
        )
    else:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kwargs)


def settings_caption(rec: Recording) -> str:
    """What produced a recording, for a figure's foot: for the simulator, the plant, the
    operator and the settings (from the set stored in the file, the one in force at its
    first sample); else the set's summary.

    Empty when the file carries no readable set.
    """
    text = str(rec.attrs.get("params_toml", ""))
    if not text:
        return ""
    try:
        ps = ParameterSet.from_toml(text)
    except HapticBoxError:
        return ""
    return describe_set(ps, simulated=rec.has("theta_true"))


def describe_set(ps: ParameterSet, *, simulated: bool) -> str:
    """One set in words: plant and operator (``simulated``), then mode, estimator, environment."""
    env = ps.environment
    pc = "on" if ps.passivity.enabled else "off"
    if env.kind == "rack":
        what = (
            f"rack (mass {env.mass:g} kg, c {env.linear_damping:g} N·s/m, K {env.linear_stiffness:g} N/m, "
            f"pinion r {env.pinion_radius:g} m)"
        )
    elif env.kind == "wall":
        what = (
            f"wall at {env.wall_angle:g} rad ({env.wall_side}, k {env.stiffness:g} N·m/rad, "
            f"b {env.damping:g} N·m·s/rad)"
        )
    else:
        what = (
            f"disk (I {env.inertia:g} N·m·s²/rad, b {env.damping:g} N·m·s/rad, k {env.stiffness:g} N·m/rad"
            + (f", rest {env.rest_angle:g} rad)" if env.rest_angle else ")")
        )
    render = (
        f"{ps.controller.mode}, estimator {ps.estimator.name}, environment {what}, "
        f"passivity {pc}, {ps.loop.rate:g} Hz"
    )
    if not simulated:  # a real device: no plant or operator to name
        return render
    pl, op = ps.sim.plant, ps.sim.operator
    links = [n for n, on in (("chain", pl.chain_compliance), ("transducer", pl.transducer_compliance)) if on]
    plant = "compliant " + " and ".join(links) if links else "rigid"
    return (
        f"simulator: {plant} plant, operator '{op.script}' (hand {op.hand_inertia:g} kg·m², grasp "
        f"{op.grasp_damping:g} N·m·s/rad, {op.grasp_stiffness:g} N·m/rad), seed {ps.sim.seed}; " + render
    )


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, dict):
        return {prefix: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def set_differences(old: ParameterSet, new: ParameterSet, limit: int = 4) -> str:
    """``field old → new, ...`` for the fields that differ (at most ``limit``, then how many more)."""
    a, b = _flat(old.to_dict()), _flat(new.to_dict())
    diffs = [f"{k} {a.get(k)!r} → {b.get(k)!r}" for k in sorted(a.keys() | b.keys()) if a.get(k) != b.get(k)]
    if not diffs:
        return "no field changed"
    more = len(diffs) - limit
    return ", ".join(diffs[:limit]) + (f" and {more} more" if more > 0 else "")


def revision_notes(rec: Recording) -> list[str]:
    """One line per revision change: when (s from the first sample), which revision, what changed
    (from the sets the recording stores), or that the recording does not store that set."""
    changes = revision_changes(rec)
    if not changes:
        return []
    t, _ = time_axis(rec)
    sets = revision_sets(rec.attrs)
    psets: dict[int, ParameterSet] = {}
    for rev, text in sets.items():
        try:
            psets[rev] = ParameterSet.from_toml(text)
        except HapticBoxError:
            continue
    rev_now = rec.channels["revision"][0]
    prev = psets.get(int(rev_now)) if np.isfinite(rev_now) else None
    out = []
    for index, rev in changes[:MAX_MARKS]:
        new = psets.get(rev)
        when = f"at {float(t[index]):.2f} s revision {rev}"
        if new is None:
            why = rec.attrs.get(f"params_unknown_r{rev}")
            out.append(
                f"{when}: set unknown ({why})"
                if why
                else f"{when}: set not stored in this recording (its writer did not close it)"
            )
        elif prev is None:
            out.append(f"{when}: {new.name or 'unnamed set'} ({new.hash[:8]})")
        else:
            out.append(f"{when}: {set_differences(prev, new)}")
        prev = new
    if len(changes) > MAX_MARKS:
        out.append(f"and {len(changes) - MAX_MARKS} more revisions (not marked)")
    return out


def caption(rec: Recording) -> str:
    """The figures' caption: :func:`settings_caption` (the set at the first sample), then, if the
    set changed during the recording, ``"; then "`` and :func:`revision_notes` joined by ``"; "``."""
    first = settings_caption(rec)
    notes = revision_notes(rec)
    if not notes:
        return first
    return (first + "; " if first else "") + "then " + "; ".join(notes)


def _metadata(fmt: str, title: str, text: str) -> dict[str, str]:
    """The file's own title and description fields, as each format names them."""
    if fmt == "pdf":
        return {"Title": title, "Creator": "hapticbox", "Subject": text}
    if fmt == "svg":
        return {"Title": title, "Creator": "hapticbox", "Description": text}
    return {"Title": title, "Software": "hapticbox", "Description": text}


def lay_out(fig: Figure, title: str, text: str) -> Figure:
    """Title the figure and lay it out, the caption (what produced the data) at the foot: the
    plant and operator, the rendering, then what each revision changed."""
    fig.suptitle(title)
    if text:
        head, _, tail = ("; " + text).partition("; then ")
        foot = head[2:].replace("; ", "\n", 1)  # the plant and operator, then the rendering
        if tail:
            foot = (foot + "\n" if foot else "") + "then " + tail
        fig.text(0.5, 0.005, foot, ha="center", va="bottom", fontsize=7, color="0.3")
        fig.tight_layout(rect=(0.0, 0.02 * (foot.count("\n") + 1) + 0.005, 1.0, 1.0))
    else:
        fig.tight_layout()
    return fig


def _finish(fig: Figure, title: str, text: str, path: Path) -> Path:
    """:func:`lay_out`, then save in the format of ``path``'s suffix; the title and the caption
    also go in the file's title and description fields."""
    lay_out(fig, title, text)
    fmt = path.suffix.lstrip(".").lower()
    fig.savefig(path, dpi=_DPI, metadata=_metadata(fmt, title, text), format=fmt)
    return path


def _channel(rec: Recording, name: str) -> FloatArray | None:
    return rec.channels[name] if rec.has(name) else None


def draw_motion(rec: Recording) -> Drawn:
    """Position, velocity, acceleration: estimate vs truth (or vs the monitor encoder)."""
    plt = _pyplot()
    t, tlabel = time_axis(rec)
    fig, axes = plt.subplots(3, 1, figsize=_FIGSIZE, sharex=True)
    ref_name = "truth (simulator)"
    refs: list[FloatArray | None] = [
        _channel(rec, "theta_true"),
        _channel(rec, "omega_true"),
        _channel(rec, "alpha_true"),
    ]
    if refs[0] is None:
        mon = _channel(rec, "theta_monitor")
        cpr = float(rec.attrs.get("monitor_counts_per_rev", math.nan))
        if mon is None and rec.has("monitor_count") and math.isfinite(cpr) and cpr > 0:
            mon = rec.channels["monitor_count"] * (2 * math.pi / cpr)
        refs = [mon, None, None]
        ref_name = "monitor encoder"
    rows = (
        ("position", "θ, rad", "position"),
        ("velocity", "θ̇, rad/s", "velocity"),
        ("acceleration", "θ̈, rad/s²", "acceleration"),
    )
    for ax, (name, ylabel, what), ref in zip(axes, rows, refs, strict=True):
        if ref is not None:
            ax.plot(t, ref, color="0.2", lw=1.6, label=f"{what}, {ref_name}")
        est = _channel(rec, name)
        if est is not None:
            ax.plot(t, est, color="tab:blue", lw=0.9, label=f"{what}, estimated")
        else:
            ax.text(0.5, 0.5, f"no {what} estimate in this recording", transform=ax.transAxes, ha="center")
        if ref is None and name == "position":
            ax.text(0.01, 0.9, "no reference (truth or monitor)", transform=ax.transAxes, fontsize=8)
        _mark_gaps(ax, rec, t, label=name == "position")
        _mark_revisions(ax, rec, t, label=name == "position")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        _legend(ax, fontsize=8)
    axes[-1].set_xlabel(tlabel)
    return fig, f"Motion: estimated vs {ref_name} — {rec.title}", caption(rec)


def torque_differences(rec: Recording) -> dict[str, FloatArray]:
    """The torque panel's errors, N·m, by label.

    Signs (README, units and sign conventions): τ_ref is what the operator should
    feel, i.e. what a perfect rendering makes the transducer read; τ_cmd and τ_out
    are knob torques the motor applies, so open-loop impedance writes −τ_ref.
    *rendering*: τ_meas − τ_ref (the filtered transducer against the reference);
    *motor*: −τ_out − τ_ref (zero for open loop where the safety layer does not act;
    force feedback, the passivity controller, saturation and ramps show here).
    """
    ref = _channel(rec, "tau_ref")
    out: dict[str, FloatArray] = {}
    if ref is None:
        return out
    meas = _channel(rec, "tau_meas")
    if meas is not None:
        out["rendering: τ_meas − τ_ref"] = meas - ref
    tau_out = _channel(rec, "tau_out")
    if tau_out is not None:
        out["motor: −τ_out − τ_ref"] = -tau_out - ref
    return out


def draw_torque(rec: Recording) -> Drawn:
    """τ_ref, τ_cmd, τ_out and the transducer (raw and filtered), N·m."""
    plt = _pyplot()
    t, tlabel = time_axis(rec)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=_FIGSIZE, sharex=True, height_ratios=(3, 1))
    series = (
        ("tau_meas_raw", "measured, raw transducer", "0.75", 0.7),
        ("tau_meas", "measured, filtered", "tab:green", 1.0),
        ("tau_ref", "reference τ_ref", "0.1", 1.6),
        ("tau_cmd", "motor, commanded τ_cmd", "tab:orange", 1.0),
        ("tau_out", "motor, written τ_out (after safety; −τ_ref open loop)", "tab:blue", 1.0),
    )
    for name, label, color, lw in series:
        y = _channel(rec, name)
        if y is not None:
            ax.plot(t, y, color=color, lw=lw, label=label)
    _mark_gaps(ax, rec, t, label=True)
    _mark_revisions(ax, rec, t, label=True)
    ax.set_ylabel("knob torque, N·m")
    ax.grid(True, alpha=0.3)
    _legend(ax, fontsize=8)
    for (label, diff), color in zip(torque_differences(rec).items(), ("tab:purple", "tab:red"), strict=False):
        ax2.plot(t, diff, color=color, lw=0.8, label=label)
    _legend(ax2, fontsize=8)
    ax2.set_ylabel("error, N·m")
    ax2.set_xlabel(tlabel)
    ax2.grid(True, alpha=0.3)
    return fig, f"Torques — {rec.title}", caption(rec)


def draw_safety(rec: Recording) -> Drawn:
    """Safety state and fault (codes, named), passivity energy (J) and added damping (N·m·s/rad)."""
    plt = _pyplot()
    t, tlabel = time_axis(rec)
    fig, axes = plt.subplots(3, 1, figsize=_FIGSIZE, sharex=True)
    ax = axes[0]
    st = _channel(rec, "safety_state")
    if st is not None:
        ax.step(t, st, where="post", color="tab:blue", lw=1.2, label="safety state")
    flt = _channel(rec, "fault")
    top = max(len(SAFETY_STATES), len(FAULTS)) - 0.5
    axf: Axes | None = None
    if flt is not None:  # on its own axis, with its own names: a code is not a state
        axf = ax.twinx()
        axf.step(t, flt, where="post", color="tab:red", lw=1.0, ls="--", label="fault code")
        axf.set_yticks(range(len(FAULTS)))
        axf.set_yticklabels([f"{i} {s}" for i, s in enumerate(FAULTS)], fontsize=8, color="tab:red")
        axf.set_ylim(-0.5, top)
        axf.set_ylabel("fault", color="tab:red")
    ax.set_yticks(range(len(SAFETY_STATES)))
    ax.set_yticklabels([f"{i} {s}" for i, s in enumerate(SAFETY_STATES)], fontsize=8)
    ax.set_ylim(-0.5, top)
    ax.set_ylabel("safety state")
    if flt is not None and np.nanmax(flt) > 0:
        codes = sorted({int(c) for c in flt[np.isfinite(flt)] if c > 0})
        ax.text(
            0.01,
            0.85,
            "faults: " + ", ".join(FAULTS[c] if c < len(FAULTS) else str(c) for c in codes),
            transform=ax.transAxes,
            fontsize=8,
            color="tab:red",
        )
    _mark_gaps(ax, rec, t, label=True)
    _mark_revisions(ax, rec, t, label=True)
    _legend(ax, axf, fontsize=8)
    ax.grid(True, alpha=0.3)
    for ax, name, label, unit in (
        (axes[1], "pc_energy", "passivity observer energy", "energy, J"),
        (axes[2], "pc_damping", "damping added by the passivity controller", "damping, N·m·s/rad"),
    ):
        y = _channel(rec, name)
        if y is not None:
            ax.plot(t, y, color="tab:green" if name == "pc_energy" else "tab:orange", lw=1.0, label=label)
            _legend(ax, fontsize=8)
        else:
            ax.text(0.5, 0.5, "passivity controller off in this run", transform=ax.transAxes, ha="center")
        if name == "pc_energy":
            ax.axhline(0.0, color="0.4", lw=0.6)
        ax.set_ylabel(unit)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel(tlabel)
    return fig, f"Safety and passivity — {rec.title}", caption(rec)


def draw_timing(rec: Recording) -> Drawn:
    """Histograms of lateness and body time, µs, log count scale; deadline misses (> T/2) marked."""
    plt = _pyplot()
    period = _period(rec)
    fig, axes = plt.subplots(2, 1, figsize=_FIGSIZE)
    for ax, name, what in (
        (axes[0], "lateness", "wake-up lateness"),
        (axes[1], "body", "body (work) time"),
    ):
        y = _channel(rec, name)
        ax.set_yscale("log")
        ax.set_xlabel(f"{what}, µs")
        ax.set_ylabel("ticks")
        ax.grid(True, alpha=0.3, which="both")
        if y is None:
            ax.text(0.5, 0.5, f"no {name} channel", transform=ax.transAxes, ha="center")
            continue
        us = y[np.isfinite(y)] * 1e6
        limit = 0.5 * period * 1e6
        hi = max(float(us.max()) if len(us) else 1.0, limit * 1.1)
        bins = np.linspace(0.0, hi, 80)
        ax.hist(us, bins=bins, color="tab:blue", alpha=0.8, label=f"{what} ({len(us)} ticks)")
        if name == "lateness":
            misses = us[us > limit]
            n_miss = deadline_misses(rec)  # the same ticks: the one count, as the demo's summary says it
            ax.axvline(limit, color="tab:red", lw=1.2, ls="--", label=f"deadline miss > T/2 = {limit:.0f} µs")
            if len(misses):
                ax.hist(misses, bins=bins, color="tab:red", label=f"misses: {n_miss}")
                ax.plot(misses, np.ones_like(misses), "v", color="tab:red", ms=6)
            worst = us.max() if len(us) else 0.0
            ax.set_title(
                f"deadline misses: {n_miss} recorded ticks late by > T/2, max {worst:.0f} µs", fontsize=10
            )
        else:
            ax.axvline(period * 1e6, color="0.3", lw=1.0, ls=":", label=f"period T = {period * 1e6:.0f} µs")
            p99 = float(np.percentile(us, 99)) if len(us) else 0.0
            ax.set_title(f"p99 {p99:.0f} µs, max {us.max() if len(us) else 0:.0f} µs", fontsize=10)
        _legend(ax, fontsize=8)
    return fig, f"Loop timing at {1 / period:g} Hz — {rec.title}", caption(rec)


def plot_motion(rec: Recording, out: Path) -> Path:
    """:func:`draw_motion`, saved to ``out`` (its suffix is the format)."""
    return _finish(*draw_motion(rec), out)


def plot_torque(rec: Recording, out: Path) -> Path:
    """:func:`draw_torque`, saved to ``out``."""
    return _finish(*draw_torque(rec), out)


def plot_safety(rec: Recording, out: Path) -> Path:
    """:func:`draw_safety`, saved to ``out``."""
    return _finish(*draw_safety(rec), out)


def plot_timing(rec: Recording, out: Path) -> Path:
    """:func:`draw_timing`, saved to ``out``."""
    return _finish(*draw_timing(rec), out)


#: the figures of a recording, in order: file-name suffix, drawing function
FIGURES: Sequence[tuple[str, Callable[[Recording], Drawn]]] = (
    ("motion", draw_motion),
    ("torque", draw_torque),
    ("safety", draw_safety),
    ("timing", draw_timing),
)


def _role(rec: Recording, index: int) -> str:
    """A group's role in a teleoperation (``teleop.role`` of its set), else first / second."""
    ps = None
    with contextlib.suppress(HapticBoxError):
        ps = rec.params
    if ps is not None and ps.controller.mode.startswith("teleop-"):
        return str(ps.teleop.role)
    return ("first", "second")[min(index, 1)]


def group_time_axes(recs: Mapping[str, Recording]) -> tuple[dict[str, FloatArray], str]:
    """One time base for the targets of a recording of several: each target's device time ``t``
    plus its :data:`~hapticbox.host.recording.HOST_TIME_OFFSET` (host clock − device clock), from
    the earliest first sample, s; without offsets (a writer killed before its clean close), each
    target's own time from its first sample, and the label says they are not aligned."""
    offsets = {g: float(r.attrs.get(HOST_TIME_OFFSET, math.nan)) for g, r in recs.items()}
    own = {g: time_axis(r)[0] for g, r in recs.items()}
    t_ok = all("t" in r.channels and len(r.channels["t"]) for r in recs.values())
    if not (t_ok and all(math.isfinite(o) for o in offsets.values())):
        return own, "each target's own time from its first sample (not aligned), s"
    host = {g: r.channels["t"] + offsets[g] for g, r in recs.items()}
    t0 = min(float(h[0]) for h in host.values())
    return {g: h - t0 for g, h in host.items()}, "time on the host's clock from the first sample, s"


#: the longest step between two samples that one run of a clock spans, s: across a longer gap
#: (nothing recorded: a pause, a lost stream) the tracking error is not interpolated
RUN_GAP: Final = 0.1


def clock_runs(t: FloatArray, gap: float = RUN_GAP) -> list[slice]:
    """The runs of a time axis: the maximal slices over which t is finite and steps forward by
    more than 0 and at most ``gap`` s each sample. A clock that restarts (t steps back or
    repeats: a target restarted, a second START on a clock that resets) or a gap begins a new
    run; a non-finite t is in none."""
    t = np.asarray(t, dtype=np.float64)
    runs: list[slice] = []
    if len(t) == 0:
        return runs
    dt = np.diff(t)
    breaks = np.flatnonzero(~((dt > 0.0) & (dt <= gap))) + 1  # NaN steps break too
    edges = [0, *breaks.tolist(), len(t)]
    for a, b in itertools.pairwise(edges):
        if np.isfinite(t[a]):
            runs.append(slice(a, b))
    return runs


def interp_runs(x: FloatArray, xp: FloatArray, fp: FloatArray, gap: float = RUN_GAP) -> FloatArray:
    """f(x) from samples fp at times xp, linear, within one run of xp (:func:`clock_runs`) only:
    NaN at an x no run covers (before, after, in a gap) and at an x two runs cover (a restarted
    clock that overlaps its earlier run: which sample belongs there is not known, so it is not
    guessed). ``np.interp`` over all of xp assumes it increases and silently mixes the runs."""
    x = np.asarray(x, dtype=np.float64)
    out = np.full(len(x), np.nan)
    covered = np.zeros(len(x), dtype=np.int64)
    for r in clock_runs(xp, gap):
        ts, vs = np.asarray(xp[r], dtype=np.float64), np.asarray(fp[r], dtype=np.float64)
        inside = (x >= ts[0]) & (x <= ts[-1])
        out[inside] = np.interp(x[inside], ts, vs)
        covered += inside
    out[covered != 1] = np.nan
    return out


def _runs_broken(t: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """t and y with a NaN between runs (:func:`clock_runs`), so that a line never joins one run's
    last sample to the next run's first (back in time, or across a gap)."""
    runs = clock_runs(t)
    if len(runs) <= 1:
        return t, y
    nan = np.array([np.nan])
    ts = [part for r in runs for part in (t[r], nan)][:-1]
    ys = [part for r in runs for part in (y[r], nan)][:-1]
    return np.concatenate(ts), np.concatenate(ys)


def draw_teleop(recs: Mapping[str, Recording]) -> Drawn:
    """Leader vs follower on shared axes: knob angle θ (rad), the torque each motor wrote τ_out
    and each transducer measured τ_meas (N·m), and the tracking error θ_follower − θ_leader (rad,
    the leader's angle interpolated at the follower's times within one run of the leader's clock,
    :func:`interp_runs`; the lines break where a clock restarts)."""
    plt = _pyplot()
    times, tlabel = group_time_axes(recs)
    groups = list(recs)
    roles = {g: _role(recs[g], i) for i, g in enumerate(groups)}
    colors = dict(zip(groups, ("tab:blue", "tab:orange", "tab:green", "tab:red"), strict=False))
    fig, axes = plt.subplots(3, 1, figsize=_FIGSIZE, sharex=True)
    for g in groups:
        rec, t, who = recs[g], times[g], f"{g} ({roles[g]})"
        pos = _channel(rec, "position")
        if pos is not None:
            axes[0].plot(*_runs_broken(t, pos), color=colors.get(g), lw=1.0, label=f"{who}: θ estimated")
        for name, ls, what in (("tau_out", "-", "τ_out written"), ("tau_meas", "--", "τ_meas transducer")):
            y = _channel(rec, name)
            if y is not None:
                axes[1].plot(*_runs_broken(t, y), color=colors.get(g), lw=0.9, ls=ls, label=f"{who}: {what}")
    lead = next((g for g in groups if roles[g] == "leader"), groups[0])
    foll = next((g for g in groups if roles[g] == "follower"), groups[-1])
    lp, fp = _channel(recs[lead], "position"), _channel(recs[foll], "position")
    if lead != foll and lp is not None and fp is not None:
        err = fp - interp_runs(times[foll], times[lead], lp)
        axes[2].plot(
            *_runs_broken(times[foll], err), color="tab:purple", lw=0.9, label=f"θ {foll} − θ {lead}"
        )
        finite = err[np.isfinite(err)]
        if len(finite):
            rms = float(np.sqrt(np.mean(finite**2)))
            axes[2].set_title(f"tracking error: RMS {rms:.4f} rad over {len(finite)} samples", fontsize=10)
    else:
        axes[2].text(0.5, 0.5, "no leader and follower positions to compare", transform=axes[2].transAxes)
    for ax, ylabel in zip(axes, ("θ, rad", "knob torque, N·m", "θ error, rad"), strict=True):
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        _legend(ax, fontsize=8)
    axes[-1].set_xlabel(tlabel)
    path = next(iter(recs.values())).path
    title = f"Teleoperation: {' vs '.join(f'{g} ({roles[g]})' for g in groups)} — {path.name}"
    text = "\n".join(f"{g}: {settings_caption(recs[g]) or 'no set stored'}" for g in groups)
    return fig, title, text


def plot_groups(recs: Mapping[str, Recording], out_dir: str | Path, fmt: str = "png") -> list[Path]:
    """The figures of a recording of several targets: ``<stem>-teleop.<fmt>`` (:func:`draw_teleop`),
    then each target's four figures as ``<stem>-<group>-<figure>.<fmt>``; their paths."""
    check_format(fmt)
    if not recs:
        raise RecordingError("no target groups to plot")
    for g, rec in recs.items():
        if rec.n == 0:
            raise RecordingError(f"{rec.path.name}: group {g} holds no samples: nothing to plot")
    out = _out_dir(out_dir)
    plt = _pyplot()
    stem = next(iter(recs.values())).path.stem
    paths: list[Path] = []
    try:
        paths.append(_finish(*draw_teleop(recs), out / f"{stem}-teleop.{fmt}"))
        plt.close("all")
        for g, rec in recs.items():
            for suffix, draw in FIGURES:
                paths.append(_finish(*draw(rec), out / f"{stem}-{g}-{suffix}.{fmt}"))
                plt.close("all")
    finally:
        plt.close("all")
    return paths


def check_format(fmt: str) -> str:
    """``fmt`` if it is one of :data:`FORMATS`, else a ParameterError naming ``--format``."""
    if fmt not in FORMATS:
        raise ParameterError([("--format", f"{fmt!r}: must be one of {', '.join(FORMATS)}")])
    return fmt


def plot_recording(rec_or_path: Recording | str | Path, out_dir: str | Path, fmt: str = "png") -> list[Path]:
    """Write the four figures of a recording into ``out_dir`` as ``fmt`` (png, pdf or svg); return
    their paths."""
    check_format(fmt)
    rec = rec_or_path if isinstance(rec_or_path, Recording) else load(rec_or_path)
    if rec.n == 0:
        raise RecordingError(f"{rec.path.name} holds no samples: nothing to plot")
    out = _out_dir(out_dir)
    plt = _pyplot()
    stem = rec.path.stem
    paths: list[Path] = []
    try:
        for suffix, draw in FIGURES:
            paths.append(_finish(*draw(rec), out / f"{stem}-{suffix}.{fmt}"))
            plt.close("all")
    finally:
        plt.close("all")
    return paths
