"""A recording of two targets (a group each, ``Recorder(groups=...)``): read per group, refused by
a one-target reader, drawn on one time base from the groups' host clock offsets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.errors import RecordingError
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main as hbox
from hapticbox.host.plots import draw_teleop, group_time_axes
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
