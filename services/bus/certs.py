"""A CA and one certificate per identity for the bus's TLS (`sgtm certs --out DIR`, sgtm/certs_cli.py).

DIR holds `ca.pem` and `ca.key` (kept, so more certificates can be issued later with the same
CA), and `<identity>.pem` / `<identity>.key` for each identity. A certificate's common name is
its identity: the router's access control (services/bus/acl.py) matches sessions by it.
Keys are written 0600. Every certificate names 127.0.0.1 and localhost, and each `--host`.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

DAYS = 825  # the longest lifetime TLS clients commonly accept for a leaf certificate
DEFAULT_HOSTS = ("127.0.0.1", "localhost")


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "sgtm"), x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _san(hosts: list[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for h in dict.fromkeys(hosts):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    # created 0600 from the start: the key is never readable by others, not even for a moment
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                  serialization.NoEncryption()))
    os.chmod(path, 0o600)  # an existing file keeps its mode through O_CREAT


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _validity(builder: x509.CertificateBuilder, days: int) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.timezone.utc)
    return builder.not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days))


def make_ca(out: Path, days: int = 3650) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    b = (x509.CertificateBuilder().subject_name(_name("sgtm CA")).issuer_name(_name("sgtm CA"))
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
         .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                      data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
                                      encipher_only=False, decipher_only=False), critical=True)
         .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False))
    cert = _validity(b, days).sign(key, hashes.SHA256())
    _write_key(out / "ca.key", key)
    _write_cert(out / "ca.pem", cert)
    return cert, key


def load_ca(out: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    cert = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    key = serialization.load_pem_private_key((out / "ca.key").read_bytes(), password=None)
    return cert, key  # type: ignore[return-value]


def issue(out: Path, identity: str, hosts: list[str], ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey],
          days: int = DAYS) -> Path:
    """Write `<identity>.pem` and `.key`, signed by `ca`; usable as a server (the router) and a
    client (everyone, mutual TLS)."""
    ca_cert, ca_key = ca
    key = ec.generate_private_key(ec.SECP256R1())
    b = (x509.CertificateBuilder().subject_name(_name(identity)).issuer_name(ca_cert.subject)
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
         .add_extension(_san(hosts), critical=False)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False))
    cert = _validity(b, days).sign(ca_key, hashes.SHA256())
    _write_key(out / f"{identity}.key", key)
    _write_cert(out / f"{identity}.pem", cert)
    return out / f"{identity}.pem"


def make_dir(out: str | Path, identities: list[str], hosts: list[str] = ()) -> list[str]:
    """Certificates for `identities` in `out`: a new CA when `out` has none, else the one there.
    Returns the identities written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    ca = load_ca(out) if (out / "ca.key").is_file() else make_ca(out)
    all_hosts = [*DEFAULT_HOSTS, *hosts]
    for ident in identities:
        issue(out, ident, all_hosts, ca)
    return identities
