"""``hbox completion bash|zsh``: a shell completion script made from the command line itself.

The script is generated from the same argparse tree that parses the command
line, so it lists exactly the commands, sub-benches and options this ``hbox``
has; file arguments complete as files. Install it once::

    hbox completion bash > ~/.local/share/bash-completion/completions/hbox
    hbox completion zsh > "${fpath[1]}/_hbox"      # or: eval "$(hbox completion zsh)"
"""

from __future__ import annotations

import argparse
import shlex
import sys

SHELLS = ("bash", "zsh")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "completion",
        help="print a shell completion script (bash or zsh)",
        description=(
            "Print a completion script for SHELL, made from this hbox's own commands and options. "
            "bash: hbox completion bash > ~/.local/share/bash-completion/completions/hbox; "
            'zsh: eval "$(hbox completion zsh)" in ~/.zshrc.'
        ),
    )
    p.add_argument("shell", choices=SHELLS, help="the shell")
    p.set_defaults(func=run)


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _options(parser: argparse.ArgumentParser) -> list[str]:
    out: list[str] = []
    for action in parser._actions:
        out += [o for o in action.option_strings if o.startswith("--") or len(o) == 2]
    return out


def _takes_value(parser: argparse.ArgumentParser) -> list[str]:
    """Options that take a value (the next word is theirs)."""
    out: list[str] = []
    for action in parser._actions:
        if action.option_strings and action.nargs != 0:
            out += action.option_strings
    return out


def _positional_choices(parser: argparse.ArgumentParser) -> list[str]:
    """Words a positional argument accepts: sub-commands, or a positional's ``choices``."""
    out = list(_subparsers(parser))
    for action in parser._actions:
        if (
            not action.option_strings
            and action.choices
            and not isinstance(action, argparse._SubParsersAction)
        ):
            out += [str(c) for c in action.choices]
    return out


def _value_cases(parser: argparse.ArgumentParser, indent: str) -> list[str]:
    """``case $prev`` arms completing an option's ``choices``."""
    out: list[str] = []
    for action in parser._actions:
        if action.option_strings and action.choices and action.nargs != 0:
            flags = "|".join(action.option_strings)
            choices = _words([str(c) for c in action.choices])
            out.append(f'{indent}{flags}) COMPREPLY=($(compgen -W {choices} -- "$cur")); return ;;')
    return out


def _words(items: list[str]) -> str:
    return shlex.quote(" ".join(sorted(set(items))))


def _arm(name: str, parser: argparse.ArgumentParser, indent: str) -> str:
    """One ``case`` arm: the words, options and option values of ``parser``."""
    values = _value_cases(parser, indent + "    ")
    prev_case = f"{indent}  case $prev in\n" + "\n".join(values) + f"\n{indent}  esac\n" if values else ""
    return (
        f"{indent}{name})\n"
        + prev_case
        + f"{indent}  words={_words(_positional_choices(parser))}; opts={_words(_options(parser))}; "
        f"takes={_words(_takes_value(parser))} ;;"
    )


def bash_script(parser: argparse.ArgumentParser) -> str:
    """The bash completion function ``_hbox`` for ``parser``'s tree (two levels: a command and,
    for ``hbox bench``, its sub-command)."""
    commands = _subparsers(parser)
    cases: list[str] = []
    for name, sub in sorted(commands.items()):
        nested = _subparsers(sub)
        if nested:
            inner = [_arm(n, p, "              ") for n, p in sorted(nested.items())]
            cases.append(
                f"        {name})\n"
                "          if [[ -z $sub ]]; then\n"
                f"            words={_words(list(nested))}; opts={_words(_options(sub))}; takes=''\n"
                "          else\n            case $sub in\n" + "\n".join(inner) + "\n            esac\n"
                "          fi ;;"
            )
        else:
            cases.append(_arm(name, sub, "        "))
    top_takes = _takes_value(parser)
    top_values = "\n".join(_value_cases(parser, "            "))
    return f"""# bash completion for hbox (made by `hbox completion bash`)
_hbox() {{
    local cur prev cmd="" sub="" i w words="" opts="" takes=""
    cur=${{COMP_WORDS[COMP_CWORD]}}
    prev=${{COMP_WORDS[COMP_CWORD-1]}}
    local top_takes={_words(top_takes)}
    for ((i = 1; i < COMP_CWORD; i++)); do
        w=${{COMP_WORDS[i]}}
        if [[ $w == -* ]]; then
            [[ -z $cmd && " $top_takes " == *" $w "* ]] && ((i++))
            continue
        fi
        if [[ -z $cmd ]]; then cmd=$w; elif [[ -z $sub ]]; then sub=$w; fi
    done
    if [[ -z $cmd ]]; then
        case $prev in
{top_values}
        esac
        if [[ " $top_takes " == *" $prev "* ]]; then COMPREPLY=($(compgen -f -- "$cur")); return; fi
        COMPREPLY=($(compgen -W {_words(list(commands) + _options(parser))} -- "$cur"))
        return
    fi
    case $cmd in
{chr(10).join(cases)}
    esac
    if [[ $cur == -* ]]; then
        COMPREPLY=($(compgen -W "$opts" -- "$cur"))
    elif [[ " $takes " == *" $prev "* ]]; then
        COMPREPLY=($(compgen -f -- "$cur"))
    else
        COMPREPLY=($(compgen -W "$words" -- "$cur") $(compgen -f -- "$cur"))
    fi
}}
complete -o filenames -F _hbox hbox
"""


def zsh_script(parser: argparse.ArgumentParser) -> str:
    """zsh: the bash function through zsh's bashcompinit."""
    return (
        "# zsh completion for hbox (made by `hbox completion zsh`)\n"
        "autoload -U +X bashcompinit && bashcompinit\n" + bash_script(parser)
    )


def run(args: argparse.Namespace) -> int:
    from hapticbox.host.cli.main import build_parser

    parser = build_parser()
    sys.stdout.write(bash_script(parser) if args.shell == "bash" else zsh_script(parser))
    return 0
