"""Who may join a run and how its links are kept: Zenoh's user:password sign-in (--secret-file) and TLS with
certificates both ends check (--tls DIR, made by `vform certs`). One Access is handed from the command line to the
session configs (agent/transport.py) and on to the processes a launcher starts. Thin; no Zenoh calls."""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
from dataclasses import dataclass, replace
from pathlib import Path

SECRET_HELP = ("a file of Zenoh's user:password lines: the world's router takes only clients signing in with one "
               "of its lines, and a robot or logger signs in with the first line of its own (default: no sign-in; "
               "on loopback, or on a network you trust). Lines named robot-N, logger and logger-NAME (a logger "
               "given --logger-name NAME) are those parts' own, and the router then lets each do only its part")
TLS_HELP = ("a folder made by `vform certs` (ca.pem, cert.pem, key.pem): every link is TLS, and the world's router "
            "and each process prove to each other that they hold a certificate of that authority; endpoints are "
            "then tls/HOST:PORT (default: plain TCP). A robot takes DIR/robot-ID/ instead when there is one, a logger "
            "DIR/logger/, or DIR/logger-NAME/ with --logger-name NAME (vform certs --robots, --logger, --loggers): a "
            "certificate of its own, with which it may do only its part")
TLS_FILES = ("ca.pem", "cert.pem", "key.pem")
# vform certs --robots/--logger: which certificate is whose, for the world's router (agent/transport.py, identity_acl)
IDENTITIES_FILE = "identities.json"
TRUSTED_NAME = "vformation world"  # the common name of the world's certificate (its hosts are alternative names)
LOGGER_NAME, LOGGER_FOLDER = "vformation logger", "logger"
_ROBOT_FOLDER = re.compile(r"robot-(\d+)")
_LOGGER_FOLDER = re.compile(r"logger(?:-([A-Za-z0-9_.-]+))?")  # logger/, or logger-NAME/ for a logger named NAME


def robot_name(robot_id: int) -> str:
    """The common name of robot robot_id's own certificate (a space: no host name is one)."""
    return f"vformation robot {robot_id}"


def robot_folder(tls_dir: str, robot_id: int) -> str:
    return os.path.join(tls_dir, f"robot-{robot_id}")


def logger_part(name: str = "") -> str:
    """A logger's folder in a --tls folder and its sign-in user: logger, or logger-NAME for one named NAME (vform certs
    --loggers, vform viz --logger-name), so that several loggers are told apart and each can be revoked alone."""
    return f"{LOGGER_FOLDER}-{name}" if name else LOGGER_FOLDER


def logger_name_arg(text: str) -> str:
    """argparse type of a logger's name: what a folder name and a sign-in user may hold."""
    if not _LOGGER_FOLDER.fullmatch(logger_part(text)) or not text:
        raise argparse.ArgumentTypeError(f"{text!r}: a logger's name is letters, digits, '_', '.' and '-'")
    return text


def logger_name(name: str = "") -> str:
    """The common name of a logger's own certificate."""
    return f"{LOGGER_NAME} {name}" if name else LOGGER_NAME


def logger_folders(tls_dir: str) -> list[str]:
    """The names of the loggers whose folders a --tls folder holds ("" for logger/)."""
    try:
        found = [m for d in os.scandir(tls_dir) if d.is_dir() and (m := _LOGGER_FOLDER.fullmatch(d.name))]
    except OSError:
        return []
    return sorted(m.group(1) or "" for m in found)


def robot_folders(tls_dir: str) -> list[int]:
    """The ids of the robot-N/ folders in a --tls folder."""
    try:
        found = [m for d in os.scandir(tls_dir) if d.is_dir() and (m := _ROBOT_FOLDER.fullmatch(d.name))]
    except OSError:
        return []
    return sorted(int(m.group(1)) for m in found)


