"""``hbox certs DIR``: make a CA and certificates for targets, operators, viewers and routers."""

from __future__ import annotations

import argparse
from pathlib import Path

from hapticbox.common import certs


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "certs",
        help="make a CA and TLS certificates for targets, operators, viewers (and routers)",
        description=(
            "Make (or reuse) a certificate authority in DIR and sign one certificate per target, "
            "operator, viewer and router named, for Zenoh mutual TLS with access control. Each "
            "certificate's subject says CN=<role>:<name>, OU=<role>; names follow the device-id "
            "rule (1-64 of A-Z a-z 0-9 _ -). Files: DIR/ca.crt, DIR/ca.key, "
            "DIR/<role>/<name>.crt and .key (keys 0600). Copy ca.crt, the node's own .crt/.key and "
            "the .crt of everyone it must allow to each machine; keep ca.key on the machine that "
            "signs. Nothing existing is overwritten without --force. See deploy/zenoh/README.md."
        ),
    )
    p.add_argument("dir", metavar="DIR", type=Path, help="the certificate directory (made if missing)")
    p.add_argument(
        "--target", action="append", default=[], metavar="ID", help="a target's device id (repeatable)"
    )
    p.add_argument(
        "--operator",
        action="append",
        default=[],
        metavar="NAME",
        help=(
            "a user who may deploy and command, under this name only: the target's access control "
            "lets the certificate send only on its own keys (hbox/<id>/command/NAME; repeatable)"
        ),
    )
    p.add_argument(
        "--viewer",
        action="append",
        default=[],
        metavar="NAME",
        help="a user who may only watch and read parameters (repeatable)",
    )
    p.add_argument(
        "--router", action="append", default=[], metavar="NAME", help="a zenoh router (repeatable)"
    )
    p.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME",
        help=(
            "an extra DNS name or IP address for the certificates' subject alternative names, "
            f"besides {', '.join(certs.DEFAULT_HOSTS)} (repeatable; a client checks the address "
            "it connects to against them)"
        ),
    )
    p.add_argument(
        "--days",
        type=int,
        default=certs.DEFAULT_DAYS,
        help=f"lifetime of each certificate, days (default {certs.DEFAULT_DAYS})",
    )
    p.add_argument(
        "--ca-days",
        type=int,
        default=certs.DEFAULT_CA_DAYS,
        help=f"lifetime of a new CA, days (default {certs.DEFAULT_CA_DAYS})",
    )
    p.add_argument(
        "--new-ca",
        action="store_true",
        help="make a new CA even if DIR has one (with --force; every old certificate stops working)",
    )
    p.add_argument("--force", action="store_true", help="replace files that exist")
    p.add_argument(
        "--revoke",
        action="append",
        default=[],
        metavar="NAME",
        help=(
            "lock a certificate out (a lost laptop): NAME (every role with a certificate of that "
            "name) or ROLE:NAME; written to DIR/revoked.json, which the generated access control "
            "honours (the name leaves every allow list and joins a deny list). Copy revoked.json "
            "to every target and router and restart them (repeatable)"
        ),
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    named = args.target or args.operator or args.viewer or args.router
    if args.revoke:
        if not (args.dir / certs.CA_CERT).exists():
            raise certs.CertificateError(f"--revoke: {args.dir / certs.CA_CERT}: no such file (no CA here)")
        for who in args.revoke:
            added = certs.revoke(args.dir, who)
            for cn in added:
                print(f"revoked {cn}")
            if not added:
                print(f"{who}: already revoked")
        print(
            f"{args.dir / certs.REVOKED}: copy it to every target and router and restart them "
            "(zenoh reads its access control at start)"
        )
        if not (named or args.new_ca):
            return 0
    if not (named or args.new_ca) and (args.dir / certs.CA_CERT).exists():
        raise certs.CertificateError(
            f"{args.dir} already has a CA: name at least one --target, --operator, --viewer or --router"
        )
    written = certs.make_certs(
        args.dir,
        targets=args.target,
        operators=args.operator,
        viewers=args.viewer,
        routers=args.router,
        days=args.days,
        ca_days=args.ca_days,
        hosts=args.host,
        force=args.force,
        new_ca=args.new_ca,
    )
    for path in written:
        print(path)
    return 0
