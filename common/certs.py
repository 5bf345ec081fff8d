"""Certificates for Zenoh mutual TLS: one CA and a certificate per target, operator, viewer, router.

``hbox certs DIR`` (:mod:`hapticbox.host.cli.certs`) calls :func:`make_certs`. The
layout of a certificate directory::

    DIR/ca.crt                 the CA's certificate: every node trusts it (root_ca_certificate)
    DIR/ca.key                 the CA's private key (0600): keep it off the targets, offline if you can
    DIR/<role>/<name>.crt      a leaf certificate, <role> one of target, operator, viewer, router
    DIR/<role>/<name>.key      its private key (0600)

    DIR/revoked.json           the revocation list (``hbox certs DIR --revoke NAME``), if any

A leaf's subject is ``CN=<role>:<name>, OU=<role>, O=hapticbox``. Zenoh's access
control matches a TLS peer by its certificate's common name only
(``cert_common_names``), so the role is part of the CN: an operator named
``box1`` can never pass for the target ``box1``. Names obey the device-id rule of
:mod:`hapticbox.common.keys` (1-64 of ``A-Z a-z 0-9 _ -``), which keeps them
safe as file names and makes ``:`` an unambiguous separator.

Every leaf carries the subject alternative names ``localhost``, ``127.0.0.1`` and
``::1`` plus any ``hosts`` given (a name, or an IP address): zenoh checks the
address a client connects to against the listener's SANs
(``verify_name_on_connect``). Keys are ECDSA P-256 (PKCS#8 PEM). The CA lives
:data:`DEFAULT_CA_DAYS` days, a leaf :data:`DEFAULT_DAYS`; an existing file is
never overwritten unless ``force`` is given, and an existing CA is reused (pass
``new_ca`` to replace it, which invalidates every certificate it signed).

Revocation. :func:`revoke` (``hbox certs DIR --revoke NAME``) adds a certificate's CN to
``DIR/revoked.json`` (with its serial number and SHA-256 fingerprint, for the record);
:func:`revoked_in` reads it back, and :func:`hapticbox.common.security.secure_config` honours
it: the CN leaves every allow list of the generated access control and joins its deny
list, and a node refuses to run on a revoked certificate of its own. Zenoh matches a TLS
peer by its CN only and (1.10) takes no certificate revocation list, so a revoked CN stays
locked out as a name: a new certificate for the same person needs a new name. A node reads
the list when it starts: restart the targets and routers after a revocation (zenoh's
access control cannot change at run time).
"""

from __future__ import annotations

import datetime as dt
import enum
import ipaddress
import json
import os
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from hapticbox.common.errors import HapticBoxError, KeyExprError
from hapticbox.common.keys import validate_device_id

__all__ = [
    "CA_CERT",
    "CA_KEY",
    "DEFAULT_CA_DAYS",
    "DEFAULT_DAYS",
    "DEFAULT_HOSTS",
    "REVOKED",
    "CertificateError",
    "Identity",
    "Role",
    "common_name",
    "identity_of",
    "issue",
    "leaf_paths",
    "make_ca",
    "make_certs",
    "names_in",
    "parse_common_name",
    "revoke",
    "revoked_in",
]

#: the CA's certificate and key, relative to the certificate directory.
CA_CERT: Final = "ca.crt"
CA_KEY: Final = "ca.key"
#: the revocation list, relative to the certificate directory.
REVOKED: Final = "revoked.json"
#: default lifetimes, days.
DEFAULT_CA_DAYS: Final = 3650
DEFAULT_DAYS: Final = 365
#: subject alternative names every leaf gets.
DEFAULT_HOSTS: Final = ("localhost", "127.0.0.1", "::1")
#: the organisation in every subject.
ORGANIZATION: Final = "hapticbox"
#: a certificate starts being valid this long before it is made (clock skew between machines).
BACKDATE: Final = dt.timedelta(minutes=5)


class CertificateError(HapticBoxError, ValueError):
    """A certificate cannot be made or read: bad name, existing file, missing CA, unreadable PEM."""


class Role(enum.StrEnum):
    """Who a certificate belongs to."""

    TARGET = "target"
    OPERATOR = "operator"
    VIEWER = "viewer"
    ROUTER = "router"


@dataclass(frozen=True, slots=True)
class Identity:
    """A role and a name: what a leaf certificate says about its holder."""

    role: Role
    name: str

    @property
    def common_name(self) -> str:
        return common_name(self.role, self.name)