def read_secret_lines(path: str) -> list[tuple[str, str]]:
    """(user, password) of each line of a --secret-file. The file is Zenoh's usrpwd dictionary, which the router
    reads whole: every line must be user:password."""
    try:
        lines = [(n, ln.strip()) for n, ln in enumerate(Path(path).read_text().splitlines(), 1) if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: {getattr(exc, 'strerror', None) or exc}") from None
    if not lines:
        raise ValueError(f"{path}: no user:password line")
    for n, line in lines:
        user, sep, password = line.partition(":")
        if not (sep and user and password):
            raise ValueError(f"{path}:{n}: expected user:password")
        if user != user.strip() or password != password.strip():  # Zenoh's router trims them: no sign-in would match
            raise ValueError(f"{path}:{n}: no spaces around the ':' of user:password")
    return [(user, password) for user, _, password in (line.partition(":") for _, line in lines)]


def _is_part(name: str) -> bool:
    """A user or folder named for a part of the run (robot-N, logger, logger-NAME), not the world's."""
    return _LOGGER_FOLDER.fullmatch(name) is not None or _ROBOT_FOLDER.fullmatch(name) is not None


def read_secret(path: str, part: str | None = None) -> tuple[str, str]:
    """(user, password) a process signs in with: the line of its part (robot-N, logger) if the file has one, else the
    first of the world's (a user not named for a part)."""
    lines = read_secret_lines(path)
    own = [line for line in lines if part is not None and line[0] == part]
    world = [line for line in lines if not _is_part(line[0])]
    if own or world:
        return (own or world)[0]
    users = ", ".join(u for u, _ in lines)
    raise ValueError(f"{path}: no {part + ' line and no ' if part else ''}line of the world's (it holds {users})")


def read_tls_dir(path: str) -> dict[str, str]:
    """The absolute paths of a --tls folder's three PEM files, each checked to be there and to read as PEM (Zenoh
    only says "Timeout" or names a Rust type when one is wrong)."""
    folder = Path(path)
    if not folder.is_dir():
        raise ValueError(f"{path}: not a folder (make one with: vform certs {path} --host HOST)")
    files = {}
    for name in TLS_FILES:
        f = folder / name
        try:
            head = f.read_text()[:100]
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"{f}: {getattr(exc, 'strerror', None) or exc} (vform certs writes {', '.join(TLS_FILES)})"
                             ) from None
        if not head.lstrip().startswith("-----BEGIN "):
            raise ValueError(f"{f}: not a PEM file")
        files[name] = str(f.resolve())
    return files


@dataclass(frozen=True)
class Identities:
    """Who is who at a router with access control: the subject (in Zenoh's terms: certificate common names, sign-in
    user names) of the world's processes, of each robot with an identity of its own, of loggers with one."""
    trusted: dict[str, list[str]] | None
    robots: dict[int, dict[str, list[str]]]
    logger: dict[str, list[str]] | None = None  # every logger's (one rule set: loggers may do alike)


def read_identities(path: str) -> tuple[str, dict[int, str], list[str]] | None:
    """(the world's certificate's common name, each robot's own, the loggers' own: the logger's and those of loggers
    with names) from a --tls folder's identities.json; None when it has none (one certificate for every process)."""
    f = Path(path) / IDENTITIES_FILE
    if not f.exists():
        return None
    try:
        d = json.loads(f.read_text())
        loggers = [*([d["logger"]] if d.get("logger") is not None else []), *d.get("loggers", {}).values()]
        names = d["trusted"], {int(i): n for i, n in d["robots"].items()}, loggers
        if not all(isinstance(n, str) for n in (names[0], *names[1].values(), *loggers)):
            raise TypeError
    except OSError as exc:
        raise ValueError(f"{f}: {exc.strerror}") from None
    except (ValueError, TypeError, KeyError, AttributeError):
        raise ValueError(f"{f}: not what vform certs --robots writes ({{\"trusted\": NAME, \"robots\": {{ID: NAME}}, "
                         "\"logger\": NAME})") from None
    return names


def secret_identities(path: str) -> tuple[list[str], dict[int, str], list[str]] | None:
    """(the world's users, each robot's own, the loggers') of a --secret-file with lines named for parts (robot-N,
    logger, logger-NAME); None when it has none (every process signs in alike)."""
    users = [u for u, _ in read_secret_lines(path)]
    robots = {int(m.group(1)): u for u in users if (m := _ROBOT_FOLDER.fullmatch(u))}
    loggers = [u for u in users if _LOGGER_FOLDER.fullmatch(u)]
    if not (robots or loggers):
        return None
    return [u for u in users if not _is_part(u)], robots, loggers


