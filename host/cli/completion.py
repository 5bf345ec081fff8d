"""``hbox completion bash|zsh``: a shell completion script made from the command line itself.

The script is generated from the same argparse tree that parses the command
line, so it lists exactly the commands, sub-benches and options this ``hbox``
has; file arguments complete as files. Install it once::

    hbox completion bash > ~/.local/share/bash-completion/completions/hbox
    hbox completion zsh > "${fpath[1]}/_hbox"      # or: eval "$(hbox completion zsh)"

The zsh script is native (``#compdef hbox``, ``_arguments``, ``_describe``): commands are
offered with their descriptions and options with their help.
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
            'zsh (native, with descriptions): hbox completion zsh > "${fpath[1]}/_hbox", or '
            'eval "$(hbox completion zsh)" in ~/.zshrc after compinit.'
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


def _zq(text: str) -> str:
    """``text`` inside a zsh single-quoted word."""
    return text.replace("'", "'\\''")


def _help(action: argparse.Action, limit: int = 70) -> str:
    """An action's help as one short line for an ``_arguments`` spec (its brackets escaped: the
    spec syntax would take them for its own)."""
    text = action.help if isinstance(action.help, str) and action.help != argparse.SUPPRESS else ""
    text = text.replace("%(default)s", str(action.default)).replace("%%", "%")
    text = " ".join(text.split())
    text = text if len(text) <= limit else text[: limit - 1].rstrip() + "…"
    return text.replace("\\", "/").replace("[", "\\[").replace("]", "\\]")


def _zsh_value(action: argparse.Action) -> str:
    """The ``:message:action`` part of a spec taking a value: its choices, else files (as bash)."""
    meta = action.metavar if isinstance(action.metavar, str) else action.dest.upper()
    meta = meta.replace(":", "\\:")
    if action.choices:
        words = " ".join(sorted(str(c) for c in action.choices))
        return f":{_zq(meta)}:({_zq(words)})"
    return f":{_zq(meta)}:_files"


def _zsh_specs(parser: argparse.ArgumentParser) -> list[str]:
    """``_arguments`` specs of ``parser``'s options and positionals (not its sub-commands)."""
    specs: list[str] = []
    position = 0
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            continue
        if action.option_strings:
            flags = [o for o in action.option_strings if o.startswith("--") or len(o) == 2]
            repeat = "*" if isinstance(action, argparse._AppendAction | argparse._CountAction) else ""
            group = f"({' '.join(flags)})" if len(flags) > 1 and not repeat else ""
            value = "" if action.nargs == 0 else _zsh_value(action)
            for flag in flags:
                eq = "=" if flag.startswith("--") and value else ""
                text = _help(action)
                explain = f"[{_zq(text)}]" if text else ""
                specs.append(f"'{group}{repeat}{flag}{eq}{explain}{value}'")
        elif action.nargs in ("*", "+", argparse.REMAINDER):
            specs.append(f"'*{_zsh_value(action)}'")
        else:
            position += 1
            optional = ":" if action.nargs == "?" else ""
            specs.append(f"'{position}:{optional}{_zsh_value(action)[1:]}'")
    return specs


def _zsh_function(name: str, parser: argparse.ArgumentParser) -> list[str]:
    """The zsh function ``name`` completing ``parser`` (and, through more functions, its
    sub-commands), then those functions."""
    commands = _subparsers(parser)
    specs = _zsh_specs(parser)
    body = [f"{name}() {{"]
    if not commands:
        body.append("  _arguments -s -S \\")
        body += [f"    {spec} \\" for spec in specs]
        body.append("    && return 0")
        body.append("  return 1")
        return [*body, "}", ""]
    described: dict[str, str] = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                described[choice.dest] = _help(choice)
    lines = [f"        '{_zq(cmd)}:{_zq(described.get(cmd, ''))}'" for cmd in sorted(commands)]
    body += [
        '  local curcontext="$curcontext" state state_descr line ret=1',
        "  typeset -A opt_args",
        "  _arguments -C \\",
        *[f"    {spec} \\" for spec in specs],
        "    '1:command:->command' \\",
        "    '*::argument:->argument' && ret=0",
        "  case $state in",
        "    command)",
        "      local -a commands",
        "      commands=(",
        *lines,
        "      )",
        "      _describe -t commands 'hbox command' commands && ret=0 ;;",
        "    argument)",
        '      curcontext="${curcontext%:*:*}:' + name.removeprefix("_") + '-$words[1]:"',
        "      case $words[1] in",
    ]
    rest: list[str] = []
    for cmd, sub in sorted(commands.items()):
        fn = f"{name}_{cmd.replace('-', '_')}"
        body.append(f"        {cmd}) {fn} && ret=0 ;;")
        rest += _zsh_function(fn, sub)
    body += ["      esac ;;", "  esac", "  return ret", "}", ""]
    return body + rest


def zsh_script(parser: argparse.ArgumentParser) -> str:
    """A native zsh completion (``#compdef hbox``, ``_arguments``): one function per command of
    ``parser``'s tree (two levels: a command and, for ``hbox bench``, its sub-command), each
    command with its description, each option with its help, value choices and files."""
    return "\n".join(
        [
            "#compdef hbox",
            "# zsh completion for hbox (made by `hbox completion zsh`): put it in a folder of",
            '# $fpath as _hbox, or eval "$(hbox completion zsh)" after compinit',
            "",
            *_zsh_function("_hbox", parser),
            "if [[ $zsh_eval_context[-1] == loadautofunc ]]; then",
            '  _hbox "$@"',
            "else",
            "  compdef _hbox hbox",
            "fi",
            "",
        ]
    )


def run(args: argparse.Namespace) -> int:
    from hapticbox.host.cli.main import build_parser

    parser = build_parser()
    sys.stdout.write(bash_script(parser) if args.shell == "bash" else zsh_script(parser))
    return 0