def _role(role: object) -> Role:
    try:
        return Role(str(role))
    except ValueError:
        raise CertificateError(f"unknown role {role!r} (one of {', '.join(r.value for r in Role)})") from None


def _name(role: Role, name: object) -> str:
    try:
        return validate_device_id(name)
    except KeyExprError as exc:
        what = "target id" if role is Role.TARGET else f"{role.value} name"
        text = str(exc).replace("invalid device id", f"invalid {what}", 1)
        raise CertificateError(text) from None


def common_name(role: Role | str, name: str) -> str:
    """The subject CN of ``name``'s certificate in ``role``: ``<role>:<name>``."""
    r = _role(role)
    return f"{r.value}:{_name(r, name)}"


def parse_common_name(cn: str) -> Identity:
    """``<role>:<name>`` back apart; CertificateError if it is not a hapticbox CN."""
    role, sep, name = cn.partition(":")
    if not sep:
        raise CertificateError(f"not a hapticbox certificate name {cn!r}: expected '<role>:<name>'")
    r = _role(role)
    return Identity(r, _name(r, name))


def leaf_paths(directory: str | os.PathLike[str], role: Role | str, name: str) -> tuple[Path, Path]:
    """``(certificate, key)`` paths of ``name`` in ``role`` under ``directory``."""
    r = _role(role)
    n = _name(r, name)
    base = Path(directory) / r.value
    return base / f"{n}.crt", base / f"{n}.key"


def names_in(directory: str | os.PathLike[str], role: Role | str) -> list[str]:
    """The names that have a certificate in ``directory`` for ``role``, sorted."""
    r = _role(role)
    base = Path(directory) / r.value
    if not base.is_dir():
        return []
    names = []
    for p in sorted(base.glob("*.crt")):
        try:
            names.append(_name(r, p.stem))
        except CertificateError:
            continue
    return names


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _days(days: object, what: str) -> int:
    if isinstance(days, bool) or not isinstance(days, int) or days < 1:
        raise CertificateError(f"{what}: must be a whole number of days >= 1, got {days!r}")
    return days


def _san(hosts: Iterable[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    seen: set[str] = set()
    for host in hosts:
        h = host.strip()
        if not h:
            raise CertificateError("empty host name for a certificate's subject alternative names")
        if h in seen:
            continue
        seen.add(h)
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
            continue
        except ValueError:
            pass
        try:
            h.encode("ascii")
            out.append(x509.DNSName(h))
        except (UnicodeEncodeError, ValueError):
            raise CertificateError(f"invalid host name {h!r} (an ASCII DNS name or an IP address)") from None
    return out


def _write(path: Path, data: bytes, mode: int, force: bool) -> None:
    """Write ``data`` with ``mode`` bits; never over an existing file unless ``force``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not force:
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
        except FileExistsError:
            raise CertificateError(f"{path} exists (pass --force to replace it)") from None
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
        return
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _read_cert(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except FileNotFoundError:
        raise CertificateError(f"{path}: no such file") from None
    except (OSError, ValueError) as exc:
        raise CertificateError(f"{path}: not a PEM certificate ({exc})") from None


def _read_ca(directory: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    cert = _read_cert(directory / CA_CERT)
    key_path = directory / CA_KEY
    try:
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except FileNotFoundError:
        raise CertificateError(
            f"{key_path}: no such file (the CA's key is needed to sign certificates)"
        ) from None
    except (OSError, ValueError, TypeError) as exc:
        raise CertificateError(f"{key_path}: not an unencrypted PEM private key ({exc})") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertificateError(f"{key_path}: not an EC private key")
    public = cert.public_key()
    if (
        not isinstance(public, ec.EllipticCurvePublicKey)
        or key.public_key().public_numbers() != public.public_numbers()
    ):
        raise CertificateError(f"{key_path} does not belong to {directory / CA_CERT}")
    return cert, key


def make_ca(
    directory: str | os.PathLike[str],
    *,
    days: int = DEFAULT_CA_DAYS,
    force: bool = False,
    now: dt.datetime | None = None,
) -> Path:
    """Make a new CA (``ca.crt``, ``ca.key``) in ``directory``; its certificate's path."""
    d = Path(directory)
    n = _days(days, "CA lifetime")
    if not force:
        for p in (d / CA_CERT, d / CA_KEY):
            if p.exists():
                raise CertificateError(f"{p} exists (pass --force to replace it)")
    start = (now or _now()) - BACKDATE
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
            x509.NameAttribute(NameOID.COMMON_NAME, f"{ORGANIZATION} CA"),
        ]
    )
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + dt.timedelta(days=n))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )
    d.mkdir(parents=True, exist_ok=True)
    _write(d / CA_KEY, _key_pem(key), 0o600, force)
    _write(d / CA_CERT, cert.public_bytes(serialization.Encoding.PEM), 0o644, force)
    return d / CA_CERT


