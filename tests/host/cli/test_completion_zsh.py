"""``hbox completion zsh``: the native script (``#compdef``, ``_arguments``) in a real zsh.

An interactive zsh runs in a pseudo-terminal (zsh's own ``zpty``), loads compinit and the script
(from ``$fpath``, as installed, or by ``eval``), and a TAB completes the line; a ``compadd``
wrapper prints what the completion system was given (the matches, and the descriptions shown
beside them). zsh is in the README's test command: a machine without it fails here, it does not
skip.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from hapticbox.host.cli.completion import zsh_script
from hapticbox.host.cli.main import build_parser

ZSH = shutil.which("zsh")

#: sourced in the pty's zsh: compinit, the script (from $fpath or by eval), a compadd that prints
#: what it is given ("<m>" a match, "<d>" a description shown beside one) and "<end>" after it
SETUP = r"""
PS1='' PS2='' RPS1=''
unsetopt zle_bracketed_paste 2>/dev/null
if [[ $HOW == fpath ]]; then
  fpath=($DIR $fpath)
  autoload -Uz compinit && compinit -u -D
else
  autoload -Uz compinit && compinit -u -D
  eval "$(<$DIR/_hbox)"
fi
zstyle ':completion:*' list-grouped false
zstyle ':completion:*' insert-tab false
compadd() {
  # calls that only ask (-O, -A, -D put the matches in an array): not offers
  if [[ ${@[1,(i)(-|--)]} == *-(O|A|D)\ * ]]; then
    builtin compadd "$@"
    return
  fi
  local -a __m __d
  if (( $@[(I)-d] )); then
    __d=( "${(@P)${@[$(( $@[(i)-d] + 1 ))]}}" )
    print -rl -- "<d>"${^__d}
  fi
  builtin compadd -O __m "$@"
  print -rl -- "<m>"${^__m}
  builtin compadd "$@"
}
__end() { print -r -- "<end>" }
comppostfuncs=(__end)
bindkey '^I' complete-word
print -r -- "<ready>"
"""

#: zsh -f HARNESS DIR HOW LINE: type LINE and a TAB in an interactive zsh, print what it offers
HARNESS = r"""
zmodload zsh/zpty || exit 3
zpty z zsh -f -i
zpty -w z "DIR=$1 HOW=$2; source $1/setup.zsh"
local line
while zpty -r z line; do [[ $line == '<ready>'* ]] && break; done
zpty -w -n z "$3"$'\t'
while zpty -r z line; do
  line=${line%$'\n'}; line=${line%$'\r'}
  [[ $line == *'<end>'* ]] && break
  [[ $line == *'<m>'* ]] && print -r -- "m ${line#*'<m>'}"
  [[ $line == *'<d>'* ]] && print -r -- "d ${line#*'<d>'}"
done
zpty -d z
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("zsh")
    (d / "_hbox").write_text(zsh_script(build_parser()))
    (d / "harness.zsh").write_text(HARNESS)
    (d / "setup.zsh").write_text(SETUP)
    (d / "work").mkdir()
    (d / "work" / "set.toml").write_text("")  # the only file where the completion runs
    return d


def _offers(folder: Path, line: str, how: str = "fpath") -> tuple[list[str], list[str]]:
    """(matches, descriptions) zsh offers for ``line`` (``hbox`` first), sorted."""
    if ZSH is None:
        pytest.fail("zsh is not installed (the README's test command installs it)")
    out = subprocess.run(
        [ZSH, "-f", str(folder / "harness.zsh"), str(folder), how, line],
        cwd=folder / "work",
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    matches = sorted({w[2:] for w in lines if w.startswith("m ")})
    descriptions = sorted({" ".join(w[2:].split()) for w in lines if w.startswith("d ")})
    return matches, descriptions


@pytest.mark.parametrize("how", ["fpath", "eval"])
def test_commands_complete_with_their_descriptions(folder: Path, how: str) -> None:
    matches, described = _offers(folder, "hbox st", how)
    assert matches == ["stability", "start", "status", "stop"]
    assert any(d.startswith("record -- record a target's telemetry") for d in described), described
    commands = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    every, _ = _offers(folder, "hbox ", how)
    assert set(commands.choices) <= set(every)


def test_options_their_help_their_values_and_files(folder: Path) -> None:
    matches, described = _offers(folder, "hbox record --")
    assert {"--seconds", "--format", "--output", "--start", "--connect"} <= set(matches)
    assert "--seconds -- how long to record, s (default: until Ctrl-C)" in described
    assert _offers(folder, "hbox record --format ")[0] == ["hdf5", "mcap"]
    assert _offers(folder, "hbox demo --mode ")[0] == ["admittance", "impedance", "impedance-ff"]
    assert _offers(folder, "hbox deploy se")[0] == ["set.toml"]
    assert _offers(folder, "hbox status --zenoh ")[0] == ["set.toml"]


def test_options_before_the_command_and_sub_benches(folder: Path) -> None:
    assert _offers(folder, "hbox --connect tcp/a:1 sta")[0] == ["stability", "start", "status"]
    assert _offers(folder, "hbox bench ")[0] == ["estimators", "loop"]
    assert _offers(folder, "hbox bench loop --ra")[0] == ["--rate"]
