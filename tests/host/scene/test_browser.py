"""The scene in a real browser: headless Chromium screenshots of `hbox view --local` and of a replay page.

Chromium (Debian package ``chromium``) is required: without it these tests
fail, they do not skip. The live test checks that the yellow mass, the green
spring and the blue knob are drawn, that the mass moves between shots taken
at different times, that the server listens on loopback only, and that it
dies when the command is SIGKILLed.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hapticbox.host.cli.main import main as hbox
from hapticbox.host.recording import Recorder, RunInfo
from hapticbox.host.rig import free_port
from hapticbox.host.scene.builder import CASE_STUDY_TOML, case_study_set
from hapticbox.target.device.sim import SimDevice
from hapticbox.target.loop.loop import Loop
from hapticbox.target.loop.telemetry import CHANNELS
from PIL import Image

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=800,600",
    "--virtual-time-budget=3000",
)


@pytest.fixture(scope="module")
def chromium() -> str:
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    pytest.fail("headless Chromium is required for the scene tests: apt-get install -y chromium")


def screenshot(chromium: str, url: str, out: Path, attempts: int = 3) -> Path:
    """One headless screenshot. Headless Chromium now and then hangs at start-up on a loaded
    machine (seen once in CI on the offline page, which renders in ~1 s otherwise): a hung
    browser is killed and started afresh, up to ``attempts`` times; what it draws is still
    checked by the caller."""
    errors = []
    for attempt in range(attempts):
        profile = out.with_suffix(f".profile{attempt}")
        cmd = [chromium, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={out}", url]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=40, check=False)
        except subprocess.TimeoutExpired:
            errors.append(f"attempt {attempt + 1}: chromium hung for 40 s")
            continue
        finally:
            shutil.rmtree(profile, ignore_errors=True)
        if out.exists():
            return out
        errors.append(f"attempt {attempt + 1}: no screenshot ({proc.returncode}): {proc.stderr[-1000:]}")
    pytest.fail("chromium wrote no screenshot: " + "; ".join(errors))


def classify(png: Path) -> dict[str, Any]:
    """Pixel counts of the scene's distinctive colours, and the yellow blob's centroid (x, y)."""
    with Image.open(png) as im:
        a = np.asarray(im.convert("RGB")).astype(np.float64) / 255.0
    mx, mn = a.max(axis=-1), a.min(axis=-1)
    d = mx - mn
    s = np.where(mx > 0, d / np.maximum(mx, 1e-9), 0.0)
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    dd = np.maximum(d, 1e-9)
    h = np.where(mx == r, ((g - b) / dd) % 6, np.where(mx == g, (b - r) / dd + 2, (r - g) / dd + 4)) * 60
    yellow = (h >= 40) & (h <= 65) & (s > 0.6) & (mx > 0.6)
    green = (h >= 100) & (h <= 160) & (s > 0.45) & (mx > 0.25)
    blue = (h >= 210) & (h <= 240) & (s > 0.6) & (mx > 0.4)
    ys, xs = np.nonzero(yellow)
    centroid = (float(xs.mean()), float(ys.mean())) if len(xs) else (float("nan"), float("nan"))
    return {
        "yellow": int(yellow.sum()),
        "green": int(green.sum()),
        "blue": int(blue.sum()),
        "centroid": centroid,
    }


def _assert_drawn(c: dict[str, Any], what: str) -> None:
    assert c["yellow"] > 1500, f"{what}: the yellow mass is missing ({c})"
    assert c["green"] > 300, f"{what}: the green spring is missing ({c})"
    assert c["blue"] > 300, f"{what}: the blue knob is missing ({c})"


def _wait_http(url: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as resp:
                if resp.status == 200:
                    return
        except (urllib.error.URLError, OSError):
            pass
        if time.monotonic() > deadline:
            pytest.fail(f"{url} did not answer within {timeout:g} s")
        time.sleep(0.1)


def test_live_scene_draws_and_moves_and_dies_with_the_command(
    chromium: str, tmp_path: Path, procs: Any
) -> None:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    view = subprocess.Popen(
        [sys.executable, "-m", "hapticbox.host.cli.main", "view", "--local", "--seconds", "90"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    err_lines: list[str] = []
    got_pid = threading.Event()

    def read_err() -> None:
        assert view.stderr is not None
        for line in view.stderr:
            err_lines.append(line)
            if "server pid" in line:
                got_pid.set()

    threading.Thread(target=read_err, daemon=True).start()
    try:
        assert view.stdout is not None
        url = procs.read_line_with(view.stdout, "meshcat: ", 30.0).split("meshcat: ", 1)[1].strip()
        assert url.startswith("http://127.0.0.1:")
        assert got_pid.wait(10.0), "".join(err_lines)
        server_pid = int(
            next(ln for ln in err_lines if "server pid" in ln).rsplit("server pid", 1)[1].strip(" )\n")
        )
        socks = procs.listening(server_pid)
        assert socks
        assert {addr for addr, _ in socks} == {"127.0.0.1"}, socks
        _wait_http(url, 10.0)
        shots = []
        for i in range(5):  # bounded; the operator's script holds still at times, so retry a little
            c = classify(screenshot(chromium, url, tmp_path / f"live{i}.png"))
            _assert_drawn(c, f"live shot {i}")
            shots.append(c["centroid"])
            xs = [x for x, _ in shots]
            if max(xs) - min(xs) > 4.0:
                break  # moved: no more shots needed
        xs = [x for x, _ in shots]
        assert max(xs) - min(xs) > 4.0, f"the mass did not move between shots: centroids {shots}"
        assert view.poll() is None, "".join(err_lines)
        os.kill(view.pid, signal.SIGKILL)
        view.wait(timeout=5)
        assert procs.wait_gone(server_pid, 5.0), "the meshcat server outlived the SIGKILLed hbox view"
    finally:
        if view.poll() is None:
            view.kill()
        view.wait()


def test_replay_page_renders_offline(chromium: str, tmp_path: Path) -> None:
    pset = case_study_set()
    loop = Loop(SimDevice(pset.sim, 1.0 / pset.loop.rate), pset)
    loop.start()
    run = tmp_path / "case.h5"
    with Recorder(run, CHANNELS, RunInfo.from_params(pset, device_id="sim")) as r:
        loop.run(ticks=2000)
        first, rows = loop.ring.drain()
        r.append_rows(first, rows, CHANNELS)
    page = tmp_path / "case.html"
    assert hbox(["view", "--replay", str(run), "-o", str(page)]) == 0
    c = classify(screenshot(chromium, page.as_uri(), tmp_path / "replay.png"))
    _assert_drawn(c, "replay page")


def test_view_usage_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert hbox(["view", "--replay", str(tmp_path / "none.h5")]) == 2
    assert "does not exist" in capsys.readouterr().err
    nobody = f"tcp/127.0.0.1:{free_port()}"
    assert hbox(["view", "dev-1", "--connect", nobody]) == 2
    assert "cannot open the zenoh session" in capsys.readouterr().err
    assert hbox(["view", "--local", "--rate", "10"]) == 2
    assert "30 Hz" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        hbox(["view", "--local", "--replay", "x.h5"])
    assert e.value.code == 2


def test_remote_scene_of_a_running_target(chromium: str, tmp_path: Path, procs: Any) -> None:
    """`hbox view ID` on an hbox-target process: drawn, moving, reshaped by a deploy."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    set_file = tmp_path / "case.toml"
    set_file.write_text(CASE_STUDY_TOML)
    exe = Path(sys.executable).parent / "hbox-target"
    target = subprocess.Popen(
        [str(exe), "--id", "scene", "--listen", endpoint, "--set", str(set_file)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    view = None
    try:
        assert target.stdout is not None
        procs.read_line_with(target.stdout, "ready", 30.0)
        assert hbox(["start", "scene", "--detach", "--connect", endpoint]) == 0  # watchdog off in the set
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        view = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hapticbox.host.cli.main",
                "view",
                "scene",
                "--connect",
                endpoint,
                "--seconds",
                "90",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        assert view.stdout is not None
        url = procs.read_line_with(view.stdout, "meshcat: ", 30.0).split("meshcat: ", 1)[1].strip()
        assert url.startswith("http://127.0.0.1:")
        _wait_http(url, 10.0)
        shots = []
        for i in range(3):
            c = classify(screenshot(chromium, url, tmp_path / f"remote{i}.png"))
            _assert_drawn(c, f"remote shot {i}")
            shots.append(c)
            if i == 1 and abs(shots[1]["centroid"][0] - shots[0]["centroid"][0]) > 4.0:
                break
        xs = [c["centroid"][0] for c in shots]
        assert max(xs) - min(xs) > 4.0, f"the mass did not move between shots: {shots}"
        # a deploy with a larger pinion and a stiffer spring reshapes the scene
        assert (
            hbox(
                [
                    "set",
                    "environment.pinion_radius=0.04",
                    "environment.linear_stiffness=2000",
                    "--connect",
                    endpoint,
                ]
            )
            == 0
        )
        assert view.stderr is not None
        procs.read_line_with(view.stderr, "applied to the scene", 10.0)
        assert view.poll() is None
        view.send_signal(signal.SIGINT)
        _, err = view.communicate(timeout=20)
        assert "1 rebuilds after deploys" in err, err
    finally:
        if view is not None and view.poll() is None:
            view.kill()
        target.send_signal(signal.SIGTERM)
        target.communicate(timeout=20)
