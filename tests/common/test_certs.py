"""hbox certs and hapticbox.common.certs: a CA and per-role leaf certificates."""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from hapticbox.common import certs
from hapticbox.common.certs import CertificateError, Role
from hapticbox.common.security import verify_certificate
from hapticbox.host.cli import certs as certs_cli


def load(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="hbox")
    certs_cli.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["certs", *argv])
    code: int = args.func(args)
    return code


def test_makes_a_ca_and_one_certificate_per_role(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "pki"
    assert (
        cli(
            str(d),
            "--target",
            "box1",
            "--operator",
            "alice",
            "--viewer",
            "bob",
            "--host",
            "lab-pc",
            "--host",
            "10.0.0.7",
        )
        == 0
    )
    printed = capsys.readouterr().out.split()
    assert str(d / "ca.crt") in printed
    assert str(d / "target" / "box1.key") in printed
    ca = load(d / "ca.crt")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    ca_life = ca.not_valid_after_utc - ca.not_valid_before_utc
    assert ca_life == dt.timedelta(days=certs.DEFAULT_CA_DAYS)
    assert mode(d / "ca.key") == 0o600
    for role, name in (("target", "box1"), ("operator", "alice"), ("viewer", "bob")):
        crt, key = certs.leaf_paths(d, role, name)
        assert mode(key) == 0o600
        assert mode(crt) == 0o644
        leaf = load(crt)
        leaf.verify_directly_issued_by(ca)
        subject = leaf.subject
        assert subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == f"{role}:{name}"
        assert subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)[0].value == role
        assert leaf.not_valid_after_utc - leaf.not_valid_before_utc == dt.timedelta(days=certs.DEFAULT_DAYS)
        san = leaf.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "lab-pc"}
        assert set(san.get_values_for_type(x509.IPAddress)) == {
            ipaddress.ip_address(a) for a in ("127.0.0.1", "::1", "10.0.0.7")
        }
        eku = leaf.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)
        assert not leaf.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        assert certs.identity_of(crt) == certs.Identity(Role(role), name)
        assert verify_certificate(d, role, name) == crt
    assert certs.names_in(d, "operator") == ["alice"]


def test_days_and_an_existing_ca_is_reused(tmp_path: Path) -> None:
    certs.make_certs(tmp_path, targets=["box1"], days=30, ca_days=100)
    ca_before = (tmp_path / "ca.crt").read_bytes()
    assert cli(str(tmp_path), "--operator", "carol", "--days", "7") == 0
    assert (tmp_path / "ca.crt").read_bytes() == ca_before
    carol = load(tmp_path / "operator" / "carol.crt")
    carol.verify_directly_issued_by(load(tmp_path / "ca.crt"))
    assert carol.not_valid_after_utc - carol.not_valid_before_utc == dt.timedelta(days=7)
    ca = load(tmp_path / "ca.crt")
    assert ca.not_valid_after_utc - ca.not_valid_before_utc == dt.timedelta(days=100)


def test_never_overwrites_without_force(tmp_path: Path) -> None:
    certs.make_certs(tmp_path, targets=["box1"])
    key = tmp_path / "target" / "box1.key"
    before = key.read_bytes()
    with pytest.raises(CertificateError, match=r"box1\.crt.*box1\.key exist .*--force"):
        cli(str(tmp_path), "--operator", "dave", "--target", "box1")
    assert key.read_bytes() == before
    assert not (tmp_path / "operator" / "dave.crt").exists()  # nothing written when anything clashes
    ca = (tmp_path / "ca.crt").read_bytes()
    assert cli(str(tmp_path), "--target", "box1", "--force") == 0
    assert key.read_bytes() != before
    assert mode(key) == 0o600
    assert (tmp_path / "ca.crt").read_bytes() == ca  # --force replaces the leaf, not the CA
    with pytest.raises(CertificateError, match=r"ca\.crt.*--force"):
        cli(str(tmp_path), "--new-ca")
    assert cli(str(tmp_path), "--new-ca", "--force") == 0
    assert (tmp_path / "ca.crt").read_bytes() != ca
    with pytest.raises(CertificateError, match="not signed by"):
        verify_certificate(tmp_path, "target", "box1")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--target", "box/1"], r"invalid target id 'box/1': character\(s\) '/' not allowed"),
        (["--target", ""], "invalid target id '': empty"),
        (["--operator", "al ice"], "invalid operator name 'al ice'"),
        (["--viewer", "x" * 65], "invalid viewer name .*too long"),
        (["--operator", "a", "--operator", "a"], "operator 'a' given twice"),
        (["--target", "box1", "--days", "0"], "--days: must be a whole number of days >= 1"),
        (["--target", "box1", "--host", "bad host\u00e9"], "invalid host name"),
    ],
)
def test_bad_arguments_are_named_and_nothing_is_written(
    tmp_path: Path, argv: list[str], message: str
) -> None:
    d = tmp_path / "pki"
    with pytest.raises(CertificateError, match=message):
        cli(str(d), *argv)
    assert not d.exists()


def test_an_existing_ca_without_a_name_is_an_error(tmp_path: Path) -> None:
    certs.make_certs(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ca.crt", "ca.key"]
    with pytest.raises(CertificateError, match="already has a CA"):
        cli(str(tmp_path))


def test_a_ca_without_its_key_cannot_sign(tmp_path: Path) -> None:
    certs.make_certs(tmp_path)
    (tmp_path / "ca.key").unlink()
    with pytest.raises(CertificateError, match=r"ca\.key: no such file"):
        certs.make_certs(tmp_path, targets=["box1"])


def test_common_names() -> None:
    assert certs.common_name("target", "box1") == "target:box1"
    assert certs.parse_common_name("viewer:bob") == certs.Identity(Role.VIEWER, "bob")
    with pytest.raises(CertificateError, match="unknown role 'admin'"):
        certs.parse_common_name("admin:bob")
    with pytest.raises(CertificateError, match="expected '<role>:<name>'"):
        certs.parse_common_name("bob")
    with pytest.raises(CertificateError, match="invalid viewer name"):
        certs.parse_common_name("viewer:b:ob")


def test_expired_and_not_yet_valid_certificates_are_named(tmp_path: Path) -> None:
    certs.make_certs(tmp_path)
    now = dt.datetime.now(dt.UTC)
    certs.issue(tmp_path, "operator", "old", days=1, now=now - dt.timedelta(days=3))
    certs.issue(tmp_path, "operator", "new", days=1, now=now + dt.timedelta(days=3))
    with pytest.raises(CertificateError, match="expired on"):
        verify_certificate(tmp_path, "operator", "old")
    with pytest.raises(CertificateError, match="not valid before"):
        verify_certificate(tmp_path, "operator", "new")
