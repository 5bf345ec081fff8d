"""README.md and .ci/run agree, and the README documents what the code does."""

from __future__ import annotations

import subprocess
from pathlib import Path

from hapticbox.common.params import describe
from hapticbox.common.trace import COLUMNS

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text(encoding="utf-8")


def _test_command() -> str:
    out = subprocess.run(
        [
            "awk",
            "/<!-- test-command -->/{found=1; next} found && /^```sh/{inblock=1; next} "
            "inblock && /^```/{exit} inblock{print}",
            "README.md",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.strip()


def test_ci_runs_the_readme_test_command() -> None:
    cmd = _test_command()
    assert "pytest" in cmd
    ci = (REPO / ".ci" / "run").read_text()
    assert 'bash -c "$cmd"' in ci  # .ci/run executes the README's block itself
    assert "<!-- test-command -->" in ci


def test_ci_refuses_an_empty_collection() -> None:
    ci = (REPO / ".ci" / "run").read_text()
    assert '"$rc" -eq 5' in ci


def test_every_assumed_default_is_listed() -> None:
    for path, *_rest, source in describe():
        if "[assumed]" in source:
            assert f"`{path}`" in README, path


def test_trace_columns_are_documented() -> None:
    for col in COLUMNS:
        assert f"`{col}`" in README, col


def test_the_error_examples_are_what_hbox_prints(tmp_path: Path) -> None:
    """Every ``$ hbox ...`` example in README.md followed by an error line prints that line."""
    import shlex
    import sys

    lines = README.splitlines()
    examples = [
        (lines[i][2:], lines[i + 1])
        for i in range(len(lines) - 1)
        if lines[i].startswith("$ hbox ") and lines[i + 1].startswith("hbox ")
    ]
    assert examples, "README.md has no error example"
    hbox = str(Path(sys.executable).parent / "hbox")
    for command, expected in examples:
        argv = shlex.split(command)
        r = subprocess.run([hbox, *argv[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=120)
        assert r.stderr.strip() == expected, command
        assert r.returncode == 2, command
