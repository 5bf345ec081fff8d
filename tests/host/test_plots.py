"""Plots of a recording: four PNGs, non-empty, titled with the run; hbox plot and its errors."""

from __future__ import annotations

import itertools
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from hapticbox.common.errors import ParameterError, RecordingError
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main as hbox
from hapticbox.host.plots import (
    FIGURES,
    caption,
    lay_out,
    plot_recording,
    revision_changes,
    settings_caption,
    time_axis,
    torque_differences,
)
from hapticbox.host.recording import Recorder, RunInfo, load
from hapticbox.target.device.sim import SimDevice
from hapticbox.target.loop.loop import Loop
from hapticbox.target.loop.telemetry import CHANNELS
from PIL import Image

THESIS_SET = Path(__file__).resolve().parents[2] / "deploy" / "params" / "thesis-disk-impedance.toml"
KINDS = ("motion", "torque", "safety", "timing")


@pytest.fixture(scope="module")
def run_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ParameterSet]:
    pset = ParameterSet.load(THESIS_SET).with_values({"safety.watchdog": False, "passivity.enabled": True})
    loop = Loop(SimDevice(pset.sim, 1.0 / pset.loop.rate), pset)
    loop.start()
    path = tmp_path_factory.mktemp("plots") / "flick.h5"
    with Recorder(path, CHANNELS, RunInfo.from_params(pset, device_id="sim")) as r:
        for k in range(4):
            loop.run(ticks=500)
            first, rows = loop.ring.drain()
            if k == 2:
                first, rows = first + 50, rows[50:]
            rows[::97, CHANNELS.index("lateness")] = 0.7e-3  # a few deadline misses to mark
            r.append_rows(first, rows, CHANNELS)
    return path, pset


def _title(png: Path) -> str:
    with Image.open(png) as im:
        return str(im.text["Title"])  # type: ignore[attr-defined]


def test_four_titled_pngs(run_file: tuple[Path, ParameterSet], tmp_path: Path) -> None:
    path, pset = run_file
    paths = plot_recording(path, tmp_path / "out")
    assert [p.name for p in paths] == [f"flick-{k}.png" for k in KINDS]
    for p in paths:
        with Image.open(p) as im:
            assert im.format == "PNG"
            assert im.size[0] >= 1000
            pixels = np.asarray(im.convert("L"))
        assert pixels.std() > 10, f"{p.name} looks blank"
        title = _title(p)
        assert "flick.h5" in title
        assert "thesis-disk-impedance" in title
        assert pset.hash[:8] in title
    assert "estimated vs truth" in _title(paths[0])


def _description(png: Path) -> str:
    with Image.open(png) as im:
        return str(im.text["Description"])  # type: ignore[attr-defined]


def test_every_figure_says_which_plant_operator_and_settings_made_it(
    run_file: tuple[Path, ParameterSet], tmp_path: Path
) -> None:
    path, pset = run_file
    caption = settings_caption(load(path))
    op = pset.sim.operator
    assert caption.startswith("simulator: rigid plant, operator ")
    assert f"'{op.script}'" in caption
    assert f"hand {op.hand_inertia:g} kg·m²" in caption
    assert f"seed {pset.sim.seed}" in caption
    assert f"estimator {pset.estimator.name}" in caption
    assert f"k {pset.environment.stiffness:g} N·m/rad" in caption
    assert "passivity on" in caption
    for p in plot_recording(path, tmp_path / "cap"):
        assert _description(p) == caption
    chain = pset.with_values({"sim.plant.chain_compliance": True})
    other = tmp_path / "chain.h5"
    cols = {"t": np.arange(10) * 1e-3, "theta_true": np.zeros(10)}
    with Recorder(other, list(cols), RunInfo.from_params(chain, device_id="sim")) as r:
        r.append(0, cols)
    assert settings_caption(load(other)).startswith("simulator: compliant chain plant")


