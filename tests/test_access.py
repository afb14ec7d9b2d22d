"""--secret-file and --tls: how a process's access is read, checked and handed on (agent/access.py), and the
certificates vform certs makes (deploy/certs.py). The links themselves are tested with real processes in
test_process_swarm.py."""

import argparse

import pytest

from agent.access import Access, read_tls_dir
from deploy.certs import make_certs, names_of


def test_vform_certs_names_the_hosts_and_loopback_keeps_the_key_private_and_replaces_nothing_unasked(tmp_path):
    folder = tmp_path / "tls"
    paths = make_certs(str(folder), ["world.lab", "10.0.0.5"], days=3)
    assert names_of(paths["cert.pem"]) == ["world.lab", "10.0.0.5", "localhost", "127.0.0.1", "::1"]
    assert paths["key.pem"].stat().st_mode & 0o777 == 0o600
    assert set(read_tls_dir(str(folder))) == {"ca.pem", "cert.pem", "key.pem"}
    before = paths["cert.pem"].read_bytes()
    with pytest.raises(FileExistsError, match="ca.pem.*--force"):
        make_certs(str(folder), [], days=3)
    assert paths["cert.pem"].read_bytes() == before
    make_certs(str(folder), [], days=3, force=True)
    assert paths["cert.pem"].read_bytes() != before and paths["key.pem"].stat().st_mode & 0o777 == 0o600


def test_a_tls_folder_s_faults_are_named_by_file(tmp_path):
    with pytest.raises(ValueError, match="not a folder.*vform certs"):
        read_tls_dir(str(tmp_path / "none"))
    make_certs(str(tmp_path), [], days=1)
    (tmp_path / "key.pem").unlink()
    with pytest.raises(ValueError, match="key.pem"):
        read_tls_dir(str(tmp_path))
    (tmp_path / "key.pem").write_text("not a key\n")
    with pytest.raises(ValueError, match="key.pem: not a PEM file"):
        read_tls_dir(str(tmp_path))


def test_endpoints_must_match_the_access(tmp_path):
    make_certs(str(tmp_path), [], days=1)
    tls = Access(tls_dir=str(tmp_path))
    tls.check_endpoints(["tls/127.0.0.1:7447"], "--listen")
    with pytest.raises(ValueError, match="--listen tcp/0.0.0.0:7447: with --tls"):
        tls.check_endpoints(["tls/127.0.0.1:7447", "tcp/0.0.0.0:7447"], "--listen")  # one plain link is a way in
    with pytest.raises(ValueError, match="--connect tls/h:1: a tls/ endpoint needs --tls"):
        Access().check_endpoints(["tls/h:1"], "--connect")
    Access().check_endpoints(["tcp/[::1]:7447", "tcp/10.0.0.5:65535#iface=eth0"], "--connect")
    for bad in ("tcp/127.0.0.1:0", "tcp/h:99999", "tcp/h", "tcp/h:x"):  # 0: a world on a port nobody could know
        with pytest.raises(ValueError, match=f"--listen {bad}: expected PROTOCOL/HOST:PORT with a port 1..65535"):
            Access().check_endpoints([bad], "--listen")
    assert tls.router()["transport/link/tls/enable_mtls"] == "true"  # the router asks for the client's certificate
    assert tls.client()["transport/link/tls/connect_certificate"] == f'"{tmp_path / "cert.pem"}"'


