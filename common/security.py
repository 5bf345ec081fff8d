"""Zenoh mutual TLS and access control for hapticbox: who may move the motor.

:func:`secure_config` builds a ``zenoh.Config`` for one role from a certificate
directory made by ``hbox certs`` (see :mod:`hapticbox.common.certs` for its layout):

=========  =========================================================================
role       what it may do (enforced by the listening node's access control)
=========  =========================================================================
target     listens on TLS (peer, ``tls/127.0.0.1:7447`` by default); may publish,
           declare queryables and liveliness tokens and reply on its own keys only
           (``hbox/<id>/**``); may subscribe to every listed target's teleoperation
           state ``hbox/<peer>/teleop/state`` and liveliness ``hbox/<peer>/alive``, and
           nothing else of another target (see "Teleoperation" below)
operator   client; may subscribe (telemetry, status, events, liveliness), query
           ``params``, ``device`` and the bare ``estop`` of any target, and ``deploy/<name>``,
           ``command/<name>`` and ``estop/<name>`` under its own certificate's name only; may
           hold the liveliness token ``hbox/*/host/<name>/*`` (the lease follows it)
viewer     client; may subscribe, query ``params`` and ``device`` and e-stop (``estop/<name>``
           under its own name, or the bare ``estop``) only: its deploys and other commands
           never reach a target (the get returns no reply)
router     listens on TLS (router mode); enforces the same rules between all of them
=========  =========================================================================

Every node trusts only the directory's CA (``root_ca_certificate``), uses only TLS
(``transport/link/protocols: ["tls"]``), presents its own certificate both ways
(``enable_mtls``: a listener refuses a client without a certificate from the CA),
checks the listener's address against its certificate's SANs
(``verify_name_on_connect``) and closes a link when the peer's certificate expires
(``close_link_on_expiration``).

The listening nodes (target, router) carry an ``access_control`` block with
``default_permission: "deny"``. Zenoh matches a TLS peer by its certificate's
common name only (``cert_common_names``), so the block lists every name allowed:
by default the names that have a certificate (``.crt``; keys are not needed) in
the directory, role by role, less those revoked in its ``revoked.json`` (``hbox certs
DIR --revoke NAME``), which go to a deny list instead (subject ``revoked``: an explicit
deny wins over every allow in zenoh). Zenoh 1.10's TLS takes no certificate revocation
list (``transport/link/tls`` has no such key), so revocation is by name, in the access
control, and takes effect when a node restarts with the new list: zenoh's access control
cannot change at run time. A target also reads the deny list from its own config and
refuses deploys, commands, host tokens and teleoperation states that name a revoked
certificate, should a router in front of it still allow them (:mod:`hapticbox.target.net.node`).

Access control is enforced where messages cross a node's links, so it protects
a target from the clients connected *to it* (or everything connected to a router
with this profile). A host that connects to a target directly trusts what that
target's own node routes; with a router, the router's rules stop a viewer or one
target from posing as another target (its publications, queryables, replies and
liveliness tokens on another id's keys are dropped on the way in).

Teleoperation. Two coupled targets (``hbox teleop``, :mod:`hapticbox.target.teleop.link`)
subscribe to each other's ``hbox/<peer>/teleop/state`` and watch ``hbox/<peer>/alive``. The
block lets every target it lists read those two keys of every other target it lists (rules
``teleop-peers-in``/``-out``): the peers are named when the certificates are, not per pair,
because the pairing is already the operator's deploy (``teleop.peer``, which only an operator
certificate may send), a target still publishes only its own keys (so it can move a second
target only if an operator named it that target's peer), and what it may read of another
target (position, velocity, torque, state) every viewer may read from telemetry anyway; a per
pair rule would add a restart of the router and both targets to every re-pairing and protect
nothing more.
"""

from __future__ import annotations

