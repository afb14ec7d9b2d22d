"""vform certs: the certificates of a run over TLS (--tls DIR). One authority signs one certificate that names every
host given; the world's router shows it to the robots and each robot shows it back (mutual TLS), so holding the folder
is what lets a process join. With --robots, each of those robots gets a certificate of its own too (DIR/robot-N/, a
--tls folder by itself), by which the world's router lets it speak only as robot N; with --logger, a logger gets one
(DIR/logger/) by which it may only record (agent/transport.py, identity_acl).
The authority's private key is not kept: to name another host or robot, make a new folder and copy it to every
machine again."""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from pathlib import Path

from agent.access import (
    IDENTITIES_FILE,
    LOGGER_FOLDER,
    LOGGER_NAME,
    TLS_FILES,
    TRUSTED_NAME,
    robot_folder,
    robot_folders,
    robot_name,
)

LOOPBACK = ("localhost", "127.0.0.1", "::1")  # vform run's own processes connect over loopback


def _name(host: str):
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _write_key(path: Path, key) -> None:
    """The private key, owner-only from the moment the file exists."""
    from cryptography.hazmat.primitives import serialization

    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                  serialization.NoEncryption()))


def _parts(folder: Path) -> list[Path]:
    """The robot-N/ and logger/ folders in folder."""
    return [d for d in (*(Path(robot_folder(str(folder), i)) for i in robot_folders(str(folder))),
                        folder / LOGGER_FOLDER) if d.is_dir()]


def _ours(folder: Path, robots: list[int], logger: bool) -> list[Path]:
    """The files make_certs would write or replace in folder: its own three, identities.json, every robot-N/'s and
    the logger/'s."""
    files = [folder / n for n in (*TLS_FILES, IDENTITIES_FILE)]
    files += [f for d in _parts(folder) for f in d.iterdir() if f.name in TLS_FILES]
    parts = [*(Path(robot_folder(str(folder), i)) for i in robots), *([folder / LOGGER_FOLDER] if logger else [])]
    return [*files, *(d / n for d in parts for n in TLS_FILES)]


def make_certs(folder: str, hosts: list[str], days: int, force: bool = False,
               robots: list[int] = (), logger: bool = False) -> dict[str, Path]:
    """Write ca.pem, cert.pem and key.pem (owner-only) into folder; the certificate names hosts and loopback. With
    robots, also robot-N/ for each (the authority, a certificate named for robot N alone, its key), with logger
    logger/ the same, and identities.json, which tells the world's router whose certificate is whose. With force, the
    files of an earlier make_certs go first, robot and logger folders among them: a certificate of the old authority
    would no longer be taken anyway."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    out = Path(folder)
    there = sorted({str(p) for p in _ours(out, list(robots), logger) if p.exists()})
    if there and not force:
        shown = ", ".join(there[:4]) + (f" and {len(there) - 4} more" if len(there) > 4 else "")
        raise FileExistsError(f"{shown} already there (--force makes new ones: every machine then needs the new "
                              "folder)")
    for p in there:
        Path(p).unlink()
    for d in _parts(out):
        if not any(d.iterdir()):
            d.rmdir()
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
    pem = serialization.Encoding.PEM

    def issue(where: Path, common_name: str, names: list[str], usages: list) -> dict[str, Path]:
        key = ec.generate_private_key(ec.SECP256R1())
        builder = (x509.CertificateBuilder()
                   .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
                   .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
                   .not_valid_before(now).not_valid_after(until)
                   .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                   .add_extension(x509.ExtendedKeyUsage(usages), critical=False))
        if names:  # what a client checks the router's certificate against
            builder = builder.add_extension(x509.SubjectAlternativeName([_name(h) for h in names]), critical=False)
        paths = {name: where / name for name in TLS_FILES}
        where.mkdir(parents=True, exist_ok=True)
        paths["ca.pem"].write_bytes(ca.public_bytes(pem))
        paths["cert.pem"].write_bytes(builder.sign(ca_key, hashes.SHA256()).public_bytes(pem))
        _write_key(paths["key.pem"], key)
        return paths

    # the world's: the router shows it as a server, the world's loggers and other routers as clients. Its common name
    # is what the router's access control trusts with every key (the hosts are in its alternative names)
    paths = issue(out, TRUSTED_NAME, list(dict.fromkeys([*hosts, *LOOPBACK])),
                  [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH])
    for i in robots:  # a robot only connects: a client certificate naming no host
        issue(Path(robot_folder(folder, i)), robot_name(i), [], [ExtendedKeyUsageOID.CLIENT_AUTH])
    if logger:
        issue(out / LOGGER_FOLDER, LOGGER_NAME, [], [ExtendedKeyUsageOID.CLIENT_AUTH])
    if robots or logger:
        paths[IDENTITIES_FILE] = out / IDENTITIES_FILE
        paths[IDENTITIES_FILE].write_text(json.dumps({"trusted": TRUSTED_NAME, "robots": {
            str(i): robot_name(i) for i in robots}, "logger": LOGGER_NAME if logger else None}, indent=1))
    return paths


def names_of(cert_pem: Path) -> list[str]:
    """The hosts a certificate names (its subject alternative names)."""
    from cryptography import x509

    cert = x509.load_pem_x509_certificate(cert_pem.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return [str(n.value) for n in san]


def describe(folder: str) -> tuple[list[str], list[str]]:
    """(what a --tls folder holds, what in it would fail every link): the names its certificate gives and when it
    is valid, who has a certificate of their own; the world's own checks (agent.access.tls_problems), and the same
    of each robot-N/ and logger/, whose authority must be the folder's."""
    from cryptography import x509

    from agent.access import Access, identities_said, read_tls_dir, tls_problems

    files = read_tls_dir(folder)
    problems = tls_problems(folder)
    if any("not a certificate" in p for p in problems):
        return [], problems
    cert = x509.load_pem_x509_certificate(Path(files["cert.pem"]).read_bytes())
    held = [f"{files['cert.pem']} names {', '.join(names_of(Path(files['cert.pem'])))}",
            f"valid from {cert.not_valid_before_utc:%Y-%m-%d %H:%M} to {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC"]
    if not problems and (said := identities_said(Access(tls_dir=folder))):
        held.append(said)
    for part in _parts(Path(files["ca.pem"]).parent):
        try:
            problems += tls_problems(str(part))
        except ValueError as exc:
            problems.append(str(exc))
            continue
        if (part / "ca.pem").read_bytes() != Path(files["ca.pem"]).read_bytes():
            problems.append(f"{part}: of another authority than {files['ca.pem']} (from another vform certs)")
    return held, problems
