"""What every networked ``hbox`` command shares: the Zenoh options and the client."""

from __future__ import annotations

import argparse
import contextlib
import getpass
import math
import os
import sys
from collections.abc import Callable, Iterator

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


def add_network_options(p: argparse.ArgumentParser, *, target: str = "positional") -> None:
    """``--zenoh FILE``, ``--connect ENDPOINT``, ``--timeout S``, and the target id."""
    if target == "positional":
        p.add_argument(
            "target",
            nargs="?",
            metavar="ID",
            help="target id (may be omitted when exactly one target is on the network)",
        )
    elif target == "option":
        p.add_argument(
            "--target",
            metavar="ID",
            help="target id (may be omitted when exactly one target is on the network)",
        )
    p.add_argument(
        "--zenoh",
        metavar="FILE",
        help="Zenoh JSON5 config (default: $HBOX_ZENOH_CONFIG, else tcp/127.0.0.1:7447)",
    )
    p.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    p.add_argument(
        "--tls",
        metavar="DIR",
        help="mutual TLS from a certificate folder made by `hbox certs` (with --as); default: $HBOX_TLS",
    )
    p.add_argument(
        "--as",
        dest="identity",
        metavar="ROLE:NAME",
        help="who this host is with --tls: operator:NAME or viewer:NAME "
        "(default: $HBOX_AS, else operator:<login name>)",
    )
    p.add_argument(
        "--timeout",
        type=positive_float,
        default=2.0,
        metavar="S",
        help="request timeout, s (default 2); finding the target waits at most 2 s",
    )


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
    """The target named on the command line, or the only one on the network."""
    return c.resolve(getattr(args, "target", None), timeout=min(args.timeout, 2.0))
