"""The README's walkthrough (the ``<!-- walkthrough ... -->`` block: target, list, deploy, set,
start, record, plot, view), run for real, command by command, as a newcomer types it.

What the test adds, and why the rest is left as written:

* **A free port, multicast off.** ``hbox-target`` gets ``--listen tcp/127.0.0.1:PORT`` (loopback,
  as its default; multicast scouting is off by default) and every ``hbox`` command
  ``HBOX_ZENOH_CONFIG``, a client config of that port: the README's commands themselves are
  unchanged.
* **The shared-machine settings** (``loop.overrun_storm`` 10000 ticks, ``safety.heartbeat_timeout``
  2 s: on a loaded 2-core machine a stall must not fault the loop mid-walkthrough, the most
  common CI flake here). ``hbox-target`` gets them as ``--set``; the walkthrough's ``hbox deploy``
  then replaces the whole set with the file's own values, so they are also appended to the
  walkthrough's ``hbox set`` line (the one place it sets fields, before the start).
* **Background commands** (``&``) run as child processes; the test waits for the target's
  ``ready`` line before the next command (a newcomer waits for it too), and for ``hbox start``
  to end on its own (``--seconds 30``: exit 0) after the recording and the plot.
* ``hbox view`` serves the scene until Ctrl-C: the test waits for its ``meshcat:`` URL, then
  sends SIGINT and expects 130, every command's Ctrl-C exit.

Checked: every command exits 0 (``view``: 130 after Ctrl-C), ``hbox list`` prints what the
README's comment says, the recording has the knob moving while running (the position range is
over 100 counts, about 0.044 rad) and the figures exist.
"""

from __future__ import annotations

import os
import shlex
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
from hapticbox.host.recording import load
from hbox_test_io import boot_target, read_line_with

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
SHARED = {"loop.overrun_storm": "10000", "safety.heartbeat_timeout": "2.0"}
BOUND = 600.0  # s for one foreground command (hbox plot took over 180 s on a loaded 2-core machine)


def walkthrough() -> list[tuple[str, bool, str]]:
    """(command, in the background, the README's comment) for each command of the block."""
    lines = (REPO / "README.md").read_text(encoding="utf-8").splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("<!-- walkthrough"))
    assert lines[start + 1] == "```sh", "the walkthrough marker must stand right above its ```sh block"
    end = next(i for i in range(start + 2, len(lines)) if lines[i].startswith("```"))
    out: list[tuple[str, bool, str]] = []
    for raw in lines[start + 2 : end]:
        code, _, comment = raw.partition("#")
        code = code.strip()
        background = code.endswith("&") and not code.endswith("&&")
        parts = [p.strip() for p in code.removesuffix("&").split("&&")]
        for i, part in enumerate(parts):
            out.append((part, background and i == len(parts) - 1, comment.strip()))
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_readme_walkthrough_runs_and_records_a_moving_knob(tmp_path: Path) -> None:
    steps = walkthrough()
    names = [shlex.split(c)[1] if c.startswith("hbox ") else shlex.split(c)[0] for c, _, _ in steps]
    assert names == ["hbox-target", "list", "deploy", "set", "start", "record", "plot", "view"], names
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    host = tmp_path / "host.json5"
    host.write_text(
        f'{{mode: "client", connect: {{endpoints: ["{endpoint}"]}}, listen: {{endpoints: []}},'
        " scouting: {multicast: {enabled: false}}}"
    )
    (tmp_path / "deploy").symlink_to(REPO / "deploy")  # the walkthrough's relative paths
    env = {k: v for k, v in os.environ.items() if k not in ("HBOX_ZENOH_CONFIG", "HBOX_TLS", "HBOX_AS")}
    host_env = {**env, "HBOX_ZENOH_CONFIG": str(host)}
    children: list[subprocess.Popen[str]] = []
    start: subprocess.Popen[str] | None = None
    try:
        for command, background, comment in steps:
            argv = shlex.split(command)
            argv[0] = str(BIN / argv[0])
            if argv[0].endswith("hbox-target"):
                argv += ["--listen", endpoint]
                for key, value in SHARED.items():
                    argv += ["--set", f"{key}={value}"]
                children.append(boot_target(argv, cwd=tmp_path, env=env))
                continue
            if argv[1] == "set":
                argv += [f"{key}={value}" for key, value in SHARED.items()]
            if argv[1] == "view":
                proc = subprocess.Popen(
                    argv,
                    cwd=tmp_path,
                    env=host_env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                )
                children.append(proc)
                assert proc.stdout is not None
                read_line_with(proc.stdout, "meshcat: http", 60.0)
                proc.send_signal(signal.SIGINT)
                _, err = proc.communicate(timeout=60)
                assert proc.returncode == 130, f"{command}: {err}"
                continue
            if background:
                start = subprocess.Popen(
                    argv,
                    cwd=tmp_path,
                    env=host_env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                )
                children.append(start)
                continue
            r = subprocess.run(
                argv, cwd=tmp_path, env=host_env, capture_output=True, text=True, timeout=BOUND
            )
            assert r.returncode == 0, f"{command}: exit {r.returncode}: {r.stderr}"
            if argv[1] == "list":
                assert r.stdout.split() == comment.split(), r.stdout  # "# box1"
        assert start is not None
        out, _ = start.communicate(timeout=BOUND)
        assert start.returncode == 0, f"hbox start: {out}"
    finally:
        for proc in reversed(children):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.communicate(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.communicate(timeout=10)
    rec = load(tmp_path / "run.h5")
    assert rec.complete
    assert rec.n > 5000, rec.n  # 10 s at 1 kHz
    running = rec.channels["safety_state"] == 1
    assert running.sum() > 3000, f"running for {running.sum()} of {rec.n} samples"
    count = rec.channels["count"][running]
    assert np.ptp(count) > 100, f"the knob moved {np.ptp(count):g} counts"
    assert rec.params is not None
    assert rec.params.environment.stiffness == 3.0  # the walkthrough's set, in force
    for figure in ("motion", "torque", "safety", "timing"):
        assert (tmp_path / "figures" / f"run-{figure}.png").stat().st_size > 0