@pytest.mark.parametrize("entry", ["agent", "world", "viz"])
def test_each_process_takes_access_options_hands_them_on_and_refuses_a_mismatched_endpoint(entry, tmp_path, capsys):
    """What the launcher passes (Access.args) parses back to the same Access in each process, and a --tls process
    given a plain endpoint stops before any session opens, naming it."""
    import importlib

    from agent.access import access_of

    module = importlib.import_module(f"{entry}.process" if entry != "viz" else "viz.logger")
    secret = tmp_path / "secret"
    secret.write_text("swarm:pw\n")
    make_certs(str(tmp_path / "tls"), [], days=1)
    access = Access(str(secret), str(tmp_path / "tls"))
    base = {"agent": ["--id", "1"], "world": ["obstacles"], "viz": ["--save", str(tmp_path / "r.rrd")]}[entry]
    assert access_of(module.build_parser().parse_args([*base, *access.args()])) == access
    option = "--listen" if entry == "world" else "--connect"
    main = module._main if entry == "world" else module.main
    with pytest.raises(SystemExit) as stop:
        main([*base, *access.args(), option, "tcp/127.0.0.1:1"])
    assert stop.value.code == 2 and f"{option} tcp/127.0.0.1:1: with --tls" in capsys.readouterr().err


def test_the_secrets_others_can_read_are_named(tmp_path):
    """The world warns of each: a --secret-file, and a --tls folder's key.pem."""
    secret = tmp_path / "secret"
    secret.write_text("swarm:pw\n")
    secret.chmod(0o600)
    make_certs(str(tmp_path / "tls"), [], days=1)
    access = Access(str(secret), str(tmp_path / "tls"))
    assert access.unsafe_files() == []
    (tmp_path / "tls" / "key.pem").chmod(0o640)
    secret.chmod(0o604)
    assert access.unsafe_files() == [str(secret), str(tmp_path / "tls" / "key.pem")]


def test_the_world_names_what_in_a_tls_folder_would_fail_every_link_in_silence(tmp_path, capsys):
    """Certificates out of date, from two vform certs, a key not the certificate's: Zenoh's links would only time
    out. The world refuses to start, naming the file."""
    import datetime
    import shutil

    from agent.access import tls_problems
    from world.process import _main

    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    make_certs(str(ours), [], days=2)
    make_certs(str(theirs), [], days=2)
    assert tls_problems(str(ours)) == []
    now = datetime.datetime.now(datetime.UTC)
    later = tls_problems(str(ours), now + datetime.timedelta(days=3))
    assert len(later) == 2 and all("expired on" in p and "--force" in p for p in later)
    assert "not valid before" in tls_problems(str(ours), now - datetime.timedelta(days=1))[0]
    shutil.copy(theirs / "key.pem", ours / "key.pem")
    assert tls_problems(str(ours)) == [f"{ours / 'key.pem'}: not the key of {ours / 'cert.pem'} (the two are from "
                                       "different vform certs)"]
    shutil.copy(theirs / "ca.pem", ours / "ca.pem")
    assert tls_problems(str(ours))[0].startswith(f"{ours / 'cert.pem'}: not signed by {ours / 'ca.pem'}")
    (ours / "cert.pem").write_text((ours / "key.pem").read_text())  # PEM, but a key
    assert tls_problems(str(ours)) == [f"{ours / 'cert.pem'}: not a certificate"]
    assert _main(["obstacles", "--tls", str(ours), "--listen", "tls/127.0.0.1:1"]) == 2
    assert f"world: error: {ours / 'cert.pem'}: not a certificate" in capsys.readouterr().err


def test_a_certificate_s_hosts_are_names_or_addresses_and_its_folder_is_no_file(tmp_path, capsys):
    """--host '' made a certificate for no host, and told the robots to connect to tls/:7447; a file given for the
    folder was mkdir's '[Errno 17] File exists'."""
    from deploy.certs import host_name
    from deploy.cli import main

    for ok, taken in (("world-1.lab.example", "world-1.lab.example"), ("10.0.0.5", "10.0.0.5"), ("[::1]", "::1"),
                      ("my_host", "my_host")):
        assert host_name(ok) == taken
    for bad in ("", "a b", "-x.org", "x-.org", "a..b", "x" * 64, "tcp/host"):
        with pytest.raises(argparse.ArgumentTypeError, match="not a host name"):
            host_name(bad)
    (tmp_path / "file").write_text("")
    assert main(["certs", str(tmp_path / "file")]) == 2
    assert capsys.readouterr().err == f"vform: error: {tmp_path / 'file'}: a file, not a folder\n"