def issue(
    directory: str | os.PathLike[str],
    role: Role | str,
    name: str,
    *,
    days: int = DEFAULT_DAYS,
    hosts: Sequence[str] = (),
    force: bool = False,
    now: dt.datetime | None = None,
    valid_until: dt.datetime | None = None,
) -> tuple[Path, Path]:
    """Sign a certificate for ``name`` in ``role`` with ``directory``'s CA; ``(cert, key)`` paths.

    The certificate is valid from ``now`` (default: now, less :data:`BACKDATE`) for ``days``
    days, or until ``valid_until`` (an aware datetime after the start; e.g. a few seconds from
    now, to see a live link close when it expires), for TLS server and client use, with SANs
    :data:`DEFAULT_HOSTS` plus ``hosts``.
    """
    r = _role(role)
    n = _name(r, name)
    d = Path(directory)
    life = _days(days, "certificate lifetime")
    cert_path, key_path = leaf_paths(d, r, n)
    if not force:
        for p in (cert_path, key_path):
            if p.exists():
                raise CertificateError(f"{p} exists (pass --force to replace it)")
    ca_cert, ca_key = _read_ca(d)
    start = (now or _now()) - BACKDATE
    end = start + dt.timedelta(days=life)
    if valid_until is not None:
        if valid_until.tzinfo is None or valid_until <= start:
            raise CertificateError(
                f"valid_until {valid_until!r}: must be a time zone-aware datetime after the start "
                f"of validity ({start:%Y-%m-%d %H:%M:%S} UTC)"
            )
        end = valid_until
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
            x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, r.value),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name(r, n)),
        ]
    )
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(_san([*DEFAULT_HOSTS, *hosts])), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    _write(key_path, _key_pem(key), 0o600, force)
    _write(cert_path, cert.public_bytes(serialization.Encoding.PEM), 0o644, force)
    return cert_path, key_path


def identity_of(path: str | os.PathLike[str]) -> Identity:
    """The role and name a hapticbox leaf certificate file names in its CN."""
    p = Path(path)
    cert = _read_cert(p)
    cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if len(cns) != 1:
        raise CertificateError(f"{p}: expected one subject common name, found {len(cns)}")
    value = cns[0].value
    text = value if isinstance(value, str) else value.decode()
    try:
        return parse_common_name(text)
    except CertificateError as exc:
        raise CertificateError(f"{p}: {exc}") from None


def make_certs(
    directory: str | os.PathLike[str],
    *,
    targets: Sequence[str] = (),
    operators: Sequence[str] = (),
    viewers: Sequence[str] = (),
    routers: Sequence[str] = (),
    days: int = DEFAULT_DAYS,
    ca_days: int = DEFAULT_CA_DAYS,
    hosts: Sequence[str] = (),
    force: bool = False,
    new_ca: bool = False,
) -> list[Path]:
    """Make the CA (unless one is there and ``new_ca`` is false) and every certificate asked for.

    Everything is checked before anything is written: bad names, duplicates, lifetimes,
    host names and files that exist (without ``force``) raise CertificateError first.
    Returns the paths written, CA first.
    """
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise CertificateError(f"{d} is not a directory")
    _days(days, "--days")
    _days(ca_days, "--ca-days")
    _san(hosts)
    wanted: list[tuple[Role, str]] = []
    for role, names in (
        (Role.TARGET, targets),
        (Role.OPERATOR, operators),
        (Role.VIEWER, viewers),
        (Role.ROUTER, routers),
    ):
        for name in names:
            item = (role, _name(role, name))
            if item in wanted:
                raise CertificateError(f"{role.value} {name!r} given twice")
            wanted.append(item)
    revoked = revoked_in(d) if d.is_dir() else frozenset()
    for role, name in wanted:
        if common_name(role, name) in revoked:
            raise CertificateError(
                f"{common_name(role, name)} is revoked ({d / REVOKED}): zenoh tells certificates "
                "apart by name only, so a new certificate needs a new name"
            )
    has_ca = (d / CA_CERT).exists() or (d / CA_KEY).exists()
    make_new_ca = new_ca or not has_ca
    existing: list[Path] = []
    if new_ca and has_ca and not force:
        existing += [p for p in (d / CA_CERT, d / CA_KEY) if p.exists()]
    if not make_new_ca:
        _read_ca(d)  # a CA that is there must be whole and usable
    if not force:
        for role, name in wanted:
            existing += [p for p in leaf_paths(d, role, name) if p.exists()]
    if existing:
        raise CertificateError(
            f"{', '.join(map(str, existing))} exist{'s' if len(existing) == 1 else ''} "
            "(pass --force to replace)"
        )
    written: list[Path] = []
    if make_new_ca:
        written += [make_ca(d, days=ca_days, force=force or new_ca), d / CA_KEY]
    for role, name in wanted:
        written += issue(d, role, name, days=days, hosts=hosts, force=force)
    return written


