"""vform certs: the certificates of a run over TLS (--tls DIR). One authority signs one certificate that names every
host given; the world's router shows it to the robots and each robot shows it back (mutual TLS), so holding the folder
is what lets a process join. The authority's private key is not kept: to name another host, make a new folder and copy
it to every machine again."""

from __future__ import annotations

import datetime
import ipaddress
import os
from pathlib import Path

from agent.access import TLS_FILES

LOOPBACK = ("localhost", "127.0.0.1", "::1")  # vform run's own processes connect over loopback


def _name(host: str):
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def make_certs(folder: str, hosts: list[str], days: int, force: bool = False) -> dict[str, Path]:
    """Write ca.pem, cert.pem and key.pem (owner-only) into folder; the certificate names hosts and loopback."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    out = Path(folder)
    paths = {name: out / name for name in TLS_FILES}
    there = [str(p) for p in paths.values() if p.exists()]
    if there and not force:
        raise FileExistsError(f"{', '.join(there)} already there (--force makes new ones: every machine then needs "
                              "the new folder)")
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    until = now + datetime.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"vformation authority {now:%Y-%m-%d %H:%M}")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now).not_valid_after(until)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    key = ec.generate_private_key(ec.SECP256R1())
    names = list(dict.fromkeys([*hosts, *LOOPBACK]))
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, names[0])])).issuer_name(ca_name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now).not_valid_after(until)
            .add_extension(x509.SubjectAlternativeName([_name(h) for h in names]), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            # the router shows it as a server, each robot as a client
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    pem = serialization.Encoding.PEM
    paths["ca.pem"].write_bytes(ca.public_bytes(pem))
    paths["cert.pem"].write_bytes(cert.public_bytes(pem))
    paths["key.pem"].unlink(missing_ok=True)
    fd = os.open(paths["key.pem"], os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
    return paths


def names_of(cert_pem: Path) -> list[str]:
    """The hosts a certificate names (its subject alternative names)."""
    from cryptography import x509

    cert = x509.load_pem_x509_certificate(cert_pem.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return [str(n.value) for n in san]


def describe(folder: str) -> tuple[list[str], list[str]]:
    """(what a --tls folder holds, what in it would fail every link): the names its certificate gives and when it
    is valid; the world's own checks (agent.access.tls_problems)."""
    from cryptography import x509

    from agent.access import read_tls_dir, tls_problems

    files = read_tls_dir(folder)
    problems = tls_problems(folder)
    if any("not a certificate" in p for p in problems):
        return [], problems
    cert = x509.load_pem_x509_certificate(Path(files["cert.pem"]).read_bytes())
    return [f"{files['cert.pem']} names {', '.join(names_of(Path(files['cert.pem'])))}",
            f"valid from {cert.not_valid_before_utc:%Y-%m-%d %H:%M} to {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC"
            ], problems