def test_a_certificate_is_valid_for_1_to_36500_days():
    """--days 10000000 was a traceback (OverflowError: a date past the year 9999) after the folder was made."""
    from deploy.certs import valid_days

    assert valid_days("1") == 1 and valid_days("36500") == 36500
    for bad in ("0", "36501", "10000000", "-3"):
        with pytest.raises(argparse.ArgumentTypeError, match=rf"must be 1..36500, 100 years \(got {bad}\)"):
            valid_days(bad)
    with pytest.raises(argparse.ArgumentTypeError, match="not an integer: '1.5'"):
        valid_days("1.5")


def test_vform_certs_check_says_what_a_folder_names_and_what_the_world_would_refuse(tmp_path, capsys):
    import shutil

    from deploy.cli import main

    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    make_certs(str(ours), ["world.lab"], days=3)
    make_certs(str(theirs), [], days=3)
    assert main(["certs", str(ours), "--check"]) == 0
    out = capsys.readouterr()
    assert "names world.lab, localhost, 127.0.0.1, ::1" in out.out and "fine" in out.err
    shutil.copy(theirs / "ca.pem", ours / "ca.pem")
    assert main(["certs", str(ours), "--check"]) == 1
    assert f"problem: {ours / 'cert.pem'}: not signed by" in capsys.readouterr().out
    assert main(["certs", str(tmp_path / "none"), "--check"]) == 2
    capsys.readouterr()
    make_certs(str(ours), [], days=3, force=True, robots=[0, 1])
    make_certs(str(theirs), [], days=3, force=True, robots=[1])
    shutil.rmtree(ours / "robot-1")
    shutil.copytree(theirs / "robot-1", ours / "robot-1")  # self-consistent, but of the other authority
    assert main(["certs", str(ours), "--check"]) == 1
    out = capsys.readouterr().out
    assert "robots 0-1 have identities of their own" in out
    assert f"problem: {ours / 'robot-1'}: of another authority than {ours / 'ca.pem'}" in out


def test_vform_certs_check_takes_a_robots_hosts_folder_and_says_what_ends_soon(tmp_path, capsys):
    """A robots' host holds only its robots' folders: --check checks each, and names one of another authority or
    holding another robot's certificate. Certificates ending within 30 days are said (soon, not yet a problem); a
    year's are not."""
    import shutil

    from deploy.cli import main

    full, other, host = tmp_path / "tls", tmp_path / "other", tmp_path / "host"
    make_certs(str(full), [], days=5, robots=[1, 2])
    make_certs(str(other), [], days=365, robots=[5])
    for i in (1, 2):
        shutil.copytree(full / f"robot-{i}", host / f"robot-{i}")
    assert main(["certs", str(host), "--check"]) == 0
    out = capsys.readouterr().out
    assert f"{host} holds the certificates of robot-1, robot-2 (and not the world's)" in out
    assert f"soon: {host / 'robot-2' / 'cert.pem'} ends on " in out and "in 5 days" in out
    shutil.copytree(other / "robot-5", host / "robot-5")
    shutil.copytree(full / "robot-2", host / "robot-3")  # renamed: a robot checks only its folder's name
    assert main(["certs", str(host), "--check"]) == 1
    out = capsys.readouterr().out
    assert f"problem: {host / 'robot-5'}: of another authority than {host / 'robot-1' / 'ca.pem'}" in out
    assert f"{host / 'robot-3'}: holds the certificate of 'vformation robot 2', not 'vformation robot 3'" in out
    assert "robot-1: holds" not in out and "robot-2: holds" not in out
    assert main(["certs", str(full), "--check"]) == 0
    assert capsys.readouterr().out.count("soon: ") == 4  # the authority, the world's and both robots'
    assert main(["certs", str(other), "--check"]) == 0
    assert "soon" not in capsys.readouterr().out