import datetime as dt
import json
import os
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import zenoh
from cryptography import x509
from cryptography.exceptions import InvalidSignature
from hapticbox.common import certs
from hapticbox.common.certs import CertificateError, Role
from hapticbox.common.errors import NetConfigError
from hapticbox.common.keys import ROOT, DeviceKeys, Topic
from hapticbox.common.netconfig import DEFAULT_LEASE_MS, Endpoints, _as_list, _reason

__all__ = [
    "DEFAULT_TLS_ENDPOINT",
    "REVOKED_ID",
    "AclFacts",
    "access_control",
    "acl_facts",
    "secure_config",
    "verify_certificate",
]

#: where a TLS target or router listens, and a TLS host connects, by default: loopback only.
DEFAULT_TLS_ENDPOINT: Final = "tls/127.0.0.1:7447"

_TLS: Final = "transport/link/tls"

_PUBLISHED: Final = (Topic.TELEMETRY, Topic.STATUS, Topic.EVENTS)
#: a viewer reads, and may e-stop ("e-stop is accepted from every authenticated host, always")
_READ_REQUESTS: Final = (Topic.PARAMS, Topic.DEVICE, Topic.ESTOP)
#: what an operator also sends, each on ``hbox/*/<topic>/<its own name>`` only (an e-stop also
#: on the bare ``hbox/*/estop``: it is never refused, its name is then a claim)
_NAMED_REQUESTS: Final = (Topic.DEPLOY, Topic.COMMAND, Topic.ESTOP)


#: every message kind zenoh's access control filters
_EVERY_MESSAGE: Final = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)
#: the id of the subject, rule and policy that lock revoked certificates out
REVOKED_ID: Final = "revoked"


def _keys(device: str, topics: Sequence[Topic]) -> list[str]:
    return [f"{ROOT}/{device}/{t.value}" for t in topics]


