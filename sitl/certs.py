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
same CNs. It uses the ``openssl`` command line tool (OpenSSL >= 1.1.1).

Examples::

    python -m sitl.certs --out certs --instances 2
    python -m sitl.certs --out certs --san DNS:router.lab --san IP:10.0.0.1   # a router on another host
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

DEFAULT_SANS = ("DNS:localhost", "IP:127.0.0.1")


class CertError(RuntimeError):
    """Certificate generation failed (openssl missing or an openssl step failed)."""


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


def _openssl() -> str:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("the openssl command line tool is needed (apt-get install openssl)")
    return exe


def _run(args: list[str]) -> None:
    proc = subprocess.run([_openssl(), *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise CertError(f"openssl {' '.join(args[:2])} failed: {proc.stderr.strip()}")


def _new_key(path: Path) -> None:
    _run(["genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", str(path)])
    os.chmod(path, 0o600)


def make_ca(out: Path, common_name: str = "mpc-quad-sitl plant-link CA", days: int = 365,
            name: str = "ca") -> IssuedCert:
    """Create a self-signed CA (``<name>.pem``, ``<name>.key``) in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    key, cert = out / f"{name}.key", out / f"{name}.pem"
    _new_key(key)
    _run(["req", "-x509", "-new", "-key", str(key), "-sha256", "-days", str(int(days)), "-subj", f"/CN={common_name}",
          "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign",
          "-out", str(cert)])
    return IssuedCert(common_name, cert, key)


def issue(ca: IssuedCert, out: Path, common_name: str, sans: tuple[str, ...] = DEFAULT_SANS,
          days: int = 365) -> IssuedCert:
    """Issue a leaf certificate ``<common_name>.pem`` / ``.key`` in ``out`` signed by ``ca``."""
    key, cert = out / f"{common_name}.key", out / f"{common_name}.pem"
    _new_key(key)
    with tempfile.TemporaryDirectory() as tmp:
        csr = Path(tmp) / "req.csr"
        ext = Path(tmp) / "ext.cnf"
        _run(["req", "-new", "-key", str(key), "-subj", f"/CN={common_name}", "-out", str(csr)])
        ext.write_text("basicConstraints=critical,CA:FALSE\n"
                       "keyUsage=critical,digitalSignature\n"
                       "extendedKeyUsage=serverAuth,clientAuth\n"
                       f"subjectAltName={','.join(normalise_san(s) for s in sans)}\n")
        _run(["x509", "-req", "-in", str(csr), "-CA", str(ca.cert), "-CAkey", str(ca.key), "-CAcreateserial",
              "-days", str(int(days)), "-sha256", "-extfile", str(ext), "-out", str(cert)])
    srl = ca.cert.with_suffix(".srl")
    if srl.exists():
        srl.unlink()
    return IssuedCert(common_name, cert, key)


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
