"""``python -m sitl.certs``: a certificate authority and per-role certificates for the plant link's
zenoh TLS / mutual TLS (``docs/plant-link.md`` "Security").

Writes into ``--out DIR``::

    ca.pem  ca.key                        the certificate authority (keep ca.key private)
    router.pem  router.key                CN "router"
    plant-<I>.pem  plant-<I>.key          CN "plant-<I>"      for I in 0 .. instances-1
    autopilot-<I>.pem  autopilot-<I>.key  CN "autopilot-<I>"

Every leaf certificate is signed by the CA, carries the subject alternative names given with
``--san`` (default ``DNS:localhost, IP:127.0.0.1``: every role may also listen, e.g. the plant of
a direct peer link) and both ``serverAuth`` and ``clientAuth`` key usages, because a zenoh peer is
client on the links it opens and server on the links it accepts. The common name is what the
access-control policy matches (``autopilot/plant_link/security.py``). Keys are ECDSA P-256 in
PKCS#8 PEM; validity ``--days`` (default 365).

This is a development / test CA: for a real deployment use your organisation's PKI, with the
same CNs. It uses the ``cryptography`` package (a dependency of the project: nothing outside pip).

Examples::

    python -m sitl.certs --out certs --instances 2
    python -m sitl.certs --out certs --san DNS:router.lab --san IP:10.0.0.1   # a router on another host
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

DEFAULT_SANS = ("DNS:localhost", "IP:127.0.0.1")


class CertError(RuntimeError):
    """Certificate generation failed (e.g. the CA key is not an EC key)."""


@dataclass(frozen=True)
class IssuedCert:
    """One generated certificate: its common name and its PEM files."""

    common_name: str
    cert: Path
    key: Path


def role_common_name(role: str, instance: int | None = None) -> str:
    """The certificate common name of a role (``router``, ``plant-<I>``, ``autopilot-<I>``): the
    name the access-control policy matches, :func:`autopilot.plant_link.security.common_name`."""
    from autopilot.plant_link.security import common_name

    return common_name(role, instance)


def normalise_san(text: str) -> str:
    """``DNS:name`` / ``IP:addr`` as given, or a bare name / address turned into one of them."""
    text = text.strip()
    if ":" in text and text.split(":", 1)[0].upper() in ("DNS", "IP"):
        kind, value = text.split(":", 1)
        if kind.upper() == "IP":
            ipaddress.ip_address(value)  # ValueError on a bad address
        return f"{kind.upper()}:{value}"
    try:
        ipaddress.ip_address(text)
        return f"IP:{text}"
    except ValueError:
        if not text:
            raise ValueError("empty subject alternative name") from None
        return f"DNS:{text}"


def _new_key(path: Path) -> ec.EllipticCurvePrivateKey:
    """A new ECDSA P-256 key, written to ``path`` as unencrypted PKCS#8 PEM readable by its owner only."""
    key = ec.generate_private_key(ec.SECP256R1())
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    if path.exists():
        path.unlink()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    os.chmod(path, 0o600)  # whatever the umask
    return key


def _load_key(path: Path) -> ec.EllipticCurvePrivateKey:
    key = serialization.load_pem_private_key(path.read_bytes(), password=None)
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertError(f"{path}: not an EC private key")
    return key


def _san(text: str) -> x509.GeneralName:
    kind, value = normalise_san(text).split(":", 1)
    return x509.IPAddress(ipaddress.ip_address(value)) if kind == "IP" else x509.DNSName(value)


def _builder(subject: x509.Name, issuer: x509.Name, public_key: ec.EllipticCurvePublicKey,
             days: int) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.timezone.utc)
    return (x509.CertificateBuilder().subject_name(subject).issuer_name(issuer).public_key(public_key)
            .serial_number(x509.random_serial_number()).not_valid_before(now)
            .not_valid_after(now + datetime.timedelta(days=int(days)))
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(public_key), critical=False))


def _key_usage(*, digital_signature: bool = False, key_cert_sign: bool = False,
               crl_sign: bool = False) -> x509.KeyUsage:
    return x509.KeyUsage(digital_signature=digital_signature, content_commitment=False, key_encipherment=False,
                         data_encipherment=False, key_agreement=False, key_cert_sign=key_cert_sign,
                         crl_sign=crl_sign, encipher_only=False, decipher_only=False)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def make_ca(out: Path, common_name: str = "mpc-quad-sitl plant-link CA", days: int = 365,
            name: str = "ca") -> IssuedCert:
    """Create a self-signed CA (``<name>.pem``, ``<name>.key``) in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    key_path, cert_path = out / f"{name}.key", out / f"{name}.pem"
    key = _new_key(key_path)
    subject = _name(common_name)
    cert = (_builder(subject, subject, key.public_key(), days)
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .add_extension(_key_usage(key_cert_sign=True, crl_sign=True), critical=True)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    _write_cert(cert_path, cert)
    return IssuedCert(common_name, cert_path, key_path)


def issue(ca: IssuedCert, out: Path, common_name: str, sans: tuple[str, ...] = DEFAULT_SANS,
          days: int = 365) -> IssuedCert:
    """Issue a leaf certificate ``<common_name>.pem`` / ``.key`` in ``out`` signed by ``ca``."""
    names = [_san(s) for s in sans]  # ValueError on a bad name, before any file is written
    ca_cert = x509.load_pem_x509_certificate(ca.cert.read_bytes())
    ca_key = _load_key(ca.key)
    key_path, cert_path = out / f"{common_name}.key", out / f"{common_name}.pem"
    key = _new_key(key_path)
    cert = (_builder(_name(common_name), ca_cert.subject, key.public_key(), days)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_key_usage(digital_signature=True), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    _write_cert(cert_path, cert)
    return IssuedCert(common_name, cert_path, key_path)


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def generate(out: Path | str, instances: int = 1, sans: tuple[str, ...] = DEFAULT_SANS,
             days: int = 365) -> dict[str, IssuedCert]:
    """Generate the CA, the router's and every instance's plant and autopilot certificates.

    Returns a mapping common name -> :class:`IssuedCert` (``"ca"`` for the CA)."""
    out = Path(out)
    if instances < 1:
        raise ValueError(f"instances must be >= 1, got {instances}")
    ca = make_ca(out, days=days)
    issued = {"ca": ca, "router": issue(ca, out, role_common_name("router"), sans, days)}
    for i in range(int(instances)):
        for role in ("plant", "autopilot"):
            cn = role_common_name(role, i)
            issued[cn] = issue(ca, out, cn, sans, days)
    return issued


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.certs",
                                description="Generate a CA and per-role certificates for the plant link's zenoh TLS.")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory (created)")
    p.add_argument("--instances", type=int, default=1, metavar="N", help="plant/autopilot pairs 0..N-1 (default 1)")
    p.add_argument("--san", action="append", default=None, metavar="DNS:NAME|IP:ADDR",
                   help="subject alternative name of every certificate (repeatable; default DNS:localhost, "
                        "IP:127.0.0.1); list the hosts that listen (router, plant) when verify_name is on")
    p.add_argument("--days", type=int, default=365, help="validity in days (default 365)")
    args = p.parse_args(argv)
    try:
        sans = tuple(normalise_san(s) for s in (args.san or DEFAULT_SANS))
        issued = generate(args.out, args.instances, sans, args.days)
    except (ValueError, CertError, OSError) as exc:
        print(f"sitl.certs: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) else 1
    for cn, c in issued.items():
        print(f"{cn:14s} {c.cert}  {c.key}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