def _rule(rule_id: str, flow: str, messages: Sequence[str], key_exprs: Sequence[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "messages": list(messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": list(key_exprs),
    }


def access_control(
    *,
    targets: Sequence[str] = (),
    operators: Sequence[str] = (),
    viewers: Sequence[str] = (),
    routers: Sequence[str] = (),
    revoked: Collection[str] = (),
) -> dict[str, Any]:
    """The ``access_control`` block (as a JSON-able dict) allowing these names their role.

    Flows are seen from the node that applies the block: ``ingress`` is what a peer
    sends to it, ``egress`` what it forwards to that peer. Anything not allowed is
    denied, and a peer whose certificate CN is not listed may do nothing at all.

    ``revoked``: CNs (``<role>:<name>``) taken out of every list above and put in the
    subject ``revoked``, whose rule denies every message both ways (an explicit deny wins
    over any allow in zenoh, so a name left in an allow list by hand stays locked out).
    """
    out = frozenset(revoked)

    def keep(role: Role, names: Sequence[str]) -> list[str]:
        return [n for n in names if certs.common_name(role, n) not in out]

    targets, operators = keep(Role.TARGET, targets), keep(Role.OPERATOR, operators)
    viewers, routers = keep(Role.VIEWER, viewers), keep(Role.ROUTER, routers)
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    everything = f"{ROOT}/**"
    # readers: what operators and viewers share
    reader_in = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
    reader_out = _rule(
        "reader-out",
        "egress",
        ["put", "delete", "reply", "liveliness_token", "declare_queryable"],
        [everything],
    )

    for target in targets:
        cn = certs.common_name(Role.TARGET, target)
        own = f"{ROOT}/{target}/**"
        rules.append(
            _rule(
                f"target-{target}-in",
                "ingress",
                [
                    "put",
                    "delete",
                    "reply",
                    "declare_queryable",
                    "liveliness_token",
                    # it watches the host tokens on its own keys (the lease follows them)
                    "declare_liveliness_subscriber",
                    "liveliness_query",
                ],
                [own],
            )
        )
        # queries to it, and the host tokens on its keys (through a router)
        rules.append(_rule(f"target-{target}-queries", "egress", ["query", "liveliness_token"], [own]))
        subjects.append({"id": f"target-{target}", "cert_common_names": [cn]})
        policies.append(
            {
                "id": f"target-{target}",
                "rules": [
                    f"target-{target}-in",
                    f"target-{target}-queries",
                    "interest-out",
                    "teleop-peers-in",
                    "teleop-peers-out",
                ],
                "subjects": [f"target-{target}"],
            }
        )
    if targets:
        # a target learns who subscribes (and so whether to send at all)
        rules.append(
            _rule(
                "interest-out",
                "egress",
                ["declare_subscriber", "declare_liveliness_subscriber"],
                [everything],
            )
        )
        # teleoperation: every target may read every listed target's teleop state and watch its
        # liveliness token, nothing else of it (it still publishes only its own keys): which peer
        # a target couples to is the operator's deploy (teleop.peer), already bound to operators
        peer_keys = [k for t in targets for k in (DeviceKeys(t).teleop_state, DeviceKeys(t).alive)]
        rules.append(
            _rule(
                "teleop-peers-in",
                "ingress",
                ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
                peer_keys,
            )
        )
        rules.append(_rule("teleop-peers-out", "egress", ["put", "liveliness_token"], peer_keys))
    if operators or viewers:
        rules.append(reader_out)
        rules.append(_rule("reader-in", "ingress", reader_in, [everything]))
    if operators or viewers:
        # every reader may read params and e-stop any target
        rules.append(_rule("read-requests", "ingress", ["query"], _keys("*", _READ_REQUESTS)))
    for name in viewers:
        # a viewer e-stops under its own certificate's name too (hbox/<id>/estop/<name>): the
        # target's event then names who pressed it
        who = f"viewer-{name}"
        rules.append(_rule(f"{who}-estop", "ingress", ["query"], [f"{ROOT}/*/{Topic.ESTOP.value}/{name}"]))
        subjects.append({"id": who, "cert_common_names": [certs.common_name(Role.VIEWER, name)]})
        policies.append(
            {
                "id": who,
                "rules": ["reader-in", "reader-out", "read-requests", f"{who}-estop"],
                "subjects": [who],
            }
        )
    for name in operators:
        # an operator deploys, commands and e-stops under its own certificate's name only: the
        # key names the sender (hbox/<id>/command/<name>), and Zenoh's ACL checks keys, not payloads
        who = f"operator-{name}"
        named = [f"{ROOT}/*/{t.value}/{name}" for t in _NAMED_REQUESTS]
        rules.append(_rule(f"{who}-requests", "ingress", ["query"], named))
        rules.append(
            _rule(f"{who}-token", "ingress", ["liveliness_token"], [f"{ROOT}/*/{Topic.HOST.value}/{name}/*"])
        )
        subjects.append({"id": who, "cert_common_names": [certs.common_name(Role.OPERATOR, name)]})
        policies.append(
            {
                "id": who,
                "rules": ["reader-in", "reader-out", "read-requests", f"{who}-requests", f"{who}-token"],
                "subjects": [who],
            }
        )
    if routers:
        rules.append(
            {
                "id": "router-all",
                "messages": list(_EVERY_MESSAGE),
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": [everything],
            }
        )
        subjects.append(
            {"id": "routers", "cert_common_names": [certs.common_name(Role.ROUTER, n) for n in routers]}
        )
        policies.append({"id": "routers", "rules": ["router-all"], "subjects": ["routers"]})
    if out:
        rules.append(
            {
                "id": REVOKED_ID,
                "messages": list(_EVERY_MESSAGE),
                "flows": ["ingress", "egress"],
                "permission": "deny",
                "key_exprs": [everything],
            }
        )
        subjects.append({"id": REVOKED_ID, "cert_common_names": sorted(out)})
        policies.append({"id": REVOKED_ID, "rules": [REVOKED_ID], "subjects": [REVOKED_ID]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


@dataclass(frozen=True, slots=True)
class AclFacts:
    """What a node's zenoh config says about who its requests come from.

    Attributes:
        enabled: its ``access_control`` is enabled (under mutual TLS: the names in request
            keys are the certificates').
        revoked: the CNs its block denies (the subject ``revoked``, see :func:`access_control`).
    """

    enabled: bool = False
    revoked: frozenset[str] = frozenset()


def acl_facts(config: zenoh.Config) -> AclFacts:
    """Read :class:`AclFacts` from ``config`` (a config without access control: the defaults)."""
    try:
        block = json.loads(config.get_json("access_control"))
    except (zenoh.ZError, ValueError, TypeError):
        return AclFacts()
    if not isinstance(block, dict):
        return AclFacts()
    revoked: set[str] = set()
    for subject in block.get("subjects") or ():
        if isinstance(subject, dict) and subject.get("id") == REVOKED_ID:
            revoked.update(str(cn) for cn in subject.get("cert_common_names") or ())
    return AclFacts(enabled=block.get("enabled") is True, revoked=frozenset(revoked))


def verify_certificate(
    certs_dir: str | os.PathLike[str], role: Role | str, name: str, *, now: dt.datetime | None = None
) -> Path:
    """Check ``name``'s certificate in ``role``: files there, CN right, signed by the CA, in date.

    Returns the certificate's path; CertificateError says what is wrong.
    """
    d = Path(certs_dir)
    cert_path, key_path = certs.leaf_paths(d, role, name)
    for p in (d / certs.CA_CERT, cert_path, key_path):
        if not p.is_file():
            raise CertificateError(
                f"{p}: no such file (make it with: hbox certs {d} --{Role(role).value} {name})"
            )
    identity = certs.identity_of(cert_path)
    want = certs.common_name(role, name)
    if identity.common_name != want:
        raise CertificateError(f"{cert_path}: its CN is {identity.common_name!r}, expected {want!r}")
    ca = x509.load_pem_x509_certificate((d / certs.CA_CERT).read_bytes())
    leaf = x509.load_pem_x509_certificate(cert_path.read_bytes())
    try:
        leaf.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise CertificateError(f"{cert_path} was not signed by {d / certs.CA_CERT}") from None
    t = now or dt.datetime.now(dt.UTC)
    if t < leaf.not_valid_before_utc:
        raise CertificateError(
            f"{cert_path} is not valid before {leaf.not_valid_before_utc:%Y-%m-%d %H:%M} UTC"
        )
    if t > leaf.not_valid_after_utc:
        raise CertificateError(f"{cert_path} expired on {leaf.not_valid_after_utc:%Y-%m-%d %H:%M} UTC")
    if want in certs.revoked_in(d):
        raise CertificateError(f"{cert_path}: {want} is revoked ({d / certs.REVOKED})")
    return cert_path


def _insert(config: zenoh.Config, key: str, value: object, where: str) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise NetConfigError(f"{where}: cannot set {key}: {_reason(exc)}") from None


def secure_config(
    role: Role | str,
    certs_dir: str | os.PathLike[str],
    name: str,
    *,
    listen: Endpoints | None = None,
    connect: Endpoints | None = None,
    mode: str | None = None,
    lease_ms: int = DEFAULT_LEASE_MS,
    targets: Sequence[str] | None = None,
    operators: Sequence[str] | None = None,
    viewers: Sequence[str] | None = None,
    routers: Sequence[str] | None = None,
    verify: bool = True,
) -> zenoh.Config:
    """A mutual-TLS ``zenoh.Config`` for ``name`` in ``role`` from ``certs_dir``.

    Args:
        role: ``target``, ``operator``, ``viewer`` or ``router``.
        certs_dir: a directory made by ``hbox certs`` (``ca.crt`` and ``<role>/<name>.crt|key``).
        name: the target's id, or the user's or router's name.
        listen: endpoints to listen on (``tls/...``). Default: :data:`DEFAULT_TLS_ENDPOINT`
            for a target or router, none for an operator or viewer.
        connect: endpoints to connect to. Default: :data:`DEFAULT_TLS_ENDPOINT` for an operator
            or viewer, none for a target or router.
        mode: zenoh mode instead of the role's default (peer target, client host, router).
        lease_ms: the link lease, ms.
        targets, operators, viewers, routers: the names a target's or router's access control
            allows (default: those with a certificate in ``certs_dir``). A target always
            allows routers found there, and other targets to serve only their own keys.
        verify: check the node's own certificate first (:func:`verify_certificate`; a revoked
            one is refused too).

    Raises:
        CertificateError: a file is missing, or (``verify``) the certificate is not this
            role's, not signed by the CA, or out of date.
        NetConfigError: zenoh refused a value (e.g. an endpoint).
    """
    r = Role(certs._role(role))
    d = Path(certs_dir)
    where = f"{r.value} {name!r} TLS config from {str(d)!r}"
    if verify:
        verify_certificate(d, r, name)
    cert_path, key_path = certs.leaf_paths(d, r, name)
    for p in (d / certs.CA_CERT, cert_path, key_path):
        if not p.is_file():
            raise CertificateError(f"{p}: no such file")
    listener = r in (Role.TARGET, Role.ROUTER)
    default_mode = {Role.TARGET: "peer", Role.ROUTER: "router"}.get(r, "client")
    if listen is None:
        listen_list = [DEFAULT_TLS_ENDPOINT] if listener else []
    else:
        listen_list = _as_list(listen, f"{where}, listen option")
    if connect is None:
        connect_list = [] if listener else [DEFAULT_TLS_ENDPOINT]
    else:
        connect_list = _as_list(connect, f"{where}, connect option")
    for ep in [*listen_list, *connect_list]:
        if not ep.startswith("tls/"):
            raise NetConfigError(f"{where}: endpoint {ep!r} is not TLS (expected tls/<host>:<port>)")
    if isinstance(lease_ms, bool) or not isinstance(lease_ms, int) or lease_ms <= 0:
        raise NetConfigError(f"{where}: lease must be a positive int of ms, got {lease_ms!r}")

    config = zenoh.Config()
    _insert(config, "mode", mode or default_mode, where)
    _insert(config, "listen/endpoints", listen_list, where)
    _insert(config, "connect/endpoints", connect_list, where)
    _insert(config, "scouting/multicast/enabled", False, where)
    _insert(config, "transport/link/tx/lease", lease_ms, where)
    _insert(config, "transport/link/protocols", ["tls"], where)
    tls = {
        "root_ca_certificate": str((d / certs.CA_CERT).resolve()),
        "enable_mtls": True,
        "connect_certificate": str(cert_path.resolve()),
        "connect_private_key": str(key_path.resolve()),
        "verify_name_on_connect": True,
        "close_link_on_expiration": True,
    }
    if listener or listen_list:
        tls["listen_certificate"] = str(cert_path.resolve())
        tls["listen_private_key"] = str(key_path.resolve())
    for key, value in tls.items():
        _insert(config, f"{_TLS}/{key}", value, where)

    if listener or listen_list:

        def names(given: Sequence[str] | None, of: Role) -> list[str]:
            return list(given) if given is not None else certs.names_in(d, of)

        revoked = certs.revoked_in(d)

        target_names = names(targets, Role.TARGET)
        if r is Role.TARGET and name not in target_names:
            target_names.append(name)
        acl = access_control(
            targets=target_names,
            operators=names(operators, Role.OPERATOR),
            viewers=names(viewers, Role.VIEWER),
            routers=names(routers, Role.ROUTER),
            revoked=revoked,
        )
        _insert(config, "access_control", acl, where)
    return config