def _revocations(directory: Path) -> list[dict[str, str]]:
    """The entries of ``directory``'s revocation list ([] when there is none)."""
    path = directory / REVOKED
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return []
    except (OSError, ValueError) as exc:
        raise CertificateError(f"{path}: not a readable revocation list ({exc})") from None
    entries = data.get("revoked") if isinstance(data, dict) else None
    if not isinstance(entries, list):
        raise CertificateError(f"{path}: expected an object with a 'revoked' list")
    out: list[dict[str, str]] = []
    for i, entry in enumerate(entries):
        cn = entry.get("cn") if isinstance(entry, dict) else None
        if not isinstance(cn, str):
            raise CertificateError(f"{path}: revoked[{i}]: expected an object with a 'cn' string")
        try:
            parse_common_name(cn)
        except CertificateError as exc:
            raise CertificateError(f"{path}: revoked[{i}]: {exc}") from None
        out.append({k: str(v) for k, v in entry.items()})
    return out


def revoked_in(directory: str | os.PathLike[str]) -> frozenset[str]:
    """The CNs (``<role>:<name>``) revoked in ``directory`` (empty when it has no list).

    Raises CertificateError when the list is there but unreadable: a node must not start
    as if nobody were revoked.
    """
    return frozenset(e["cn"] for e in _revocations(Path(directory)))


def revoke(directory: str | os.PathLike[str], who: str, *, now: dt.datetime | None = None) -> list[str]:
    """Revoke ``who``: ``<role>:<name>``, or a bare name (every role that has a certificate of
    that name in ``directory``). Returns the CNs newly revoked (one already revoked is kept,
    not repeated); CertificateError if ``who`` names no certificate there.

    Each entry of ``DIR/revoked.json`` records the CN, the certificate's serial number and
    SHA-256 fingerprint (hex) and the time of revocation (UTC, ISO 8601).
    """
    d = Path(directory)
    if ":" in who:
        ident = parse_common_name(who)
        wanted = [ident]
    else:
        name = who.strip()
        wanted = [Identity(r, _name(r, name)) for r in Role if leaf_paths(d, r, name)[0].is_file()]
        if not wanted:
            try:
                _name(Role.OPERATOR, name)
            except CertificateError as exc:
                raise CertificateError(f"--revoke {who!r}: {exc}") from None
            raise CertificateError(f"--revoke {who!r}: no certificate of that name in {d} (any role)")
    entries = _revocations(d)
    known = {e["cn"] for e in entries}
    added: list[str] = []
    at = (now or _now()).isoformat(timespec="seconds")
    for ident in wanted:
        cert_path = leaf_paths(d, ident.role, ident.name)[0]
        if ident.common_name in known:
            continue
        entry = {"cn": ident.common_name, "at": at}
        if cert_path.is_file():
            cert = _read_cert(cert_path)
            entry["serial"] = format(cert.serial_number, "x")
            entry["sha256"] = cert.fingerprint(hashes.SHA256()).hex()
        entries.append(entry)
        added.append(ident.common_name)
    if added:
        text = json.dumps({"revoked": entries}, indent=2) + "\n"
        _write(d / REVOKED, text.encode(), 0o644, force=True)
    return added