def identities_said(access: Access) -> str | None:
    """What a router with access control says once up."""
    if not (ids := access.identities()):
        return None
    loggers = max((len(names) for names in (ids.logger or {}).values()), default=0)
    who = [*([f"robots {id_ranges(sorted(ids.robots))}"] if ids.robots else []),
           *([f"{loggers} loggers" if loggers > 1 else "a logger"] if loggers else [])]
    if not who:  # every part's identity revoked (vform certs --revoke)
        return "no part has an identity of its own any more: the router lets only the world's processes in"
    return f"{' and '.join(who)} have identities of their own: the router lets each do only its part"


def tls_problems(path: str, now: datetime.datetime | None = None) -> list[str]:
    """What in a --tls folder would make every link fail with nothing but Zenoh's timeout: a certificate outside its
    dates, one its folder's authority did not sign, a key that is not the certificate's. The world checks (a robot
    does not: importing cryptography would cost each of 201 robots 60 ms of CPU at launch)."""
    from cryptography import x509
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives import serialization

    files = read_tls_dir(path)
    now = now or datetime.datetime.now(datetime.UTC)
    found, certs = [], {}
    try:
        read_identities(path)
    except ValueError as exc:
        found.append(str(exc))
    for name in ("ca.pem", "cert.pem"):
        try:
            certs[name] = x509.load_pem_x509_certificate(Path(files[name]).read_bytes())
        except ValueError:
            found.append(f"{files[name]}: not a certificate")
    key = None
    try:
        key = serialization.load_pem_private_key(Path(files["key.pem"]).read_bytes(), password=None)
    except (ValueError, TypeError):  # TypeError: a key locked with a password, which Zenoh cannot open either
        found.append(f"{files['key.pem']}: not a private key without a password")
    if found:
        return found
    again = f"make new ones: vform certs {path} --force"
    for name, cert in certs.items():
        if cert.not_valid_after_utc < now:
            found.append(f"{files[name]}: expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC ({again})")
        elif cert.not_valid_before_utc > now:
            found.append(f"{files[name]}: not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (is this "
                         "machine's clock right?)")
    try:
        certs["cert.pem"].verify_directly_issued_by(certs["ca.pem"])
    except (ValueError, TypeError, InvalidSignature):
        found.append(f"{files['cert.pem']}: not signed by {files['ca.pem']} (the two are from different vform certs)")
    if not is_key_of(key, certs["cert.pem"]):
        found.append(f"{files['key.pem']}: not the key of {files['cert.pem']} (the two are from different vform certs)")
    return found


def is_key_of(key, cert) -> bool:
    """The private key is the one whose public half the certificate holds."""
    from cryptography.hazmat.primitives import serialization

    raw = serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    return key.public_key().public_bytes(*raw) == cert.public_key().public_bytes(*raw)


