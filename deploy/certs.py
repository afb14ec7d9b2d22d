"""vform certs: the certificates of a run over TLS (--tls DIR). One authority signs one certificate that names every
host given; the world's router shows it to the robots and each robot shows it back (mutual TLS), so holding the folder
is what lets a process join. With --robots, each of those robots gets a certificate of its own too (DIR/robot-N/, a
--tls folder by itself), by which the world's router lets it speak only as robot N; with --logger, a logger gets one
(DIR/logger/) by which it may only record (agent/transport.py, identity_acl), and with --loggers each logger named
(DIR/logger-NAME/), so that loggers are told apart.
The authority's private key is dropped unless --authority-key FILE keeps it (outside DIR, which goes to every machine);
with it, --add gives robots that join later, a logger or another host certificates of the same authority, and every
certificate made before still holds. --revoke takes a lost or stolen part's identity away (by its name, which is all the
router knows of a certificate: a part made again gets a new one)."""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
import re
from pathlib import Path

from agent.access import (
    IDENTITIES_FILE,
    TLS_FILES,
    TRUSTED_NAME,
    id_ranges,
    is_key_of,
    logger_folders,
    logger_name,
    logger_part,
    read_identities,
    robot_folder,
    robot_folders,
    robot_name,
)
from agent.argtypes import integer_in

LOOPBACK = ("localhost", "127.0.0.1", "::1")  # vform run's own processes connect over loopback


_HOST_LABEL = re.compile(r"(?!-)[A-Za-z0-9_-]{1,63}(?<!-)")


def host_name(text: str) -> str:
    """A name or address a certificate names its world's host by: '' made one for no host, and a robot was told
    to connect to tls/:7447."""
    try:
        return str(ipaddress.ip_address(text.strip("[]")))
    except ValueError:
        pass
    if len(text) <= 253 and all(_HOST_LABEL.fullmatch(label) for label in text.removesuffix(".").split(".")):
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: not a host name (letters, digits, '-' and '_' between dots) or an "
                                     "IP address")


MAX_DAYS = 36500  # 100 years: 10,000,000 days was a traceback (a date past the year 9999)


def valid_days(text: str) -> int:
    """How long certificates are valid, 1..MAX_DAYS days."""
    return integer_in(text, 1, MAX_DAYS, "100 years")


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


def _parts(folder: Path) -> dict[Path, str]:
    """The robot-N/, logger/ and logger-NAME/ folders in folder, each with its part's own common name."""
    return _part_folders(folder, robot_folders(str(folder)), logger_folders(str(folder)))


def _loggers(logger: bool, loggers: list[str]) -> list[str]:
    """The loggers asked for by name, "" for the logger without one."""
    return list(dict.fromkeys([*([""] if logger else []), *loggers]))


def _part_folders(folder: Path, robots: list[int], loggers: list[str]) -> dict[Path, str]:
    """These robots' and loggers' folders in folder, each with the common name its certificate is made for."""
    return {**{Path(robot_folder(str(folder), i)): robot_name(i) for i in robots},
            **{folder / logger_part(n): logger_name(n) for n in loggers}}


def _ours(folder: Path, robots: list[int], loggers: list[str]) -> list[Path]:
    """The files make_certs would write or replace in folder: its own three, identities.json, every robot's and
    logger's folder's."""
    files = [folder / n for n in (*TLS_FILES, IDENTITIES_FILE)]
    files += [f for d in _parts(folder) for f in d.iterdir() if f.name in TLS_FILES]
    return [*files, *(d / n for d in _part_folders(folder, robots, loggers) for n in TLS_FILES)]


