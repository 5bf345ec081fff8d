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
