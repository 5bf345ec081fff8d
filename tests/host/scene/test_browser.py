"""The scene in a real browser: headless Chromium screenshots of `hbox view --local` and of a replay page.

Chromium (Debian package ``chromium``) is required: without it these tests
fail, they do not skip. One browser per test is driven over the DevTools
protocol (tests/hbox_browser.py): the tests wait until a screenshot shows the
yellow mass, the green spring and the blue knob, then until the mass has
moved, each with a generous bound. The live test also checks that the server
listens on loopback only and dies when the command is SIGKILLed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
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
from hbox_browser import Browser, BrowserError
from PIL import Image


@pytest.fixture
def browser() -> Iterator[Browser]:
    with Browser() as b:
        yield b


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


def _drawn(png: Path) -> dict[str, Any] | None:
    """The classification once the scene is drawn (mass, spring and knob), else None."""
    c = classify(png)
    if c["yellow"] > 1500 and c["green"] > 300 and c["blue"] > 300:
        return c
    return None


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


def _watch_moving(browser: Browser, url: str, shots: Callable[[int], Path], alive: Callable[[], str]) -> None:
    """Open ``url``, wait until the scene is drawn, then until the mass has moved by more than
    4 px between two screenshots (the operator's script holds still at times). Bounded by
    generous timeouts; ``alive`` says why the scene's command is gone, or "" while it runs."""
    browser.navigate(url)
    try:
        first = browser.wait_for(shots, _drawn, timeout=90.0, what="the scene drawn")
        x0 = first["centroid"][0]

        def moved(png: Path) -> dict[str, Any] | None:
            c = _drawn(png)
            if c is None:
                raise AssertionError(f"the scene is no longer drawn: {classify(png)}")
            return c if abs(c["centroid"][0] - x0) > 4.0 else None

        browser.wait_for(lambda i: shots(1000 + i), moved, timeout=60.0, what="the mass moving")
    except (BrowserError, AssertionError) as e:
        pytest.fail(f"{e}{alive()}")


def test_live_scene_draws_and_moves_and_dies_with_the_command(
    browser: Browser, tmp_path: Path, procs: Any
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

        def alive() -> str:
            code = view.poll()
            return "" if code is None else f"; hbox view exited ({code}): {''.join(err_lines)}"

        _watch_moving(browser, url, lambda i: tmp_path / f"live{i}.png", alive)
        assert view.poll() is None, "".join(err_lines)
        os.kill(view.pid, signal.SIGKILL)
        view.wait(timeout=5)
        assert procs.wait_gone(server_pid, 5.0), "the meshcat server outlived the SIGKILLed hbox view"
    finally:
        if view.poll() is None:
            view.kill()
        view.wait()


def test_replay_page_renders_offline(browser: Browser, tmp_path: Path) -> None:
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
    browser.navigate(page.as_uri())
    try:
        browser.wait_for(
            lambda i: tmp_path / f"replay{i}.png", _drawn, timeout=90.0, what="the replay page drawn"
        )
    except BrowserError as e:
        pytest.fail(str(e))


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


def test_remote_scene_of_a_running_target(browser: Browser, tmp_path: Path, procs: Any) -> None:
    """`hbox view ID` on an hbox-target process: drawn, moving, reshaped by a deploy."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    set_file = tmp_path / "case.toml"
    set_file.write_text(CASE_STUDY_TOML)
    exe = Path(sys.executable).parent / "hbox-target"
    target = subprocess.Popen(
        [str(exe), "--id", "scene", "--listen", endpoint, "--params", str(set_file)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    view = None
    try:
        assert target.stdout is not None
        procs.read_line_with(target.stdout, "ready", 30.0)
        assert hbox(["start", "scene", "--detach", "--connect", endpoint]) == 0  # watchdog off in the set
        env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONFAULTHANDLER="1")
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

        def alive() -> str:
            code = view.poll() if view is not None else None
            return "" if code is None else f"; hbox view exited ({code})"

        _watch_moving(browser, url, lambda i: tmp_path / f"remote{i}.png", alive)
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
        try:
            _, err = view.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            view.send_signal(signal.SIGABRT)  # PYTHONFAULTHANDLER: every thread's stack to stderr
            _, err = view.communicate(timeout=20)
            pytest.fail(f"hbox view did not exit within 20 s of SIGINT:\n{err[-6000:]}")
        assert "1 rebuilds after deploys" in err, err
        assert view.returncode == 130, err  # Ctrl-C: 130, after the clean-up that printed the above
    finally:
        if view is not None and view.poll() is None:
            view.kill()
        target.send_signal(signal.SIGTERM)
        target.communicate(timeout=20)