@dataclass(frozen=True)
class Access:
    secret_file: str | None = None  # absolute, as the argtypes give it: children started elsewhere read it too
    tls_dir: str | None = None
    part: str | None = None  # robot-N or logger: whose sign-in line the process takes (for_robot, for_logger)

    @property
    def guarded(self) -> bool:
        """The run is kept from strangers: its router wants a sign-in, a certificate or both."""
        return bool(self.secret_file or self.tls_dir)

    def for_robot(self, robot_id: int) -> Access:
        """A robot's access: its own certificate (DIR/robot-ID/) when the folder has one, else the folder's. A folder
        named for another robot is refused: the world's router would let that certificate speak only as the other."""
        if self.tls_dir and (m := _ROBOT_FOLDER.fullmatch(Path(self.tls_dir).name)) and int(m.group(1)) != robot_id:
            raise ValueError(f"--tls {self.tls_dir}: robot {m.group(1)}'s certificate, not robot {robot_id}'s (give "
                             f"the folder above it, or {robot_folder(str(Path(self.tls_dir).parent), robot_id)})")
        return self._own(f"robot-{robot_id}")

    def for_logger(self, name: str = "") -> Access:
        """A logger's access: DIR/logger/ and the secret file's logger line when there are (it may only listen to the
        world), else the world's; for a logger named NAME, DIR/logger-NAME/ and the line logger-NAME."""
        return self._own(logger_part(name))

    def _own(self, part: str) -> Access:
        """The part's own certificate and sign-in line where there are, checked to be there (an error names the
        option)."""
        if self.secret_file:
            try:
                read_secret(self.secret_file, part)
            except ValueError as exc:
                raise ValueError(f"--secret-file {exc}") from None
        if not self.tls_dir:
            return replace(self, part=part)
        try:
            return replace(self, tls_dir=self._own_tls_dir(part), part=part)
        except ValueError as exc:
            raise ValueError(f"--tls {exc}") from None

    def _own_tls_dir(self, part: str) -> str:
        own = os.path.join(self.tls_dir, part)
        if os.path.isdir(own):
            read_tls_dir(own)
            return os.path.abspath(own)
        if not _has_own_files(self.tls_dir) and (held := _parts(self.tls_dir)):
            raise ValueError(f"{self.tls_dir}: no {part}/ (it holds the certificates of {held}), and no certificate "
                             "of its own")
        read_tls_dir(self.tls_dir)
        return self.tls_dir

    def identities(self) -> Identities | None:
        """Who is who at this router, by the world's --tls folder (identities.json) and --secret-file (lines named
        robot-N, logger); None when neither names a part (no access control: everyone may do anything)."""
        certs = read_identities(self.tls_dir) if self.tls_dir else None
        users = secret_identities(self.secret_file) if self.secret_file else None
        if not (certs or users):
            return None

        def subject(names: list[str], users: list[str]) -> dict[str, list[str]] | None:
            # both, when both name the part: a process must show the part's certificate and sign in as it
            s = {**({"cert_common_names": names} if names else {}), **({"usernames": users} if users else {})}
            return s or None

        cert_robots, user_robots = (certs[1] if certs else {}), (users[1] if users else {})
        robots = {i: subject([cert_robots[i]] if i in cert_robots else [], [user_robots[i]] if i in user_robots else [])
                  for i in sorted({*cert_robots, *user_robots})}
        trusted = {**({"cert_common_names": [certs[0]]} if certs else {}), **({"usernames": users[0]} if users else {})}
        # a secret file without a line of the world's: no one is the world's (no user names would be no condition)
        return Identities(None if users and not users[0] else trusted, robots,
                          subject(certs[2] if certs else [], users[2] if users else []))

    def args(self) -> list[str]:
        """The options that give a started process the same access."""
        return ([*(("--secret-file", self.secret_file) if self.secret_file else ()),
                 *(("--tls", self.tls_dir) if self.tls_dir else ())])

    def check_endpoints(self, endpoints: list[str], option: str) -> None:
        """With TLS every endpoint must be tls/ (a tcp/ one beside it would carry the run in the clear), and a tls/
        one needs the certificates."""
        for e in endpoints:
            port = e.split("#")[0].split("?")[0].rpartition(":")[2]  # tcp/HOST:PORT#iface=eth0
            if not (port.isdigit() and 1 <= int(port) <= 65535):  # 0, any port: the others could not know which
                raise ValueError(f"{option} {e}: expected PROTOCOL/HOST:PORT with a port 1..65535")
            if self.tls_dir and not e.startswith("tls/"):
                raise ValueError(f"{option} {e}: with --tls, endpoints are tls/HOST:PORT")
            if not self.tls_dir and e.startswith("tls/"):
                raise ValueError(f"{option} {e}: a tls/ endpoint needs --tls DIR (made by vform certs)")

    def router(self) -> dict[str, str]:
        """Zenoh config entries (path: JSON) for the world's router."""
        c = {}
        if self.secret_file:
            c["transport/auth/usrpwd/dictionary_file"] = json.dumps(self.secret_file)
            try:  # to sign in to the routers it links to (--connect), which ask for it as the world's router does
                c |= self._sign_in(None)
            except ValueError:  # no line of the world's: it links to none
                pass
        if self.tls_dir:
            f = read_tls_dir(self.tls_dir)
            c |= {"transport/link/tls/listen_certificate": json.dumps(f["cert.pem"]),
                  "transport/link/tls/listen_private_key": json.dumps(f["key.pem"]),
                  # shown to the routers it links to (--connect), which ask for it as the world's router does
                  "transport/link/tls/connect_certificate": json.dumps(f["cert.pem"]),
                  "transport/link/tls/connect_private_key": json.dumps(f["key.pem"]),
                  "transport/link/tls/root_ca_certificate": json.dumps(f["ca.pem"]),
                  "transport/link/tls/enable_mtls": "true"}  # a client must show a certificate of the same authority
        return c

    def client(self) -> dict[str, str]:
        """Zenoh config entries (path: JSON) for a robot, a logger or a test joining the world."""
        c = {}
        if self.secret_file:
            c |= self._sign_in(self.part)
        if self.tls_dir:
            f = read_tls_dir(self.tls_dir)
            c |= {"transport/link/tls/root_ca_certificate": json.dumps(f["ca.pem"]),
                  "transport/link/tls/connect_certificate": json.dumps(f["cert.pem"]),
                  "transport/link/tls/connect_private_key": json.dumps(f["key.pem"]),
                  "transport/link/tls/enable_mtls": "true"}
        return c

    def _sign_in(self, part: str | None) -> dict[str, str]:
        user, password = read_secret(self.secret_file, part)
        return {"transport/auth/usrpwd/user": json.dumps(user), "transport/auth/usrpwd/password": json.dumps(password)}

    def refused_hint(self) -> str:
        """Said with a failed connection: a router that wants a sign-in or a certificate and a client without one
        (or the other way round) just time out, with nothing in Zenoh's error to say why."""
        if self.secret_file:
            user = read_secret(self.secret_file, self.part)[0]
            said = [f"does the world take the line of {user} in {self.secret_file} (its --secret-file)?"]
        else:
            said = ["is the world started with a --secret-file? then give this process one of its lines"]
        if self.tls_dir:
            said.append(f"are the world's certificates from the same vform certs as {self.tls_dir}, still valid, and "
                        "does its cert.pem name the host in the endpoint (vform certs --host)?")
        return "; " + "; ".join(said)

    def unsafe_files(self) -> list[str]:
        """The files holding a secret that others than their owner can read."""
        files = [self.secret_file] if self.secret_file else []
        if self.tls_dir:
            files.append(read_tls_dir(self.tls_dir)["key.pem"])
        return [f for f in files if os.stat(f).st_mode & 0o077]