def _issue(where: Path, ca, ca_key, common_name: str, names: list[str], until: datetime.datetime) -> dict[str, Path]:
    """ca.pem, cert.pem (common_name, the hosts names if any) and key.pem (owner-only) in where. A certificate naming
    hosts is the world's: its router shows it as a server, the world's loggers and other routers as clients; one naming
    none only connects (a robot's, a logger's)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)
    key = ec.generate_private_key(ec.SECP256R1())
    usages = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH] if names else [
        ExtendedKeyUsageOID.CLIENT_AUTH]
    builder = (x509.CertificateBuilder()
               .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
               .issuer_name(ca.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(now).not_valid_after(until)
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.ExtendedKeyUsage(usages), critical=False))
    if names:  # what a client checks the router's certificate against
        builder = builder.add_extension(x509.SubjectAlternativeName([_name(h) for h in names]), critical=False)
    pem = serialization.Encoding.PEM
    paths = {name: where / name for name in TLS_FILES}
    where.mkdir(parents=True, exist_ok=True)
    paths["ca.pem"].write_bytes(ca.public_bytes(pem))
    paths["cert.pem"].write_bytes(builder.sign(ca_key, hashes.SHA256()).public_bytes(pem))
    _write_key(paths["key.pem"], key)
    return paths


def _write_identities(folder: Path, robots: dict[int, str], loggers: dict[str, str], revoked: list[str] = ()
                      ) -> Path:
    """identities.json: "logger" the logger's without a name, "loggers" those of loggers by name. revoked: names no
    certificate made from here on takes (the router ignores the list: a name it is not given gets nothing)."""
    path = folder / IDENTITIES_FILE
    named = {n: loggers[n] for n in sorted(loggers) if n}
    path.write_text(json.dumps({"trusted": TRUSTED_NAME, "robots": {str(i): robots[i] for i in sorted(robots)},
                                "logger": loggers.get(""), **({"loggers": named} if named else {}),
                                **({"revoked": sorted(revoked)} if revoked else {})}, indent=1))
    return path


def _named(folder: str) -> tuple[dict[int, str], dict[str, str], list[str]]:
    """(each robot's name, each logger's by its name ("" for the logger without one), the names revoked) of a
    folder's identities.json; none when it has none."""
    if (named := read_identities(folder)) is None:  # ValueError naming the file when broken
        return {}, {}, []
    d = json.loads((Path(folder) / IDENTITIES_FILE).read_text())  # the loggers by name, and what was revoked
    loggers = {**({"": d["logger"]} if d.get("logger") else {}), **d.get("loggers", {})}
    return named[1], loggers, [n for n in d.get("revoked", []) if isinstance(n, str)]


def _fresh(base: str, taken: set[str]) -> str:
    """base, or base #2, #3...: the first not taken. A certificate made again for a part must not bear the name of
    one that may be lost or stolen (the router knows a certificate by its name alone)."""
    name, n = base, 1
    while name in taken:
        n += 1
        name = f"{base} #{n}"
    return name


def _outside(folder: Path, authority_key: str) -> Path:
    """The authority's key file, refused inside folder: that is what goes to every machine."""
    key = Path(authority_key)
    if key.resolve().is_relative_to(folder.resolve()):
        raise ValueError(f"--authority-key {authority_key}: inside {folder}, which is copied to the machines of a run; "
                         "keep the authority's key elsewhere (offline, best)")
    return key