def test_the_torque_errors_follow_the_sign_convention(run_file: tuple[Path, ParameterSet]) -> None:
    path, _ = run_file
    rec = load(path)
    diffs = torque_differences(rec)
    assert set(diffs) == {"rendering: τ_meas − τ_ref", "motor: −τ_out − τ_ref"}
    ref, out = rec.channels["tau_ref"], rec.channels["tau_out"]
    assert np.max(np.abs(ref)) > 0.05  # the operator moved it: something was rendered
    # open-loop impedance: the motor writes −τ_ref except where the safety layer or the
    # passivity controller act, so the motor error is small next to the torque itself
    motor = diffs["motor: −τ_out − τ_ref"]
    np.testing.assert_allclose(motor, -out - ref)
    assert np.median(np.abs(motor)) < 0.1 * np.median(np.abs(ref))
    np.testing.assert_allclose(diffs["rendering: τ_meas − τ_ref"], rec.channels["tau_meas"] - ref)


def test_without_truth_the_monitor_encoder_is_the_reference(tmp_path: Path) -> None:
    path = tmp_path / "hw.h5"
    n = 800
    t = np.arange(n) * 1e-3
    cols = {"t": t, "position": np.sin(t), "velocity": np.cos(t), "theta_monitor": np.sin(t) + 1e-4}
    cols |= {"lateness": np.full(n, 2e-6), "body": np.full(n, 5e-5), "tau_out": np.zeros(n)}
    with Recorder(
        path, list(cols), RunInfo(params_name="hw", params_hash="c0ffee" * 10, loop_rate=1000.0)
    ) as r:
        r.append(0, cols)
    paths = plot_recording(load(path), tmp_path)
    assert "estimated vs monitor encoder" in _title(paths[0])
    assert "hw (c0ffeec0)" in _title(paths[3])


def test_hbox_plot_writes_into_the_folder(
    run_file: tuple[Path, ParameterSet], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = run_file
    assert hbox(["plot", str(path), "-o", str(tmp_path / "figs")]) == 0
    out = capsys.readouterr()
    listed = out.out.split()
    assert len(listed) == 4
    assert all(Path(p).stat().st_size > 10_000 for p in listed)
    assert "50 lost in 1 gaps" in out.err


def test_an_empty_recording_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "empty.h5"
    Recorder(path, ["x"]).close()
    with pytest.raises(RecordingError, match="no samples"):
        plot_recording(path, tmp_path)


def test_hbox_plot_bad_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"\x89HDF junk")
    assert hbox(["plot", str(bad), "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hbox plot: error: ")
    assert "not a readable HDF5" in err
    assert hbox(["plot", str(tmp_path / "none.h5")]) == 2
    assert "does not exist" in capsys.readouterr().err


# --- formats, revision markers, captions that follow the set, legends off the data ----------

MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-"}


@pytest.fixture(scope="module")
def deployed_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, int]:
    """A run with a live set at tick 1200 (stiffness 2 → 5, revision 2), once with revision 2's
    set stored (as Recorded.save stores it) and once without (as hbox record has it)."""
    pset = ParameterSet.load(THESIS_SET).with_values({"safety.watchdog": False})
    loop = Loop(SimDevice(pset.sim, 1.0 / pset.loop.rate), pset)
    loop.start()
    loop.run(ticks=1200)
    stiffer = pset.with_values({"environment.stiffness": 5.0})
    loop.deploy(stiffer, 2)
    loop.run(ticks=1300)
    first, rows = loop.ring.drain()
    where = tmp_path_factory.mktemp("revisions")
    paths = []
    for name, extra in (("stored", {"params_toml_r2": stiffer.to_toml()}), ("bare", {})):
        path = where / f"{name}.h5"
        with Recorder(path, CHANNELS, RunInfo.from_params(pset, device_id="sim", extra=extra)) as r:
            r.append_rows(first, rows, CHANNELS)
        paths.append(path)
    change = int(np.flatnonzero(np.diff(rows[:, CHANNELS.index("revision")]))[0]) + 1
    return paths[0], paths[1], change


@pytest.mark.parametrize("fmt", ["png", "pdf", "svg"])
def test_figures_in_each_format(deployed_file: tuple[Path, Path, int], tmp_path: Path, fmt: str) -> None:
    path, _, _ = deployed_file
    paths = plot_recording(path, tmp_path, fmt)
    assert [p.name for p in paths] == [f"stored-{k}.{fmt}" for k in KINDS]
    for p in paths:
        head = p.read_bytes()[:400]
        if fmt == "svg":
            assert b"<svg" in head, head
        else:
            assert head.startswith(MAGIC[fmt]), head[:10]
        assert p.stat().st_size > 10_000