OPEN = Access()


def _checked(read):
    """An argparse type: a path that read accepts, made absolute (processes started elsewhere get it too)."""
    def check(text: str) -> str:
        try:
            read(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return os.path.abspath(text)
    return check


def id_ranges(ids: list[int]) -> str:
    """0-3,7 for [0, 1, 2, 3, 7] (as vform robots takes them)."""
    runs: list[list[int]] = []
    for i in ids:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ",".join(f"{a}-{b}" if b > a else f"{a}" for a, b in runs)


def _has_own_files(path: str) -> bool:
    return any((Path(path) / n).exists() for n in TLS_FILES)


def _parts(path: str) -> str:
    """Whose own certificates a --tls folder holds, as said: 'robots 0-3,7 and the logger'."""
    ids, loggers = robot_folders(path), logger_folders(path)
    return " and ".join([*([f"robots {id_ranges(ids)}"] if ids else []),
                         *(f"the logger {n}".rstrip() for n in loggers)])


def _read_part_tls_dir(path: str) -> None:
    """A robot's or a logger's --tls folder: its own three files, or (on a robots' or a logger's host) only robot-N/
    and logger/ folders, of which each process takes its own (Access.for_robot, Access.for_logger)."""
    if _has_own_files(path) or not _parts(path):
        read_tls_dir(path)


# a secret file as an option need not have a line of the world's: a robots' host may hold only its robots' lines
secret_file, tls_dir, part_tls_dir = _checked(read_secret_lines), _checked(read_tls_dir), _checked(_read_part_tls_dir)


def add_access_options(ap: argparse.ArgumentParser, part: bool = False) -> None:
    """part: a robot's or a logger's options, whose --tls folder may hold only their own certificates."""
    ap.add_argument("--secret-file", type=secret_file, metavar="FILE", help=SECRET_HELP)
    ap.add_argument("--tls", type=part_tls_dir if part else tls_dir, metavar="DIR", help=TLS_HELP)


def access_of(args: argparse.Namespace) -> Access:
    return Access(args.secret_file, args.tls)
