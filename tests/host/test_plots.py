"""Plots of a recording: four PNGs, non-empty, titled with the run; hbox plot and its errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.errors import RecordingError
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main as hbox
from hapticbox.host.plots import plot_recording, settings_caption, torque_differences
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
