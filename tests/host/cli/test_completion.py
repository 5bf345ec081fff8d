"""``hbox completion``: the script runs in a real bash and completes what the parser accepts."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from hapticbox.host.cli.completion import bash_script, zsh_script
from hapticbox.host.cli.main import build_parser, main

BASH = shutil.which("bash")


def _complete(script: Path, cwd: Path, *words: str) -> list[str]:
    """What bash offers for the last of ``words`` (``hbox`` first), with the script sourced."""
    if BASH is None:
        pytest.fail("bash is not installed: the completion script cannot be checked")
    quoted = " ".join("'" + w.replace("'", "'\\''") + "'" for w in words)
    prog = (
        f"source {script}\n"
        f"COMP_WORDS=({quoted}); COMP_CWORD=$((${{#COMP_WORDS[@]}}-1)); COMPREPLY=(); _hbox\n"
        'printf "%s\\n" "${COMPREPLY[@]}"\n'
    )
    out = subprocess.run(
        [BASH, "--noprofile", "--norc", "-c", prog], cwd=cwd, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    return sorted(w for w in out.stdout.splitlines() if w)


@pytest.fixture(scope="module")
def script(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("completion") / "hbox.bash"
    path.write_text(bash_script(build_parser()))
    return path


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "set.toml").write_text("")
    return tmp_path


def test_commands_complete_and_every_command_is_offered(script: Path, folder: Path) -> None:
    assert _complete(script, folder, "hbox", "st") == ["stability", "start", "status", "stop"]
    offered = set(_complete(script, folder, "hbox", ""))
    parser = build_parser()
    commands = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction").choices
    assert set(commands) <= offered


def test_options_before_the_command_are_skipped(script: Path, folder: Path) -> None:
    assert _complete(script, folder, "hbox", "--connect", "tcp/a:1", "sta") == [
        "stability",
        "start",
        "status",
    ]


def test_options_values_and_files(script: Path, folder: Path) -> None:
    assert "--seconds" in _complete(script, folder, "hbox", "record", "--")
    assert _complete(script, folder, "hbox", "demo", "--mode", "") == [
        "admittance",
        "impedance",
        "impedance-ff",
    ]
    assert _complete(script, folder, "hbox", "status", "--zenoh", "") == ["set.toml"]
    assert _complete(script, folder, "hbox", "deploy", "se") == ["set.toml"]


def test_sub_benches(script: Path, folder: Path) -> None:
    assert _complete(script, folder, "hbox", "bench", "") == ["estimators", "loop", "set.toml"]
    assert _complete(script, folder, "hbox", "bench", "loop", "--ra") == ["--rate"]


def test_the_command_prints_a_script_bash_accepts(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["completion", "bash"]) == 0
    text = capsys.readouterr().out
    assert "complete -o filenames -F _hbox hbox" in text
    (tmp_path / "c.bash").write_text(text)
    assert BASH is not None
    assert subprocess.run([BASH, "-n", str(tmp_path / "c.bash")], timeout=60).returncode == 0
    assert zsh_script(build_parser()).startswith("#compdef hbox\n")
    assert main(["completion", "zsh"]) == 0
    zsh = capsys.readouterr().out
    assert zsh.startswith("#compdef hbox\n")
    assert "bashcompinit" not in zsh  # native: _arguments, not the bash function