def test_vform_certs_robots_gives_each_robot_a_folder_of_its_own_and_force_replaces_them_all(tmp_path):
    """--robots: robot-N/ holds the authority, a client certificate named for robot N alone and its key (owner-only);
    --logger the same in logger/; identities.json says whose is whose. Without --force nothing is replaced; with it
    an earlier run's robot and logger folders go too (their authority is gone)."""
    import json

    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    from agent.access import read_identities, robot_folders

    folder = tmp_path / "tls"
    make_certs(str(folder), ["world.lab"], days=3, robots=[0, 1, 2, 5], logger=True)
    assert robot_folders(str(folder)) == [0, 1, 2, 5]
    assert read_identities(str(folder)) == ("vformation world", {i: f"vformation robot {i}" for i in (0, 1, 2, 5)},
                                            ["vformation logger"])
    logger = x509.load_pem_x509_certificate((folder / "logger" / "cert.pem").read_bytes())
    assert logger.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "vformation logger"
    cert = x509.load_pem_x509_certificate((folder / "robot-5" / "cert.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "vformation robot 5"
    assert list(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value) == [
        ExtendedKeyUsageOID.CLIENT_AUTH]  # it cannot pass for the router
    assert (folder / "robot-5" / "ca.pem").read_bytes() == (folder / "ca.pem").read_bytes()
    assert (folder / "robot-5" / "key.pem").stat().st_mode & 0o777 == 0o600
    with pytest.raises(FileExistsError, match="already there"):
        make_certs(str(folder / "robot-5" / ".."), [], days=3, robots=[7])
    make_certs(str(folder), [], days=3, force=True, robots=[7])
    assert robot_folders(str(folder)) == [7] and not (folder / "logger").exists()
    assert json.loads((folder / "identities.json").read_text()) == {
        "trusted": "vformation world", "robots": {"7": "vformation robot 7"}, "logger": None}
    make_certs(str(folder), [], days=3, force=True)  # one certificate for all again: nothing says otherwise
    assert robot_folders(str(folder)) == [] and read_identities(str(folder)) is None


def test_vform_certs_add_gives_parts_that_join_later_certificates_of_the_same_authority(tmp_path):
    """--authority-key keeps the authority's key (owner-only, never inside DIR); --add then signs robots that join
    later, a logger and the world's certificate naming another host with it. The certificates made before still hold
    (same ca.pem), identities.json gains the new parts, and nothing outlives the authority. Refused, naming the file:
    another authority's key, a key inside DIR, a part already there (unless --force), nothing to add."""
    import datetime
    import json

    from cryptography import x509

    from agent.access import read_identities, robot_folders, tls_problems
    from deploy.certs import add_certs, describe

    folder, key = tmp_path / "tls", tmp_path / "offline" / "ca.key"
    with pytest.raises(ValueError, match="inside .*tls, which is copied"):
        make_certs(str(folder), [], days=3, authority_key=str(folder / "ca.key"))
    make_certs(str(folder), ["a.lab"], days=3, robots=[0, 1], authority_key=str(key))
    assert key.stat().st_mode & 0o777 == 0o600
    ca, robot_0 = ((folder / n).read_bytes() for n in ("ca.pem", "robot-0/cert.pem"))
    paths = add_certs(str(folder), str(key), days=30, hosts=["b.lab"], robots=[2, 7], logger=True)
    assert robot_folders(str(folder)) == [0, 1, 2, 7]
    assert (folder / "ca.pem").read_bytes() == ca and (folder / "robot-0/cert.pem").read_bytes() == robot_0
    assert read_identities(str(folder)) == ("vformation world", {i: f"vformation robot {i}" for i in (0, 1, 2, 7)},
                                            ["vformation logger"])
    assert names_of(folder / "cert.pem") == ["b.lab", "a.lab", "localhost", "127.0.0.1", "::1"]
    authority = x509.load_pem_x509_certificate(ca)
    for part in ("robot-7", "logger", "."):
        x509.load_pem_x509_certificate((folder / part / "cert.pem").read_bytes()).verify_directly_issued_by(authority)
        assert (folder / part / "ca.pem").read_bytes() == ca
        assert (folder / part / "key.pem").stat().st_mode & 0o777 == 0o600
    assert paths["until"] == authority.not_valid_after_utc < datetime.datetime.now(datetime.UTC) + \
        datetime.timedelta(days=4)  # asked for 30 days: cut to the authority's 3
    assert tls_problems(str(folder)) == [] and describe(str(folder))[1] == []
    before = (folder / "robot-7/cert.pem").read_bytes()
    with pytest.raises(FileExistsError, match="robot-7 already there"):
        add_certs(str(folder), str(key), days=3, robots=[7, 8])
    assert not (folder / "robot-8").exists()
    add_certs(str(folder), str(key), days=3, robots=[7], force=True)
    assert (folder / "robot-7/cert.pem").read_bytes() != before
    make_certs(str(tmp_path / "other"), [], days=3, authority_key=str(tmp_path / "other.key"))
    with pytest.raises(ValueError, match="other.key: not the key of .*ca.pem"):
        add_certs(str(folder), str(tmp_path / "other.key"), days=3, robots=[9])
    with pytest.raises(ValueError, match="nothing to add"):
        add_certs(str(folder), str(key), days=3)
    with pytest.raises(ValueError, match="ca.pem: no such file"):
        add_certs(str(tmp_path / "none"), str(key), days=3, robots=[9])
    assert json.loads((folder / "identities.json").read_text())["logger"] == "vformation logger"


def test_vform_certs_revoke_and_a_certificate_made_again_leave_no_old_name_let_in(tmp_path):
    """The router knows a certificate by its name alone. So --revoke takes a part's name out of identities.json (no
    authority key needed) and lists it as revoked, a part made again (--add --force) gets a new name (robot 3 #2), and
    a revoked name is never given again: a lost or stolen certificate stays refused."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    from agent.access import identities_said, read_identities
    from deploy.certs import add_certs, describe, revoke_certs

    folder, key = tmp_path / "tls", str(tmp_path / "ca.key")
    make_certs(str(folder), [], days=3, robots=[0, 3], logger=True, authority_key=key)
    revoke_certs(str(folder), robots=[3])
    assert read_identities(str(folder))[1] == {0: "vformation robot 0"} and not (folder / "robot-3").exists()
    add_certs(str(folder), key, days=3, robots=[3])  # back: under a name the revoked certificate does not bear
    add_certs(str(folder), key, days=3, robots=[0], logger=True, force=True)  # made again: the old ones refused
    trusted, robots, loggers = read_identities(str(folder))
    assert robots == {0: "vformation robot 0 #2", 3: "vformation robot 3 #2"} and loggers == ["vformation logger #2"]
    cert = x509.load_pem_x509_certificate((folder / "robot-3" / "cert.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "vformation robot 3 #2"
    assert "revoked (refused by the router): vformation logger, vformation robot 0, vformation robot 3" in \
        describe(str(folder))[0]
    with pytest.raises(ValueError, match="names no certificate of robot 5$"):
        revoke_certs(str(folder), robots=[0, 5])
    assert 0 in read_identities(str(folder))[1]  # nothing revoked
    revoke_certs(str(folder), robots=[0, 3], logger=True)
    assert read_identities(str(folder))[1:] == ({}, [])  # the access control stays on: only the world's get in
    assert identities_said(Access(tls_dir=str(folder))).startswith("no part has an identity of its own")
    with pytest.raises(ValueError, match="no robot or logger has an identity of its own to revoke"):
        revoke_certs(str(folder), robots=[0])


def test_loggers_by_name_have_identities_of_their_own_each_revoked_alone(tmp_path):
    """vform certs --loggers observer,lab: logger-NAME/ each, named apart ("vformation logger lab") and all let do
    what a logger may (one subject of the access control, listing every logger's name). A logger given
    --logger-name takes its folder and its sign-in line; one revoked leaves the others in."""
    from agent.access import Identities, identities_said, read_identities
    from deploy.certs import revoke_certs
    from viz.logger import build_parser

    folder, secret = tmp_path / "tls", tmp_path / "secret"
    make_certs(str(folder), [], days=3, robots=[0], logger=True, loggers=["observer", "lab"])
    assert read_identities(str(folder))[2] == ["vformation logger", "vformation logger lab",
                                               "vformation logger observer"]
    secret.write_text("swarm:pw\nlogger-lab:pl\n")
    secret.chmod(0o600)
    args = build_parser().parse_args(["--save", str(tmp_path / "x.rrd"), "--logger-name", "lab", "--tls", str(folder),
                                      "--secret-file", str(secret)])
    lab = Access(secret, str(folder)).for_logger(args.logger_name)
    assert lab.tls_dir == str(folder / "logger-lab")
    assert lab.client()["transport/auth/usrpwd/user"] == '"logger-lab"'
    assert Access(secret_file=str(secret)).for_logger().client()["transport/auth/usrpwd/user"] == '"swarm"'
    assert Access(secret, str(folder)).identities().logger == {
        "cert_common_names": ["vformation logger", "vformation logger lab", "vformation logger observer"],
        "usernames": ["logger-lab"]}
    revoke_certs(str(folder), loggers=["lab"])
    assert not (folder / "logger-lab").exists() and (folder / "logger-observer").exists()
    ids = Access(tls_dir=str(folder)).identities()
    assert ids == Identities({"cert_common_names": ["vformation world"]},
                             {0: {"cert_common_names": ["vformation robot 0"]}},
                             {"cert_common_names": ["vformation logger", "vformation logger observer"]})
    assert identities_said(Access(tls_dir=str(folder))).startswith("robots 0 and 2 loggers have identities")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--save", "x.rrd", "--logger-name", "a/b"])


def test_a_robot_or_a_logger_takes_its_own_certificate_and_no_other_robots(tmp_path):
    """--tls DIR: robot N takes DIR/robot-N/ if there, a logger DIR/logger/, else DIR's own. A robots' host may hold
    only robot folders (not the world's key); a robot without one there, or given another robot's folder, is told
    before it connects, and so is a logger without its own."""
    import shutil

    from agent.access import part_tls_dir, tls_dir

    full, host = tmp_path / "tls", tmp_path / "robots-host"
    make_certs(str(full), [], days=1, robots=[0, 1, 2], logger=True)
    assert Access(tls_dir=str(full)).for_robot(1).tls_dir == str(full / "robot-1")
    assert Access(tls_dir=str(full)).for_robot(4).tls_dir == str(full)  # no folder of its own: the world's
    assert Access(tls_dir=str(full)).for_logger().tls_dir == str(full / "logger")
    for i in (0, 2):
        shutil.copytree(full / f"robot-{i}", host / f"robot-{i}")
    assert part_tls_dir(str(host)) == str(host)  # a robot's (or logger's) option: only their folders is fine
    with pytest.raises(argparse.ArgumentTypeError, match="cert.pem"):
        tls_dir(str(host))  # the world's and a router's: they need the world's certificate
    assert Access(tls_dir=str(host)).for_robot(2).client()["transport/link/tls/connect_certificate"] == (
        f'"{host / "robot-2" / "cert.pem"}"')
    with pytest.raises(ValueError, match=f"{host}: no robot-1/ .*robots 0,2\\), and no certificate of its own"):
        Access(tls_dir=str(host)).for_robot(1)
    with pytest.raises(ValueError, match="no logger/ \\(it holds the certificates of robots 0,2\\)"):
        Access(tls_dir=str(host)).for_logger()
    with pytest.raises(ValueError, match="robot 0's certificate, not robot 2's"):
        Access(tls_dir=str(host / "robot-0")).for_robot(2)
    assert Access(tls_dir=str(host / "robot-0")).for_robot(0).tls_dir == str(host / "robot-0")
    with pytest.raises(argparse.ArgumentTypeError, match="cert.pem"):
        part_tls_dir(str(tmp_path))  # neither the three files nor robot folders


def test_a_broken_identities_json_is_named_by_the_world(tmp_path):
    from agent.access import tls_problems

    make_certs(str(tmp_path), [], days=1, robots=[0])
    (tmp_path / "identities.json").write_text('{"trusted": "vformation world", "robots": ["0"]}')
    assert tls_problems(str(tmp_path)) == [f"{tmp_path / 'identities.json'}: not what vform certs --robots writes "
                                           '({"trusted": NAME, "robots": {ID: NAME}, "logger": NAME})']


def test_the_access_control_lets_robot_n_speak_only_as_robot_n():
    """identity_acl, read as a table: every key a robot's certificate is let at holds its own id or is the world's word
    to all; the world's certificate is let at everything."""
    from agent.access import Identities
    from agent.transport import identity_acl

    acl = identity_acl(Identities({"cert_common_names": ["vformation world"]},
                                  {i: {"cert_common_names": [f"vformation robot {i}"]} for i in (3, 4)}))
    assert acl["default_permission"] == "deny"
    by_id = {r["id"]: r for r in acl["rules"]}
    policy = {p["subjects"][0]: p["rules"] for p in acl["policies"]}
    subject = {s.pop("id"): s["cert_common_names"] for s in acl["subjects"]}
    assert subject == {"trusted": ["vformation world"], "robot-3": ["vformation robot 3"],
                       "robot-4": ["vformation robot 4"]}
    assert by_id["trusted"]["key_exprs"] == ["**"] and policy["trusted"] == ["trusted"]
    three = {(by_id[r]["flows"][0], by_id[r]["messages"][0]): by_id[r]["key_exprs"] for r in policy["robot-3"]}
    assert three[("ingress", "put")] == ["vform/**/agent/3/cmd", "vform/**/agent/3/bcast"]
    assert three[("egress", "put")] == ["vform/**/agent/3/sense", "vform/**/world/end", "vform/**/world/hold"]
    assert three[("ingress", "liveliness_token")] == ["vform/**/alive/3/*"]
    for (flow, message), exprs in three.items():
        for e in exprs:
            own = "/agent/3/" in e or "/alive/3/" in e
            worlds = "/world/" in e or e.endswith("/alive/world")
            # told of the world's subscribers, to every robot's commands (without, its publishers send nothing)
            told = (flow, message) == ("egress", "declare_subscriber") and e.endswith(("agent/*/cmd", "agent/*/bcast"))
            assert own or worlds or told, (flow, message, e)


def test_a_secret_file_with_lines_named_for_parts_gives_each_its_own_sign_in(tmp_path):
    """Lines robot-N and logger are those parts' own: each signs in with its line where there is one, else with the
    first of the world's (a user named for no part); a file with neither is refused naming what it holds."""
    from agent.access import access_of, read_secret, secret_identities

    f = tmp_path / "secret"
    f.write_text("robot-0:p0\nswarm:pw\nrobot-2:p2\nlogger:pl\nlab:pw2\n")
    assert read_secret(str(f)) == ("swarm", "pw")  # the world's, not robot 0's first line
    assert read_secret(str(f), "robot-2") == ("robot-2", "p2") and read_secret(str(f), "robot-1") == ("swarm", "pw")
    assert read_secret(str(f), "logger") == ("logger", "pl")
    assert secret_identities(str(f)) == (["swarm", "lab"], {0: "robot-0", 2: "robot-2"}, ["logger"])
    access = Access(secret_file=str(f))
    assert access.for_robot(2).client()["transport/auth/usrpwd/user"] == '"robot-2"'
    assert access.for_logger().client()["transport/auth/usrpwd/user"] == '"logger"'
    assert access.router()["transport/auth/usrpwd/user"] == '"swarm"'  # to routers it links to
    host = tmp_path / "robots-host"
    host.write_text("robot-0:p0\n")  # a robots' host: only its robots' lines
    from agent.process import build_parser

    args = build_parser().parse_args(["--id", "0", "--secret-file", str(host)])  # an option it takes
    assert access_of(args).for_robot(0).client()["transport/auth/usrpwd/user"] == '"robot-0"'
    with pytest.raises(ValueError, match="no robot-1 line and no line of the world's \\(it holds robot-0\\)"):
        Access(secret_file=str(host)).for_robot(1)
    assert "transport/auth/usrpwd/user" not in Access(secret_file=str(host)).router()  # it signs in nowhere
    from agent.transport import router_config

    with pytest.raises(ValueError, match="--connect: with lines named for robots or loggers in .*a sign-in goes one"):
        router_config(["tcp/127.0.0.1:1"], access=access, connect=["tcp/127.0.0.1:2"])  # before any session opens
    f.write_text("swarm:pw\n")
    assert secret_identities(str(f)) is None  # every process alike: no access control


def test_who_is_who_at_the_router_by_certificate_by_sign_in_or_by_both(tmp_path):
    """Access.identities: a part named by both must show its certificate and sign in as itself; by one, that one.
    The world's processes are those with the world's certificate and a line of the world's; a secret file without one
    makes no one the world's (an empty list of user names would be no condition)."""
    from agent.access import Identities

    make_certs(str(tmp_path / "tls"), [], days=1, robots=[0, 1], logger=True)
    tls, secret = str(tmp_path / "tls"), tmp_path / "secret"
    secret.write_text("swarm:pw\nrobot-1:p1\nrobot-2:p2\n")
    cn = {"cert_common_names": ["vformation world"]}
    assert Access(tls_dir=tls).identities() == Identities(cn, {
        0: {"cert_common_names": ["vformation robot 0"]}, 1: {"cert_common_names": ["vformation robot 1"]}},
        {"cert_common_names": ["vformation logger"]})
    assert Access(secret_file=str(secret)).identities() == Identities(
        {"usernames": ["swarm"]}, {1: {"usernames": ["robot-1"]}, 2: {"usernames": ["robot-2"]}}, None)
    assert Access(str(secret), tls).identities() == Identities(cn | {"usernames": ["swarm"]}, {
        0: {"cert_common_names": ["vformation robot 0"]},
        1: {"cert_common_names": ["vformation robot 1"], "usernames": ["robot-1"]},
        2: {"usernames": ["robot-2"]}}, {"cert_common_names": ["vformation logger"]})
    secret.write_text("robot-1:p1\n")
    assert Access(secret_file=str(secret)).identities().trusted is None
    secret.write_text("swarm:pw\n")
    assert Access(secret_file=str(secret)).identities() is None and Access(str(secret)).for_robot(1).part == "robot-1"


def test_nothing_listening_is_told_apart_from_a_router_that_gives_no_answer():
    """A refused TCP connection means no world there at all; a listener that never answers, or an endpoint
    that cannot be probed, keeps the sign-in and certificate hints."""
    import socket

    from agent.transport import nothing_listens, unreached_hint

    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        there = f"tcp/127.0.0.1:{listener.getsockname()[1]}"
        with socket.socket() as closed:
            closed.bind(("127.0.0.1", 0))  # bound, never listening: its port refuses connections
            gone = f"tls/127.0.0.1:{closed.getsockname()[1]}"
            assert not nothing_listens(there) and nothing_listens(gone)
            assert not nothing_listens(there + "#iface=lo")  # not HOST:PORT: cannot tell
            assert "nothing listens there" in unreached_hint([gone], Access())
            for some_there in ([there], [gone, there]):
                assert unreached_hint(some_there, Access()) == Access().refused_hint()