def make_certs(folder: str, hosts: list[str], days: int, force: bool = False,
               robots: list[int] = (), logger: bool = False, authority_key: str | None = None,
               loggers: list[str] = ()) -> dict[str, Path]:
    """Write ca.pem, cert.pem and key.pem (owner-only) into folder; the certificate names hosts and loopback. With
    robots, also robot-N/ for each (the authority, a certificate named for robot N alone, its key), with logger
    logger/ the same, with loggers logger-NAME/ for each name, and identities.json, which tells the world's router
    whose certificate is whose. With force, the files of an earlier make_certs go first, robot and logger folders among
    them: a certificate of the old authority would no longer be taken anyway. With authority_key, the authority's
    private key is kept there (owner-only), for add_certs."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    out = Path(folder)
    kept = authority_key and _outside(out, authority_key)
    named = _loggers(logger, list(loggers))
    there = sorted({str(p) for p in [*_ours(out, list(robots), named), *([kept] if kept else [])] if p.exists()})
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
    # the world's common name is what the router's access control trusts with every key (hosts are alternative names)
    paths = _issue(out, ca, ca_key, TRUSTED_NAME, list(dict.fromkeys([*hosts, *LOOPBACK])), until)
    for where, name in _part_folders(out, list(robots), named).items():
        _issue(where, ca, ca_key, name, [], until)
    if robots or named:
        paths[IDENTITIES_FILE] = _write_identities(out, {i: robot_name(i) for i in robots},
                                                   {n: logger_name(n) for n in named})
    if kept:
        kept.parent.mkdir(parents=True, exist_ok=True)
        _write_key(kept, ca_key)
        paths["authority key"] = kept
    return paths


def add_certs(folder: str, authority_key: str, days: int, hosts: list[str] = (), robots: list[int] = (),
              logger: bool = False, force: bool = False, loggers: list[str] = ()) -> dict[str, Path]:
    """Certificates of folder's own authority (its key kept by make_certs in authority_key) for robots that join
    later, a logger, loggers by name, or (hosts) the world's certificate again naming these hosts too;
    identities.json gains the new parts. Every certificate made before still holds: the world's machine needs the new
    identities.json (its router reads it at start), each new part only its folder. None outlives the authority."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    out = Path(folder)
    ca_pem = out / "ca.pem"
    try:
        ca = x509.load_pem_x509_certificate(ca_pem.read_bytes())
    except FileNotFoundError:
        raise ValueError(f"{ca_pem}: no such file (--add adds to a folder vform certs made)") from None
    except ValueError:
        raise ValueError(f"{ca_pem}: not a certificate") from None
    key_path = _outside(out, authority_key)
    try:
        ca_key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except FileNotFoundError:
        raise ValueError(f"--authority-key {authority_key}: no such file") from None
    except (ValueError, TypeError):
        raise ValueError(f"--authority-key {authority_key}: not a private key without a password") from None
    if not is_key_of(ca_key, ca):
        raise ValueError(f"--authority-key {authority_key}: not the key of {ca_pem} (another vform certs' authority)")
    named = _loggers(logger, list(loggers))
    if not (hosts or robots or named):
        raise ValueError("--add: nothing to add (give --robots, --logger, --loggers or --host)")
    own, logger_names, revoked = _named(folder)
    there = [str(d) for d in _part_folders(out, list(robots), named) if d.exists()]
    if there and not force:
        raise FileExistsError(f"{', '.join(there)} already there (--force gives them new certificates, and the "
                              "router then refuses the old ones)")
    taken = {*own.values(), *logger_names.values(), *revoked}
    now = datetime.datetime.now(datetime.UTC)
    until = min(now + datetime.timedelta(days=days), ca.not_valid_after_utc)  # a certificate dies with its authority
    paths = {}
    if hosts:
        world = out / "cert.pem"
        names = names_of(world) if world.exists() else list(LOOPBACK)
        world_files = _issue(out, ca, ca_key, TRUSTED_NAME, list(dict.fromkeys([*hosts, *names])), until)
        paths |= {n: world_files[n] for n in ("cert.pem", "key.pem")}  # ca.pem is written again as it was
    for i in robots:
        if i in own:  # made again: the old certificate's name is given to no one from here on
            revoked.append(own[i])
        own[i] = _fresh(robot_name(i), taken)
        paths[f"robot-{i}"] = _issue(Path(robot_folder(folder, i)), ca, ca_key, own[i], [], until)["cert.pem"]
    for n in named:
        if n in logger_names:
            revoked.append(logger_names[n])
        logger_names[n] = _fresh(logger_name(n), taken)
        paths[logger_part(n)] = _issue(out / logger_part(n), ca, ca_key, logger_names[n], [], until)["cert.pem"]
    if robots or named:
        paths[IDENTITIES_FILE] = _write_identities(out, own, logger_names, revoked)
    paths["until"] = until
    return paths


def revoke_certs(folder: str, robots: list[int] = (), logger: bool = False, loggers: list[str] = ()
                 ) -> dict[str, Path]:
    """Take these parts' certificates away: identities.json names them no more (the world's router, started with it,
    then refuses them everything, as any certificate it is not told of) and lists their names as revoked, so that
    add_certs never gives a name of theirs again; their folders here go too. Needs no authority key."""
    import shutil

    own, logger_names, revoked = _named(folder)
    named = _loggers(logger, list(loggers))
    if not own and not logger_names:
        raise ValueError(f"{Path(folder) / IDENTITIES_FILE}: no robot or logger has an identity of its own to revoke")
    unknown, strangers = [i for i in robots if i not in own], [n for n in named if n not in logger_names]
    if unknown or strangers:
        who = [*([f"robot{'s' * (len(unknown) > 1)} {id_ranges(unknown)}"] if unknown else []),
               *(f"logger {n}".rstrip() for n in strangers)]
        raise ValueError(f"{Path(folder) / IDENTITIES_FILE} names no certificate of {' or '.join(who)}")
    if not (robots or named):
        raise ValueError("--revoke: nothing to revoke (give --robots, --logger or --loggers)")
    revoked += [own.pop(i) for i in robots] + [logger_names.pop(n) for n in named]
    for d in _part_folders(Path(folder), list(robots), named):
        shutil.rmtree(d, ignore_errors=True)
    return {IDENTITIES_FILE: _write_identities(Path(folder), own, logger_names, revoked)}


