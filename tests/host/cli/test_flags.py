"""Bad numeric flags of the networked and scene commands are refused, named, before anything runs.

No target, router or browser is needed: every test first makes connecting,
starting a router, serving a scene and writing a page fail the test, so a
refusal that came too late would show.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import zenoh
from hapticbox.host.cli import connect
from hapticbox.host.cli.main import build_parser, main
from hapticbox.host.scene import builder, server

NOBODY = "tcp/127.0.0.1:9"  # never reached: validation comes first


@pytest.fixture(autouse=True)
def _nothing_may_start(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object, **kwargs: object) -> None:
        pytest.fail("a bad flag got past validation")

    monkeypatch.setattr(connect, "HostClient", refuse)
    monkeypatch.setattr(zenoh, "open", refuse)
    monkeypatch.setattr(server.MeshcatServer, "start", refuse)
    monkeypatch.setattr(builder, "write_static_html", refuse)


def _error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """Run ``hbox argv``, which must fail with exit code 2 and print nothing on stdout; its stderr."""
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    return err


def _usage_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """Run ``hbox argv``, which argparse must refuse (SystemExit 2); its stderr."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    out, err = capsys.readouterr()
    assert out == ""
    return err


# --timeout: every networked command, refused by argparse


@pytest.mark.parametrize(
    "argv",
    [
        ["list"],
        ["status"],
        ["params"],
        ["deploy", "p.toml"],
        ["set", "environment.stiffness=2"],
        ["start"],
        ["stop"],
        ["estop"],
        ["reset"],
        ["record", "-o", "{tmp}/run.h5", "--seconds", "1"],
        ["scope"],
        ["view"],
    ],
    ids=lambda argv: argv[0],
)
@pytest.mark.parametrize(
    ("value", "reason"),
    [
        ("0", "'0' is out of range: must be > 0"),
        ("-1", "'-1' is out of range: must be > 0"),
        ("nan", "'nan' is not a finite number"),
        ("inf", "'inf' is not a finite number"),
        ("soon", "'soon' is not a number"),
    ],
)
def test_timeout_must_be_finite_and_positive(
    argv: list[str], value: str, reason: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    err = _usage_error(capsys, [*argv, f"--timeout={value}", "--connect", NOBODY])
    assert f"error: argument --timeout: {reason}" in err
    assert list(tmp_path.iterdir()) == []


def test_a_good_timeout_is_taken() -> None:
    args = build_parser().parse_args(["status", "--timeout", "0.25"])
    assert args.timeout == 0.25


def test_network_options_before_the_command_fill_the_commands_own() -> None:
    args = build_parser().parse_args(
        ["--timeout", "5", "--zenoh", "z.json5", "--as", "viewer:v", "--tls", "d", "status", "dev-1"]
    )
    connect.merge_global_network_options(args, "status")
    assert (args.timeout, args.zenoh, args.identity, args.tls, args.target) == (
        5.0,
        "z.json5",
        "viewer:v",
        "d",
        "dev-1",
    )
    assert not any(k.startswith("global_") for k in vars(args))
    args = build_parser().parse_args(["--timeout", "5", "--connect", "tcp/a:1", "status", "--timeout", "1"])
    connect.merge_global_network_options(args, "status")
    assert (args.timeout, args.connect) == (1.0, ["tcp/a:1"])  # the command's own wins
    args = build_parser().parse_args(["status"])
    connect.merge_global_network_options(args, "status")
    assert args.timeout == 2.0


@pytest.mark.parametrize(
    ("value", "reason"), [("0", "'0' is out of range: must be > 0"), ("x", "'x' is not a number")]
)
def test_a_bad_timeout_before_the_command_is_refused(
    value: str, reason: str, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _usage_error(capsys, ["--timeout", value, "status", "--connect", NOBODY])
    assert f"error: argument --timeout: {reason}" in err


@pytest.mark.parametrize(
    "command", ["status", "params", "start", "stop", "estop", "reset", "record", "scope"]
)
def test_every_networked_command_takes_target_as_an_option(command: str) -> None:
    extra = ["-o", "r.h5", "--seconds", "1"] if command == "record" else []
    args = build_parser().parse_args([command, "--target", "box1", *extra])
    connect.merge_global_network_options(args, command)
    assert connect.named_target(args) == "box1"
    args = build_parser().parse_args([command, "box1", "--target", "box1", *extra])
    assert connect.named_target(args) == "box1"


def test_an_id_and_a_different_target_option_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    err = _error(capsys, ["status", "box1", "--target", "box2", "--connect", NOBODY])
    assert "hbox status: error: --target: 'box2' disagrees with the target id 'box1'" in err


def test_a_command_that_talks_to_no_target_refuses_network_options(
    capsys: pytest.CaptureFixture[str],
) -> None:
    err = _error(capsys, ["--connect", NOBODY, "estimators"])
    assert "hbox estimators: error: --connect: 'hbox estimators' does not talk to a target" in err


# --seconds: router, scope, start, record, view (a target and --local)

BAD_SECONDS = ["nan", "inf", "-inf", "0", "-2"]

SECONDS_COMMANDS = [
    ["router", "--listen", NOBODY],
    ["scope", "--connect", NOBODY],
    ["start", "--connect", NOBODY],
    ["record", "--connect", NOBODY, "-o", "never-written.h5"],
    ["view", "dev-1", "--connect", NOBODY],
    ["view", "--local"],
]


@pytest.mark.parametrize("argv", SECONDS_COMMANDS, ids=lambda argv: " ".join(argv[:2]))
@pytest.mark.parametrize("value", BAD_SECONDS)
def test_seconds_must_be_finite_and_positive(
    argv: list[str], value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _error(capsys, [*argv, f"--seconds={value}"])
    assert f"error: --seconds: {float(value)!r} must be a finite number > 0" in err


def test_start_detach_refuses_seconds(capsys: pytest.CaptureFixture[str]) -> None:
    err = _error(capsys, ["start", "--detach", "--seconds", "5", "--connect", NOBODY])
    assert "hbox start: error: --seconds: cannot be used with --detach" in err


# view: --rate (a target and --local), --fps and --repeat (--replay)


@pytest.mark.parametrize("where", [["dev-1", "--connect", NOBODY], ["--local"]], ids=["target", "local"])
@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "29.9", "-60"])
def test_view_rate_must_be_finite_and_at_least_30(
    where: list[str], value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _error(capsys, ["view", *where, f"--rate={value}"])
    assert f"hbox view: error: --rate: {float(value)!r} must be a finite number ≥ 30" in err


@pytest.mark.parametrize(
    ("flag", "value", "why"),
    [
        *(
            ("--fps", v, f"{float(v)!r} must be a finite number > 0 and ≤ 240")
            for v in ("nan", "inf", "0", "-30", "240.5")
        ),
        *(("--repeat", v, f"{v} must be ≥ 1") for v in ("0", "-5")),
    ],
)
def test_view_replay_fps_and_repeat_are_checked(
    flag: str, value: str, why: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    page = tmp_path / "run.html"
    err = _error(capsys, ["view", "--replay", str(tmp_path / "run.h5"), "-o", str(page), f"{flag}={value}"])
    assert f"hbox view: error: {flag}: {why}" in err
    assert not page.exists()


def test_view_replay_edges_are_accepted(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """fps 240 and --repeat 1 reach the page writer as given (no silent clamping)."""
    got: dict[str, object] = {}

    def write(run: object, out: object, *, fps: float, repetitions: int) -> None:
        got.update(fps=fps, repetitions=repetitions)

    monkeypatch.setattr(builder, "write_static_html", write)
    run = str(tmp_path / "run.h5")
    assert main(["view", "--replay", run, "--fps", "240", "--repeat", "1"]) == 0
    assert got == {"fps": 240.0, "repetitions": 1}
    assert main(["view", "--replay", run, "--fps", "0.5", "--repeat", "3"]) == 0
    assert got == {"fps": 0.5, "repetitions": 3}


def test_bench_loop_rate_takes_what_the_loop_takes() -> None:
    import argparse

    from hapticbox.host.cli import bench

    assert bench._rate("5000") == 5000.0  # was refused by a 3600 cap meant for seconds
    assert bench._rate("20000") == 20000.0
    for bad in ("20001", "0", "nan", "inf"):
        with pytest.raises(argparse.ArgumentTypeError, match="out of range|not a finite"):
            bench._rate(bad)


@pytest.mark.parametrize(
    ("argv", "why"),
    [
        (["view", "--local", "--port", "0"], "argument --port: '0' is out of range: must be ≥ 1 and ≤ 65535"),
        (["view", "--local", "--port", "99999"], "argument --port: '99999' is out of range"),
    ],
)
def test_view_port_must_be_a_port(argv: list[str], why: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(argv)
    assert why in capsys.readouterr().err


def test_bench_loop_refuses_a_clock_baseline_on_the_virtual_clock(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "b"
    assert main(["bench", "loop", "--clock", "virtual", "--baseline", "clock", "-o", str(out)]) == 2
    assert (
        "--baseline: clock measures the real-time clock: it needs --clock realtime" in capsys.readouterr().err
    )
    assert not out.exists()