def test_a_bad_format_is_refused_naming_it(deployed_file: tuple[Path, Path, int], tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="--format") as info:
        plot_recording(deployed_file[0], tmp_path, "jpeg")
    assert "png, pdf, svg" in info.value.errors[0][1]
    assert list(tmp_path.iterdir()) == []  # refused before anything was drawn


def test_hbox_plot_format_svg(
    deployed_file: tuple[Path, Path, int], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert hbox(["plot", str(deployed_file[0]), "-o", str(tmp_path), "--format", "svg"]) == 0
    listed = capsys.readouterr().out.split()
    assert [Path(p).suffix for p in listed] == [".svg"] * 4
    assert 'id="revision-2"' in Path(listed[0]).read_text(encoding="utf-8")  # the marker, in the file


def test_a_live_set_is_marked_on_every_time_axis(deployed_file: tuple[Path, Path, int]) -> None:
    path, _, change = deployed_file
    rec = load(path)
    t, _ = time_axis(rec)
    assert revision_changes(rec) == [(change, 2)]
    assert t[change] == pytest.approx(1.2, abs=2e-3)
    for kind in ("motion", "torque", "safety"):
        fig, _, _ = dict(FIGURES)[kind](rec)
        try:
            marked = [ax for ax in fig.axes if any(ln.get_gid() == "revision-2" for ln in ax.get_lines())]
            assert marked, kind
            for ax in marked:
                (line,) = [ln for ln in ax.get_lines() if ln.get_gid() == "revision-2"]
                assert line.get_xdata()[0] == pytest.approx(t[change])
                assert any(x.get_gid() == "revision-2-label" and "rev 2" in x.get_text() for x in ax.texts)
        finally:
            plt.close(fig)


def test_the_caption_follows_the_set_in_force(deployed_file: tuple[Path, Path, int], tmp_path: Path) -> None:
    stored, bare, change = deployed_file
    rec = load(stored)
    t, _ = time_axis(rec)
    text = caption(rec)
    assert text.startswith(settings_caption(rec))  # the first set, as before
    assert "k 2 N·m/rad" in text  # ... which it names
    assert f"then at {t[change]:.2f} s revision 2: environment.stiffness 2.0 → 5.0" in text
    png = plot_recording(stored, tmp_path / "png")[1]
    assert _description(png) == text
    unknown = caption(load(bare))
    assert f"then at {t[change]:.2f} s revision 2: set not stored in this recording" in unknown


def test_legends_are_outside_the_data(deployed_file: tuple[Path, Path, int]) -> None:
    rec = load(deployed_file[0])
    for kind, draw in FIGURES:
        fig = lay_out(*draw(rec))  # as saved
        try:
            fig.canvas.draw()
            boxes = [ax.get_window_extent() for ax in fig.axes]
            boxes += [t.get_window_extent() for ax in fig.axes for t in ax.get_yticklabels() if t.get_text()]
            legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
            assert legends, kind
            for lg in legends:
                lb = lg.get_window_extent()
                assert not any(lb.overlaps(b) for b in boxes), (
                    f"{kind}: a legend covers an axes or its tick labels"
                )
                assert lb.x1 <= fig.bbox.x1 + 1, f"{kind}: a legend is cut off"
        finally:
            plt.close(fig)


def test_a_revision_channel_full_of_changes_is_marked_a_bounded_number_of_times(tmp_path: Path) -> None:
    """A damaged or synthetic file whose revision changes every sample: the figures mark at most
    MAX_MARKS of them and say how many more (8191 text labels took matplotlib minutes), and a
    revision that falls back (a damaged file's zeros) is no change."""
    from hapticbox.host.plots import MAX_MARKS, revision_changes, revision_notes

    path = tmp_path / "many.h5"
    n = 2000
    rev = np.arange(n, dtype=float)
    rev[100:110] = 0.0  # zeros in the middle: not ten changes back and forth
    with Recorder(path, ["t", "revision"]) as r:
        r.append(0, {"t": np.arange(n) * 1e-3, "revision": rev})
    rec = load(path)
    changes = revision_changes(rec)
    assert [i for i, _ in changes[:3]] == [1, 2, 3]
    assert all(b > a for (_, a), (_, b) in itertools.pairwise(changes))  # only growing
    notes = revision_notes(rec)
    assert len(notes) == MAX_MARKS + 1
    assert notes[-1] == f"and {len(changes) - MAX_MARKS} more revisions (not marked)"