def names_of(cert_pem: Path) -> list[str]:
    """The hosts a certificate names (its subject alternative names)."""
    from cryptography import x509

    cert = x509.load_pem_x509_certificate(cert_pem.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return [str(n.value) for n in san]


def not_its_own(part: Path, own: str) -> str | None:
    """A part's folder holding another part's certificate than its own (common name own; robot-0/ with robot 1's,
    after a copy or a rename): the router would let its holder speak only as that other one. A robot checks only its
    folder's name (it does not import cryptography), so --check and vform robots look at the certificate's name."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    try:
        cert = x509.load_pem_x509_certificate((part / "cert.pem").read_bytes())
    except (OSError, ValueError):  # not this check's to say (tls_problems names it)
        return None
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    held = str(names[0].value) if names else ""
    if held != own and not re.fullmatch(re.escape(own) + r" #\d+", held):
        return f"{part}: holds the certificate of {held!r}, not {own!r} (the router would take it for that one)"
    return None


SOON_DAYS = 30  # --check says when a certificate ends within this many days


def _ends_soon(cert_pem: Path, now: datetime.datetime) -> str | None:
    """A line saying when a certificate ends, if that is within SOON_DAYS (not yet a problem: tls_problems says it
    once it has ended)."""
    from cryptography import x509

    until = x509.load_pem_x509_certificate(cert_pem.read_bytes()).not_valid_after_utc
    left = until - now
    return (f"soon: {cert_pem} ends on {until:%Y-%m-%d %H:%M} UTC, in {round(left / datetime.timedelta(days=1))} days"
            if datetime.timedelta(0) < left < datetime.timedelta(days=SOON_DAYS) else None)


def describe(folder: str) -> tuple[list[str], list[str]]:
    """(what a --tls folder holds, what in it would fail every link): the names its certificate gives and when it
    is valid, who has a certificate of their own, certificates ending soon; the world's own checks
    (agent.access.tls_problems), and the same of each robot-N/ and logger/, whose authority must be the folder's.
    A robots' (or a logger's) host holds only their folders: each is checked, and all must be of one authority."""
    from cryptography import x509

    from agent.access import Access, identities_said, read_tls_dir, tls_problems

    now = datetime.datetime.now(datetime.UTC)
    root, held, problems = Path(folder), [], []
    parts = _parts(root)
    if parts and not any((root / n).exists() for n in TLS_FILES):
        held.append(f"{folder} holds the certificates of {', '.join(d.name for d in parts)} (and not the world's)")
        reference = next(iter(parts)) / "ca.pem"  # a folder without one is named by tls_problems below
    else:
        files = read_tls_dir(folder)
        problems = tls_problems(folder)
        if any("not a certificate" in p for p in problems):
            return [], problems
        cert = x509.load_pem_x509_certificate(Path(files["cert.pem"]).read_bytes())
        held += [f"{files['cert.pem']} names {', '.join(names_of(Path(files['cert.pem'])))}",
                 f"valid from {cert.not_valid_before_utc:%Y-%m-%d %H:%M} to "
                 f"{cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC"]
        held += [soon for f in ("ca.pem", "cert.pem") if (soon := _ends_soon(Path(files[f]), now))]
        if not problems and (said := identities_said(Access(tls_dir=folder))):
            held.append(said)
            if revoked := _named(folder)[2]:
                held.append(f"revoked (refused by the router): {', '.join(revoked)}")
        reference = Path(files["ca.pem"])
        parts = _parts(reference.parent)
    for part, own in parts.items():
        try:
            found = tls_problems(str(part))
        except ValueError as exc:
            problems.append(str(exc))
            continue
        problems += found
        if reference.exists() and (part / "ca.pem").read_bytes() != reference.read_bytes():
            problems.append(f"{part}: of another authority than {reference} (from another vform certs)")
        if not found and (soon := _ends_soon(part / "cert.pem", now)):
            held.append(soon)
        if not found and (wrong := not_its_own(part, own)):
            problems.append(wrong)
    return held, problems
