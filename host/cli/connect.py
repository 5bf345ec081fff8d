"""What every networked ``hbox`` command shares: the Zenoh options and the client."""

from __future__ import annotations

import argparse
import contextlib
import getpass
import math
import os
import sys
from collections.abc import Callable, Iterator
from typing import Final

import zenoh
from hapticbox.common.errors import ParameterError
from hapticbox.common.netconfig import host_config
from hapticbox.host.client import HostClient


def float_in(lo: float, hi: float, *, lo_open: bool = True, unit: str = "") -> Callable[[str], float]:
    """argparse ``type=``: a finite number in (lo, hi] (``lo_open``) or [lo, hi]; NaN and
    infinities are refused, and the message says the range."""
    low = f"> {lo:g}" if lo_open else f"≥ {lo:g}"
    rng = low if hi == math.inf else f"{low} and ≤ {hi:g}{' ' + unit if unit else ''}"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if not ((v > lo if lo_open else v >= lo) and v <= hi):
            raise argparse.ArgumentTypeError(f"{text!r} is out of range: must be {rng}")
        return v

    return parse


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """argparse ``type=``: an integer in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(
                f"{text!r} is out of range: must be ≥ {lo}" + ("" if hi == sys.maxsize else f" and ≤ {hi}")
            )
        return v

    return parse


#: argparse ``type=``: a finite number > 0 (NaN, infinities, zero and negatives are refused)
positive_float = float_in(0.0, math.inf)


def check_positive(flag: str, value: float | None) -> None:
    """Refuse ``value`` for ``flag`` unless it is finite and > 0; None (the flag not given) passes."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ParameterError([(flag, f"{value!r} must be a finite number > 0")])


def add_set_option(p: argparse.ArgumentParser, example: str = "sim.plant.chain_compliance=true") -> None:
    """``--set KEY=VALUE`` (repeatable) into ``args.overrides``: fields over a parameter set."""
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override a field, e.g. {example} (repeatable)",
    )


class _Default(float):
    """A default ``--timeout`` (a float that knows it was not typed), so that the same option
    given before the command (``hbox --timeout 5 status``) can take its place."""


#: the request timeout when none is given, s
DEFAULT_TIMEOUT: Final = _Default(2.0)

#: the network options (dest, flag) that may also come before the command
GLOBAL_NETWORK_OPTIONS: Final = (
    ("zenoh", "--zenoh"),
    ("connect", "--connect"),
    ("tls", "--tls"),
    ("identity", "--as"),
    ("timeout", "--timeout"),
)


def _add_zenoh_options(p: argparse.ArgumentParser | argparse._ArgumentGroup, default: object) -> None:
    """``--zenoh``, ``--connect``, ``--tls``, ``--as``, ``--timeout`` with ``default`` (None, or
    ``argparse.SUPPRESS`` before the command) for every one but ``--timeout`` of a command."""
    p.add_argument(
        "--zenoh",
        metavar="FILE",
        default=default,
        help="Zenoh JSON5 config (default: $HBOX_ZENOH_CONFIG, else tcp/127.0.0.1:7447)",
    )
    p.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=default,
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    p.add_argument(
        "--tls",
        metavar="DIR",
        default=default,
        help="mutual TLS from a certificate folder made by `hbox certs` (with --as); default: $HBOX_TLS",
    )
    p.add_argument(
        "--as",
        dest="identity",
        metavar="ROLE:NAME",
        default=default,
        help="who this host is with --tls: operator:NAME or viewer:NAME "
        "(default: $HBOX_AS, else operator:<login name>)",
    )
    p.add_argument(
        "--timeout",
        type=positive_float,
        default=DEFAULT_TIMEOUT if default is None else default,
        metavar="S",
        help="request timeout, s (default 2); finding the target waits at most 2 s",
    )


def add_zenoh_options(p: argparse.ArgumentParser) -> None:
    """The network options without a target id (for a command that names its target itself)."""
    _add_zenoh_options(p, None)


