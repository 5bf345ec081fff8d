"""A recording of two targets (a group each, ``Recorder(groups=...)``): read per group, refused by
a one-target reader, drawn on one time base from the groups' host clock offsets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.errors import RecordingError
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main as hbox
from hapticbox.host.plots import clock_runs, draw_teleop, group_time_axes, interp_runs
from hapticbox.host.recorded import revision_sets
from hapticbox.host.recording import (
    HOST_TIME_OFFSET,
    Recorder,
    RunInfo,
    load,
    load_groups,
    recording_groups,
)

RATE = 1000.0
N = 3000
#: the follower's device clock runs 7.25 s behind the leader's; the follower lags by 40 ms
CLOCK = {"lead": 0.0, "foll": 7.25}
LAG = 0.04


def _info(role: str, peer: str) -> RunInfo:
    pset = ParameterSet.from_dict(
        {"controller": {"mode": "teleop-position-position"}, "teleop": {"peer": peer, "role": role}}
    )
    return RunInfo.from_params(pset, device_id="lead" if role == "leader" else "foll")


def _write(path: Path, *, offsets: bool = True) -> None:
    infos = {"lead": _info("leader", "foll"), "foll": _info("follower", "lead")}
    with Recorder(path, ["t", "position", "tau_out", "revision"], groups=infos) as r:
        for g in ("lead", "foll"):
            host = np.arange(N) / RATE + (0.5 if g == "foll" else 0.0)  # the follower starts later
            theta = np.sin(2 * np.pi * 0.5 * (host - (LAG if g == "foll" else 0.0)))
            t = host - CLOCK[g]
            cols = {"t": t, "position": theta, "tau_out": 0.1 * theta, "revision": np.ones(N)}
            cols["revision"][N // 2 :] = 2.0
            r.append(1000, cols, group=g)
            r.add_set(2, "name = 'second'\n", group=g)
            if offsets:
                r.add_attrs({HOST_TIME_OFFSET: CLOCK[g] + 0.002}, group=g)  # 2 ms publication latency


def test_groups_are_read_one_by_one_and_a_one_target_reader_is_told(tmp_path: Path) -> None:
    path = tmp_path / "pair.h5"
    _write(path)
    assert recording_groups(path) == ["lead", "foll"]
    with pytest.raises(RecordingError, match=r"holds the recordings of 2 targets \(lead, foll\)"):
        load(path)
    with pytest.raises(RecordingError, match="has no group 'nosuch': its groups are lead, foll"):
        load(path, group="nosuch")
    recs = load_groups(path)
    assert list(recs) == ["lead", "foll"]
    for g, rec in recs.items():
        assert rec.group == g
        assert rec.complete
        assert rec.n == N
        assert rec.seq[0] == 1000
        assert f"{path.name}:{g}" in rec.title
        assert revision_sets(rec.attrs)[2] == "name = 'second'\n"  # each group keeps its sets
    assert recs["foll"].params is not None
    assert recs["foll"].params.teleop.role == "follower"


def test_a_one_target_recording_reads_as_before(tmp_path: Path) -> None:
    path = tmp_path / "one.h5"
    with Recorder(path, ["t", "x"], RunInfo(device_id="box1")) as r:
        r.append(0, {"t": np.arange(10.0), "x": np.ones(10)})
    assert recording_groups(path) == []
    rec = load(path)
    assert (rec.group, rec.n, rec.attrs["format"]) == ("", 10, "hapticbox recording v1")
    assert list(load_groups(path)) == ["box1"]


def test_one_time_base_from_the_offsets_and_the_tracking_error(tmp_path: Path) -> None:
    path = tmp_path / "pair.h5"
    _write(path)
    recs = load_groups(path)
    times, label = group_time_axes(recs)
    assert label == "time on the host's clock from the first sample, s"
    assert times["lead"][0] == pytest.approx(0.0)
    assert times["foll"][0] == pytest.approx(0.5)  # 7.25 s of clock difference taken out
    fig, title, text = draw_teleop(recs)
    assert title.startswith("Teleoperation: lead (leader) vs foll (follower)")
    assert "lead: " in text
    assert "foll: " in text
    err_line = fig.axes[2].get_lines()[0]
    err = np.asarray(err_line.get_ydata(), dtype=float)
    err = err[np.isfinite(err)]
    # θ_f(t) = θ_l(t − 40 ms): the error is the lag's, |Δθ| ≤ ω_max·LAG = π·0.04
    assert 0.05 < float(np.abs(err).max()) <= np.pi * LAG + 1e-3
    assert "RMS" in fig.axes[2].get_title()


def test_without_offsets_the_axes_say_they_are_not_aligned(tmp_path: Path) -> None:
    path = tmp_path / "killed.h5"
    _write(path, offsets=False)
    _, label = group_time_axes(load_groups(path))
    assert "not aligned" in label


def test_hbox_plot_draws_the_pair_then_each_side(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "pair.h5"
    _write(path)
    assert hbox(["plot", str(path), "-o", str(tmp_path / "fig")]) == 0
    cap = capsys.readouterr()
    names = [Path(p).name for p in cap.out.split()]
    assert names[0] == "pair-teleop.png"
    assert "pair-lead-motion.png" in names
    assert "pair-foll-timing.png" in names
    assert f"{path}: lead: {N} samples" in cap.err


def test_interpolation_stays_within_one_run_of_a_clock() -> None:
    # a run 0 … 1 s, a gap of 0.5 s, a run 1.5 … 2 s, then a restart back to 1.8 … 2.2 s
    xp = np.concatenate([np.arange(0, 1001), np.arange(1500, 2001), np.arange(1800, 2201)]) / RATE
    fp = np.concatenate([np.zeros(1001), np.ones(501), 2 * np.ones(401)])
    assert [(r.start, r.stop) for r in clock_runs(xp)] == [(0, 1001), (1001, 1502), (1502, 1903)]
    x = np.array([0.5, 1.2, 1.6, 1.9, 2.1, 2.5])
    got = interp_runs(x, xp, fp)
    # in the first run; in the gap; in the second only; where both later runs overlap; in the
    # third only; after every run
    assert got[0] == 0.0
    assert got[2] == 1.0
    assert got[4] == 2.0
    assert np.isnan(got[[1, 3, 5]]).all(), got


def test_the_tracking_error_is_not_made_up_across_a_leader_clock_restart(tmp_path: Path) -> None:
    """The leader's target restarts 1.5 s in and its clock steps back 0.5 s (on the common time
    base its second run overlaps its first from 1.0 to 1.5 s); the restarted leader's knob runs
    0.5 rad higher, and the follower tracks it 40 ms late. ``np.interp`` over the leader's whole
    clock took one run's angle for the other's there (errors of 0.5 rad that never happened)."""
    path = tmp_path / "restart.h5"
    infos = {"lead": _info("leader", "foll"), "foll": _info("follower", "lead")}
    host_f = np.arange(2500) / RATE  # the follower: 0 … 2.5 s, one run
    run1 = np.arange(1500) / RATE
    run2 = 1.0 + np.arange(1500) / RATE  # the leader's second run, from 1.0 s on the common base

    def leader(t: np.ndarray, second: bool) -> np.ndarray:
        return np.sin(2 * np.pi * 0.5 * t) + (0.5 if second else 0.0)

    host_l = np.concatenate([run1, run2])
    theta_l = np.concatenate([leader(run1, False), leader(run2, True)])
    theta_f = np.where(host_f - LAG < 1.5, leader(host_f - LAG, False), leader(host_f - LAG, True))
    with Recorder(path, ["t", "position", "tau_out"], groups=infos) as r:
        for g, host, theta in (("lead", host_l, theta_l), ("foll", host_f, theta_f)):
            r.append(0, {"t": host - CLOCK[g], "position": theta, "tau_out": 0.1 * theta}, group=g)
            r.add_attrs({HOST_TIME_OFFSET: CLOCK[g]}, group=g)
    recs = load_groups(path)
    fig, _, _ = draw_teleop(recs)
    line = fig.axes[2].get_lines()[0]
    t = np.asarray(line.get_xdata(), dtype=float)
    err = np.asarray(line.get_ydata(), dtype=float)
    eps = 1e-6  # s: the runs' edge samples, on either side by rounding
    overlap = (t > 1.0 + eps) & (t < 1.499 - eps)  # both leader runs there
    assert np.isnan(err[overlap]).all(), "an error was made up where the leader's two runs overlap"
    # elsewhere (once the follower's 40 ms lag is past the restart) it is the lag's, |Δθ| ≤ π·LAG
    clear = np.isfinite(t) & ~(t > 1.0 - eps) | (t > 1.5 + LAG + eps)
    assert np.isfinite(err[clear & (t < 2.499 - eps)]).all()
    assert float(np.nanmax(np.abs(err[clear]))) <= np.pi * LAG + 1e-3
    # the leader's angle is drawn as two runs, not joined back in time
    lead_line = fig.axes[0].get_lines()[0]
    assert np.isnan(np.asarray(lead_line.get_ydata(), dtype=float)).sum() == 1
