"""``hbox`` itself: version, help, and clear errors for wrong flags."""

from __future__ import annotations

import pytest
from hapticbox.host.cli.main import main


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert "hbox (hapticbox)" in capsys.readouterr().out


def test_no_command_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main([])
    assert e.value.code == 2
    assert "required: COMMAND" in capsys.readouterr().err


def test_unknown_flag_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["trace", "--bogus", "-o", "x.csv"])
    assert e.value.code == 2
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err


def test_a_reader_that_leaves_early_is_no_traceback() -> None:
    """`hbox estimators | head -1` gave a BrokenPipeError traceback."""
    import subprocess
    import sys
    from pathlib import Path

    hbox = Path(sys.executable).parent / "hbox"
    proc = subprocess.run(
        f"'{hbox}' estimators | head -1", shell=True, capture_output=True, text=True, timeout=120
    )
    assert proc.stdout.strip()  # head got its line
    assert "Traceback" not in proc.stderr
    assert "BrokenPipeError" not in proc.stderr


def test_every_command_has_a_help_line_and_a_description() -> None:
    import argparse

    from hapticbox.host.cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help for a in sub._choices_actions}
    missing = [n for n, p in sub.choices.items() if not helps.get(n) or not p.description]
    assert missing == []  # `hbox --help` lists each command with a line, `hbox X --help` explains it


def test_estimate_to_stdout_into_a_reader_that_leaves_is_no_traceback(tmp_path: object) -> None:
    import subprocess
    import sys
    from pathlib import Path

    hbox = Path(sys.executable).parent / "hbox"
    trace = Path(str(tmp_path)) / "t.csv"
    assert subprocess.run([hbox, "trace", "--seconds", "2", "-o", trace], timeout=120).returncode == 0
    proc = subprocess.run(
        f"'{hbox}' estimate '{trace}' -e kf_ca -o - | head -2",
        shell=True,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.stdout.startswith("t,position,velocity,acceleration\n")
    assert "Traceback" not in proc.stderr
