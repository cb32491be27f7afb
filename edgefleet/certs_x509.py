"""The X.509 half of `edgefleet certs`: a fleet CA (created, or loaded to be reused) and the EC P-256
keys and certificates it signs, keys written readable by their owner only. It knows nothing of the
fleet's identities and names (edgefleet.certs chooses them), and it is the one module that imports
`cryptography`: edgefleet.certs imports it only when credentials are created, so the rest of edgefleet
starts without it.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA_MIN_DAYS = 3650  # the CA outlives the certificates it signs: re-issuing them keeps a deployment's CA


@dataclass(frozen=True)
class Ca:
    """The CA that signs: its private key and its certificate."""

    key: ec.EllipticCurvePrivateKey
    cert: x509.Certificate


def write_private(path: Path, data: bytes) -> None:
    """Write `data` to `path` readable by its owner only (0600 from the start, no window)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(tmp, 0o600)
    tmp.replace(path)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _name(cn: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "edgefleet"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def load_or_create_ca(out: Path, *, now: datetime.datetime, days: int, force: bool) -> tuple[Ca, bool]:
    """The CA in `out` (ca.key, ca.pem), and whether it was created now: an existing one is loaded
    unless `force`. Raises FileExistsError for one of the two files without the other, ValueError for a
    key that is not EC."""
    ca_key_path, ca_cert_path = out / "ca.key", out / "ca.pem"
    if ca_cert_path.exists() and ca_key_path.exists() and not force:
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), password=None)
        ca_cert = x509.load_pem_x509_certificate(ca_cert_path.read_bytes())
        if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
            raise ValueError(f"{ca_key_path}: not an EC key written by edgefleet certs")
        return Ca(ca_key, ca_cert), False
    if (ca_cert_path.exists() or ca_key_path.exists()) and not force:
        raise FileExistsError(f"{out}: half a CA (ca.pem or ca.key missing); fix it or pass --force")
    ca = _new_ca(now, days)
    write_private(ca_key_path, _pem_key(ca.key))
    ca_cert_path.write_bytes(ca.cert.public_bytes(serialization.Encoding.PEM))
    return ca, True


def _new_ca(now: datetime.datetime, days: int) -> Ca:
    """A self-signed CA (CN `edgefleet CA`) that may sign certificates, not CAs."""
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name("edgefleet CA")
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(now + datetime.timedelta(days=max(days, CA_MIN_DAYS)))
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
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    return Ca(ca_key, ca_cert)


def issue(
    out: Path,
    ca: Ca,
    cn: str,
    *,
    server: bool,
    dns_names: Sequence[str],
    ip_names: Sequence[str] = (),
    now: datetime.datetime,
    until: datetime.datetime,
) -> None:
    """A new key and a certificate for `cn` signed by `ca` (server or client authentication, the given
    subject alternative names), written to `out/<cn>.key` (0600) and `out/<cn>.pem`."""
    key = ec.generate_private_key(ec.SECP256R1())
    usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
    ca_ski = ca.cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    sans: list[x509.GeneralName] = [x509.DNSName(d) for d in dns_names]
    sans += [x509.IPAddress(ipaddress.ip_address(a)) for a in ip_names]
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca.cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(until)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False)
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .sign(ca.key, hashes.SHA256())
    )
    write_private(out / f"{cn}.key", _pem_key(key))
    (out / f"{cn}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))


__all__ = ["Ca", "issue", "load_or_create_ca", "write_private"]