def add_global_network_options(parser: argparse.ArgumentParser) -> None:
    """The network options before the command (``hbox --zenoh FILE list``), stored apart
    (``global_<dest>``) and merged by :func:`merge_global_network_options`."""
    group = parser.add_argument_group(
        "network options", "also accepted before the command: hbox --connect tcp/10.0.0.2:7447 status"
    )
    before = argparse.ArgumentParser(add_help=False)
    _add_zenoh_options(before, argparse.SUPPRESS)
    for action in before._actions:
        action.dest = f"global_{action.dest}"
        group._add_action(action)


def merge_global_network_options(args: argparse.Namespace, command: str) -> None:
    """Options given before the command fill those the command did not get itself (the command's
    own win); a command that talks to no target refuses them, naming the option."""
    for dest, flag in GLOBAL_NETWORK_OPTIONS:
        key = f"global_{dest}"
        if key not in vars(args):
            continue
        value = getattr(args, key)
        delattr(args, key)
        if dest not in vars(args):
            raise ParameterError([(flag, f"'hbox {command}' does not talk to a target")])
        mine = getattr(args, dest)
        if mine is None or isinstance(mine, _Default):
            setattr(args, dest, value)
    named_target(args)  # ID and --target disagreeing: refused before anything connects


def add_network_options(p: argparse.ArgumentParser, *, target: str = "positional") -> None:
    """``--zenoh FILE``, ``--connect ENDPOINT``, ``--timeout S``, ``--tls DIR``, ``--as ROLE:NAME``
    (also accepted before the command), and the target id."""
    if target == "positional":
        p.add_argument(
            "target",
            nargs="?",
            metavar="ID",
            help="target id (may be omitted when exactly one target is on the network)",
        )
        p.add_argument(  # one spelling in every command: deploy and set take --target only
            "--target",
            dest="target_flag",
            metavar="ID",
            help="the target id, as the ID above (every networked command takes --target ID)",
        )
    elif target == "option":
        p.add_argument(
            "--target",
            metavar="ID",
            help="target id (may be omitted when exactly one target is on the network)",
        )
    _add_zenoh_options(p, None)


def network_config(args: argparse.Namespace) -> zenoh.Config:
    """The host's zenoh config from ``--zenoh``/``--connect``, or mutual TLS from ``--tls``/``--as``."""
    tls = getattr(args, "tls", None) or os.environ.get("HBOX_TLS") or None
    if tls is None:
        return host_config(args.zenoh, connect=args.connect)
    if args.zenoh is not None:
        raise ParameterError([("--tls", "cannot be used with --zenoh (--tls makes the whole config)")])
    identity = getattr(args, "identity", None) or os.environ.get("HBOX_AS") or f"operator:{getpass.getuser()}"
    role, sep, name = identity.partition(":")
    if not sep or role not in ("operator", "viewer") or not name:
        raise ParameterError([("--as", f"{identity!r}: must be operator:NAME or viewer:NAME")])
    from hapticbox.common.security import secure_config

    return secure_config(role, tls, name, connect=args.connect)


@contextlib.contextmanager
def client(args: argparse.Namespace) -> Iterator[HostClient]:
    identity = getattr(args, "identity", None) or os.environ.get("HBOX_AS") or ""
    host_id = identity.partition(":")[2] or None  # with --as ROLE:NAME, commands are NAME's
    c = HostClient(network_config(args), timeout=args.timeout, host_id=host_id)
    try:
        yield c
    finally:
        c.close()


def target_of(c: HostClient, args: argparse.Namespace) -> str:
    """The target named on the command line (ID or ``--target ID``), or the only one on the network."""
    return c.resolve(named_target(args), timeout=min(args.timeout, 2.0))


def named_target(args: argparse.Namespace) -> str | None:
    """The target id given as the positional ID or as ``--target ID`` (None: neither); the two
    given and different is refused."""
    positional = getattr(args, "target", None)
    flag = getattr(args, "target_flag", None)
    if positional is not None and flag is not None and positional != flag:
        raise ParameterError(
            [("--target", f"{flag!r} disagrees with the target id {positional!r} given before")]
        )
    return positional if positional is not None else flag
